"""``python -m agent.accel``: which compiled cores the stages use (exit 1 if one is
missing, so a build without a compiler can be caught by a script)."""

from __future__ import annotations

import sys

from agent import accel


def main() -> int:
    for short, module in accel.CORES.items():
        if accel.PURE_PYTHON:
            state = "off (LOADER_PUREPYTHON): Python reference"
        elif accel.available(short):
            state = "compiled"
        else:
            state = "not built: Python reference"
        print(f"{short:9} {module:27} {state}")
    return 1 if accel.missing() else 0


if __name__ == "__main__":
    sys.exit(main())
