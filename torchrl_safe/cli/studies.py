"""`torchrl-safe sweep | report`: studies (grids of runs) on Ray Tune, and their tables and figures.

- `torchrl-safe sweep SPEC --out DIR [--address ADDR] [--num-cpus N] [--resume] [--max-trials N]`:
  run every trial of the study spec (`torchrl_safe.studies.spec`) on Ray Tune, each in
  `DIR/trials/<name>/`; `--resume` continues a study whose driver stopped. One driver
  per study directory: a second is refused, naming the first's pid.
- `torchrl-safe report DIR [--last-epochs K] [--json] [--out FILE] [--no-plot]`: the
  table (per grid point: reward and cost, mean and standard error over seeds, over the
  last K epochs; the fraction of epochs over the limit) and, per swept field, the
  reward and cost curves in `DIR/report/`. It only reads the study (it takes no lock,
  so it runs beside the sweep); a log it cannot read fully is named in a warning on
  stderr (and under `damaged` in `--json`). With `--json` stdout is exactly one JSON
  document; every other line goes to stderr.

- `torchrl-safe benchmarks [--omnisafe DIR] [--safety-first DIR] [--out FILE] [--img-dir DIR]`:
  regenerate the benchmark page (`docs/benchmarks.md`) and its figures from the committed
  study directories (`torchrl_safe.studies.benchmark_page`).

A bad spec, a busy study directory or a file that cannot be written is refused (one
line, exit status 2) before Ray starts.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

__all__ = ["COMMANDS"]


def _configure_sweep(p: argparse.ArgumentParser) -> None:
    p.add_argument("spec", type=Path, help="study spec (.yaml or .json): base, grid, zip, seeds, resources")
    p.add_argument("--out", type=Path, required=True, help="study directory (study.json, trials/<name>/, ray/)")
    p.add_argument("--address", default=None,
                   help="join this Ray cluster (ray start --head prints it; 'auto' on a node of it) "
                        "instead of starting a local Ray")
    p.add_argument("--num-cpus", type=int, default=None, help="CPUs of the local Ray (default: all)")
    p.add_argument("--resume", action="store_true",
                   help="continue the study in --out: finished trials are kept, the others continue "
                        "from their checkpoints")
    p.add_argument("--max-trials", type=int, default=None,
                   help="accept a spec of up to this many trials (default: refuse one of more than 10,000)")
    p.add_argument("--quiet", action="store_true", help="no Tune progress table")


def _run_sweep(args) -> int:
    from ..dirlock import DirectoryBusyError
    from ..studies.layout import read_study
    from ..studies.spec import MAX_TRIALS, load_spec

    if args.max_trials is not None and args.max_trials < 1:
        raise ValueError(f"--max-trials must be >= 1, got {args.max_trials}.")
    if args.num_cpus is not None and args.num_cpus < 1:
        raise ValueError(f"--num-cpus must be >= 1, got {args.num_cpus}.")
    spec = load_spec(args.spec, max_trials=args.max_trials or MAX_TRIALS)  # checked in full before Ray is imported
    print(f"{args.spec.name}: {spec.num_trials:,} trials", flush=True)
    from ..studies.sweep import run_study

    try:
        status = run_study(spec, args.out, address=args.address, num_cpus=args.num_cpus, resume=args.resume,
                           verbose=0 if args.quiet else 1)
    except DirectoryBusyError as err:  # another driver holds the study
        raise ValueError(str(err)) from None
    study = read_study(args.out)["spec"]["name"]  # on --resume, the study's own
    counts = {s: sum(v == s for v in status.values()) for s in ("finished", "failed", "started", "pending")}
    print(f"study {study}: " + ", ".join(f"{n} {s}" for s, n in counts.items() if n) + f" (in {args.out})")
    failed = [name for name, s in status.items() if s == "failed"]
    if failed:
        print(f"failed: {', '.join(failed)} (each trial's result.json says why)")
    if counts["finished"] < len(status):
        print(f"continue with: torchrl-safe sweep {args.spec} --out {args.out} --resume")
        return 1
    return 0


def _configure_report(p: argparse.ArgumentParser) -> None:
    p.add_argument("study", type=Path, help="a study directory (a sweep's --out)")
    p.add_argument("--last-epochs", type=int, default=10, help="epochs averaged at the end of each trial")
    p.add_argument("--json", action="store_true", help="print the table as JSON instead of Markdown")
    p.add_argument("--out", type=Path, default=None, help="also write the table here (.md, .csv or .json)")
    p.add_argument("--no-plot", action="store_true", help="no figures")


def _write_table(path: Path, text: str) -> None:
    try:
        path.write_text(text)
    except OSError as err:
        raise ValueError(f"--out {path}: cannot write it ({err.strerror or err}).") from None


def _run_report(args) -> int:
    from ..studies.report import plot_study, summarize, to_csv, to_markdown

    if args.out is not None and args.out.suffix not in (".md", ".csv", ".json"):
        raise ValueError(f"--out must end in .md, .csv or .json, got {args.out.name}.")
    if args.out is not None and args.out.is_dir():
        raise ValueError(f"--out {args.out} is a directory: give a file (.md, .csv or .json).")
    summary = summarize(args.study, last_epochs=args.last_epochs)
    for bad in summary["damaged"]:
        where = f" line {bad['line']}" if bad["line"] is not None else ""
        left_out = f" ({bad['rows']} row{'s' if bad['rows'] > 1 else ''} left out)" if bad["rows"] else ""
        print(f"torchrl-safe report: warning: {bad['file']}{where}: {bad['problem']}{left_out}", file=sys.stderr)
    as_json = json.dumps(summary, indent=2)
    if args.out is not None:
        write = {".md": to_markdown, ".csv": to_csv, ".json": lambda s: as_json}[args.out.suffix]
        _write_table(args.out, write(summary))
    print(as_json if args.json else to_markdown(summary))
    said = sys.stderr if args.json else sys.stdout  # with --json, stdout is the one JSON document
    if args.out is not None:
        print(f"wrote {args.out}", file=said)
    if not args.no_plot:
        try:
            figures = plot_study(args.study)
        except ImportError:
            print("matplotlib is not installed (pip install 'torchrl-safe[plot]'): no figures written",
                  file=sys.stderr)
        except OSError as err:
            raise ValueError(f"cannot write the figures in {args.study / 'report'} "
                             f"({err.strerror or err}): pass --no-plot, or make it writable.") from None
        else:
            for path in figures:
                print(f"wrote {path}", file=said)
    return 0


def _configure_benchmarks(p: argparse.ArgumentParser) -> None:
    from ..studies.benchmark_page import OMNISAFE_STUDY, SAFETY_FIRST_STUDY

    p.add_argument("--omnisafe", type=Path, default=OMNISAFE_STUDY,
                   help="the study of studies/omnisafe_table2_pointgoal1.yaml (missing: all pending)")
    p.add_argument("--safety-first", type=Path, default=SAFETY_FIRST_STUDY,
                   help="the study of studies/safety_first_steps_per_epoch.yaml (missing: all pending)")
    p.add_argument("--out", type=Path, default=Path("docs/benchmarks.md"), help="the page to write")
    p.add_argument("--img-dir", type=Path, default=Path("docs/img"), help="where its figures go")


def _run_benchmarks(args) -> int:
    from ..studies.benchmark_page import write_page

    if args.out.suffix != ".md" or args.out.is_dir():
        raise ValueError(f"--out must be a Markdown file (.md), got {args.out}.")
    try:
        written = write_page(args.omnisafe, args.safety_first, args.out, args.img_dir)
    except OSError as err:
        if isinstance(err, (FileNotFoundError, NotADirectoryError)):
            raise
        raise ValueError(f"cannot write the page or its figures ({err.strerror or err}).") from None
    for path in written:
        print(f"wrote {path}")
    return 0


COMMANDS = (
    ("sweep", _configure_sweep, _run_sweep, "run a study (a grid of training runs) on Ray Tune"),
    ("report", _configure_report, _run_report, "tables and figures of a study"),
    ("benchmarks", _configure_benchmarks, _run_benchmarks, "regenerate docs/benchmarks.md from the committed studies"),
)
