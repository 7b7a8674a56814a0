"""Start-up cost of the ``mplib`` command: ``mplib --help`` and a usage error, as fresh processes.

Each is run ``--repeats`` times as a subprocess (``python -m mplib.cli``, the same code path as the console
script) and timed by wall clock; prints the medians ``help_s`` and ``usage_error_s`` (one JSON object with
``--json``), plus ``version_s``, the spread, and ``python_startup_s`` (a bare ``python -c pass``) to tell the
interpreter's own start from ours. Target: ``help_s`` and ``usage_error_s`` at most 0.5 s on 2 cores.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import time


def _time(argv: list[str], repeats: int, expect: int) -> list[float]:
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        proc = subprocess.run([sys.executable, *argv], capture_output=True, text=True)
        out.append(time.perf_counter() - t0)
        if proc.returncode != expect:
            raise SystemExit(f"{argv}: exit {proc.returncode}, expected {expect}: {proc.stderr.strip()}")
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--repeats", type=int, default=7, help="runs of each command (default 7)")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    args = parser.parse_args()
    _time(["-m", "mplib.cli", "--help"], 1, 0)  # warm the file cache and the bytecode
    runs = {
        "help_s": _time(["-m", "mplib.cli", "--help"], args.repeats, 0),
        "usage_error_s": _time(["-m", "mplib.cli", "learn", "--primitives", "0"], args.repeats, 2),
        "version_s": _time(["-m", "mplib.cli", "--version"], args.repeats, 0),
        "python_startup_s": _time(["-c", "pass"], args.repeats, 0),
    }
    result: dict[str, object] = {k: round(statistics.median(v), 4) for k, v in runs.items()}
    result["max_s"] = {k: round(max(v), 4) for k, v in runs.items()}
    result.update(repeats=args.repeats, target_s=0.5, python=platform.python_version(), cpu_count=os.cpu_count(),
                  load_avg_1min=round(os.getloadavg()[0], 2))
    if args.json:
        print(json.dumps(result))
    else:
        for key, value in result.items():
            print(f"{key:18s} {value}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
