"""A run's prefix rerun from its `config.json`, compared with the run's CSV logs row for row, bit for bit.

`rerun_prefix` trains the run's config again in another directory and stops it after
`steps` env steps (`train --config RUN/config.json --stop-after-steps N`: the
schedules, such as the actor's learning-rate decay over `total_steps`, stay the whole
run's, so the prefix is the run's first N steps). `first_difference` compares every
log of the run (`train/scalars/*.csv`) up to that step with the rerun's, as text, and
names the first row that differs; the wall-clock timings (`TIMING`) are left out, as
they never repeat. `check_prefix` does both in a temporary directory
(`benchmarks/check_prefix.py` is its command line).

>>> import tempfile
>>> a, b = Path(tempfile.mkdtemp()), Path(tempfile.mkdtemp())
>>> for run, value in ((a, "0.5"), (b, "0.25")):
...     (run / "train" / "scalars").mkdir(parents=True)
...     _ = (run / "train" / "scalars" / "episode_cost.csv").write_text(f"200,1.0\\n400,{value}\\n600,3.0\\n")
>>> first_difference(a, b, steps=200) is None
True
>>> print(first_difference(a, b, steps=400))
episode_cost.csv line 2: the run has '400,0.5', the rerun '400,0.25'
"""

from __future__ import annotations

import tempfile
from pathlib import Path

__all__ = ["TIMING", "first_difference", "rerun_prefix", "check_prefix"]

#: The logs of wall-clock time, left out of the comparison.
TIMING = ("env_steps_per_s", "rollout_time", "update_time")


def _rows(path: Path, steps: int) -> list[str]:
    """The file's lines (without their newlines) of env step <= `steps`."""
    return [line for line in path.read_text().splitlines() if float(line.split(",", 1)[0]) <= steps]


def first_difference(run_dir: str | Path, rerun_dir: str | Path, steps: int) -> str | None:
    """The first difference between the run's logs and the rerun's up to `steps` env steps, as
    `<file> line <k>: ...`; None when every row is the same, character for character."""
    logs, again = Path(run_dir) / "train" / "scalars", Path(rerun_dir) / "train" / "scalars"
    if not logs.is_dir():
        raise FileNotFoundError(f"{run_dir} has no train/scalars/ logs: is it a run directory?")
    names = sorted({p.name for p in logs.glob("*.csv")} | {p.name for p in again.glob("*.csv")})
    for name in (n for n in names if Path(n).stem not in TIMING):
        if not (again / name).is_file():
            return f"{name}: the rerun wrote no such log"
        mine = _rows(logs / name, steps) if (logs / name).is_file() else []
        theirs = _rows(again / name, steps)
        for k, (a, b) in enumerate(zip(mine, theirs), 1):
            if a != b:
                return f"{name} line {k}: the run has {a!r}, the rerun {b!r}"
        if len(mine) != len(theirs):
            extra = (mine if len(mine) > len(theirs) else theirs)[min(len(mine), len(theirs))]
            return f"{name}: the run has {len(mine)} rows up to env step {steps}, the rerun {len(theirs)} " \
                   f"(the first extra: {extra!r})"
    return None


def rerun_prefix(run_dir: str | Path, steps: int, out: str | Path) -> None:
    """Train the run's `config.json` again in `out` and stop after `steps` env steps (`train --config ...
    --stop-after-steps`); a refused command raises `ValueError` with its message."""
    import contextlib
    import io

    from ..cli import main

    config = Path(run_dir) / "config.json"
    if not config.is_file():
        raise FileNotFoundError(f"{run_dir} has no config.json: is it a run directory?")
    said = io.StringIO()
    with contextlib.redirect_stderr(said):
        code = main(["train", "--config", str(config), "--out", str(out), "--stop-after-steps", str(steps),
                     "--no-progress", "--no-plot"])
    if code != 0:
        raise ValueError(said.getvalue().strip().splitlines()[-1] if said.getvalue().strip() else f"exit {code}")


def check_prefix(run_dir: str | Path, steps: int) -> str | None:
    """Rerun the first `steps` env steps of the run in a temporary directory; `first_difference` of the two."""
    with tempfile.TemporaryDirectory(prefix="prefix-") as tmp:
        rerun = Path(tmp) / "rerun"
        rerun_prefix(run_dir, steps, rerun)
        return first_difference(run_dir, rerun, steps)
