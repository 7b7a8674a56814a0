"""Fig. 2 of Wang et al. (ITSC 2018) on real NGSIM segments: demonstrated vs learned DMPs, and retargeting.

Same code as ``mplib plot dmp``. Writes ``fig2_dmp.png`` and ``fig2_dmp_config.json`` (resolved configuration
and measured deviations) into ``--out``.
"""

from __future__ import annotations

import argparse
import json

from mplib import plot_fig2


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="results", help="output folder (default: results)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the random retargeting variants")
    args = parser.parse_args(argv)
    summary = plot_fig2(args.out, seed=args.seed)
    print(json.dumps({k: summary[k] for k in ("png", "segments")}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
