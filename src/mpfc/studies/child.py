"""``python -m mpfc.studies.child IN_FD OUT_FD``: a study worker's child process (internal).

A module of its own that the package does not import, so that ``-m`` runs it fresh (the
work is :func:`mpfc.studies.worker._child_main`).
"""

from __future__ import annotations

import sys

if __name__ == "__main__":  # pragma: no cover - run as the child process
    from mpfc.studies.worker import _child_main

    _child_main(int(sys.argv[1]), int(sys.argv[2]))
