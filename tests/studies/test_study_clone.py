"""A study committed to git and cloned elsewhere resumes there: the finished trial is kept, the unfinished one
continues from its committed checkpoint, bit-identical to an uninterrupted run, and the pending ones start in
the spec's order (seeds_first)."""

from __future__ import annotations

import csv
import json
import shutil
import subprocess
from pathlib import Path

import pytest

from torchrl_safe.cli import main
from torchrl_safe.studies import load_spec
from torchrl_safe.studies.layout import read_attempts, trial_dir, trial_status, write_study
from torchrl_safe.studies.sweep import train_trial

ray = pytest.importorskip("ray", reason="the sweep tests need Ray: pip install 'torchrl-safe[sweep]'")
pytestmark = [pytest.mark.ray, pytest.mark.xdist_group("ray_b"),
              pytest.mark.skipif(shutil.which("git") is None, reason="needs git")]

ROOT = Path(__file__).resolve().parents[2]
TINY = {"env": "SafetySwimmerVelocity-v1", "total_steps": 600, "steps_per_epoch": 200, "num_envs": 2,
        "update_iters": 2, "minibatch_size": 100, "max_episode_steps": 50, "checkpoint_every": 1}
TIMING = ("env_steps_per_s", "rollout_time", "update_time")


def _logs(run_dir: Path) -> dict[str, list[list[str]]]:
    out = {}
    for path in sorted((run_dir / "train" / "scalars").glob("*.csv")):
        if path.stem not in TIMING:
            with open(path, newline="") as f:
                out[path.stem] = list(csv.reader(f))
    return out


class _Killed(Exception):
    """The trial's worker dies after its first epoch (and checkpoint)."""


def _die_after_first_epoch(metrics):
    raise _Killed()


def _git(*args, cwd):
    subprocess.run(["git", "-c", "user.name=t", "-c", "user.email=t@t", "-c", "init.defaultBranch=main", *args],
                   cwd=cwd, check=True, capture_output=True)


def test_a_study_committed_and_cloned_elsewhere_resumes(tmp_path):
    spec_path = tmp_path / "spec.json"
    spec_path.write_text(json.dumps({"base": TINY, "grid": {"cost_limit": [5, 50]}, "seeds": [0, 1],
                                     "order": "seeds_first"}))
    spec = load_spec(spec_path)
    trials = spec.trials()
    assert [t.name for t in trials] == ["cost_limit=5,seed=0", "cost_limit=50,seed=0", "cost_limit=5,seed=1",
                                        "cost_limit=50,seed=1"]
    # the study where it ran: one trial finished, one stopped after its first checkpoint, two pending, and the
    # records a driver leaves (Tune's, with this directory's absolute path; a lock file)
    origin = tmp_path / "machine_a" / "omnisafe_study"
    write_study(origin, spec.to_dict(), [t.to_dict() for t in trials])
    train_trial(trial_dir(origin, trials[0].name), trials[0].config.to_dict())
    with pytest.raises(_Killed):
        train_trial(trial_dir(origin, trials[1].name), trials[1].config.to_dict(), report=_die_after_first_epoch)
    assert trial_status(trial_dir(origin, trials[1].name)) == "started"
    (origin / "ray" / "driver-0").mkdir(parents=True)
    (origin / "ray" / "driver-0" / "experiment_state.json").write_text(json.dumps({"storage": str(origin)}))
    # committed with the results' .gitignore, then cloned to another path
    shutil.copy(ROOT / "benchmarks" / "results" / ".gitignore", origin / ".gitignore")
    _git("init", "-q", ".", cwd=origin)
    _git("add", "-A", cwd=origin)
    _git("commit", "-q", "-m", "study", cwd=origin)
    committed = subprocess.run(["git", "ls-files"], cwd=origin, check=True, capture_output=True,
                               text=True).stdout.split()
    assert not [f for f in committed if f.startswith("ray/") or f.endswith(".lock") or f.endswith("curves.png")]
    assert f"trials/{trials[1].name}/checkpoints/last.pt" in committed
    for name in committed:  # nothing committed names the directory it ran in
        assert str(origin).encode() not in (origin / name).read_bytes(), name
    clone = tmp_path / "machine_b" / "elsewhere" / "study"
    subprocess.run(["git", "clone", "-q", str(origin), str(clone)], check=True, capture_output=True)
    assert main(["sweep", str(spec_path), "--out", str(clone), "--resume", "--num-cpus", "1", "--quiet"]) == 0
    dirs = [trial_dir(clone, t.name) for t in trials]
    assert all(trial_status(d) == "finished" for d in dirs)
    assert len(read_attempts(dirs[0])) == 1  # not rerun
    assert [a["start_epoch"] for a in read_attempts(dirs[1])] == [0, 1]  # continued from its checkpoint
    reference = tmp_path / "reference"
    train_trial(reference, trials[1].config.to_dict())
    assert _logs(dirs[1]) == _logs(reference)
    # the trials left started in the spec's order (one CPU: one at a time)
    starts = [read_attempts(d)[-1]["time"] for d in dirs[1:]]
    assert starts == sorted(starts)
