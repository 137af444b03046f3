"""Run the robot benchmark for every back-end (same as ``mpfc bench``).

Usage: python benchmarks/robot_backends.py --out out/bench.json [--horizons 10 20 40 80] [--rounds 3]
"""

from __future__ import annotations

import sys

from mpfc.cli import main

if __name__ == "__main__":
    sys.exit(main(["bench", *sys.argv[1:]]))
