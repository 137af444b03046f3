"""A test-only study runner: the case's ``test.fault`` override aborts its process or hangs it.

Named ``"study_faults:run_case"`` as a study's runner; any other case runs as usual.
"""

from __future__ import annotations

import os
import time
from typing import Any

from mpfc.studies.worker import run_case as _real


def run_case(spec: dict[str, Any], case: dict[str, Any], notify: Any = None) -> dict[str, Any]:
    fault = case["overrides"].pop("test.fault", None)
    if fault == "abort":
        os.abort()  # SIGABRT: the process dies as in a segfault, with no Python cleanup
    if fault == "hang":
        if notify is not None:
            notify(0.0)
        time.sleep(3600)
    return _real(spec, case, notify)
