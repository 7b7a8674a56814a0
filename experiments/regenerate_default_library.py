"""Relearn the default library shipped in ``mplib/data/default_library.json``.

Run after any change to the logs, the cut points, the DMPs or the segmentation; ``tests/test_default_library.py``
fails until the shipped file matches what the code learns.

Usage: python experiments/regenerate_default_library.py [--check]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import mplib


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="only report whether the shipped file is current")
    args = parser.parse_args(argv)
    target = Path(mplib.__file__).parent / "data" / mplib.DEFAULT_LIBRARY_FILE
    fresh = mplib.learn_default_library()
    if args.check:
        shipped = mplib.MotionPrimitiveLibrary.load(target)
        same = mplib.libraries_close(fresh, shipped)
        print(f"{target}: {'current' if same else 'STALE'}")
        return 0 if same else 1
    fresh.save(target)
    print(f"wrote {target}: {len(fresh)} primitives")
    return 0


if __name__ == "__main__":
    sys.exit(main())
