"""Rerun the first N env steps of a run from its config.json and compare every CSV row with the run's, bit for bit.

Prints `identical` (exit status 0) or the first row that differs (exit status 1); bad
input is one line on stderr with exit status 2. The timings (`env_steps_per_s`,
`rollout_time`, `update_time`) are left out (`torchrl_safe.record.prefix`).

    python benchmarks/check_prefix.py RUN_DIR --steps 200000
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from torchrl_safe.record.prefix import check_prefix


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", type=Path, help="a run directory (config.json, train/scalars/*.csv)")
    parser.add_argument("--steps", type=int, default=200_000, help="the prefix's env steps")
    args = parser.parse_args(argv)
    try:
        difference = check_prefix(args.run, args.steps)
    except (ValueError, FileNotFoundError) as err:
        print(f"check_prefix: error: {err}", file=sys.stderr)
        return 2
    if difference is not None:
        print(f"{args.run}: the first {args.steps} env steps differ: {difference}")
        return 1
    print(f"{args.run}: the first {args.steps} env steps are identical (every CSV row but the timings)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
