"""Studies on a real local Ray (2 CPUs): a grid completes, trials equal plain runs, failures and a killed
driver are recovered from checkpoints, a cluster is joined with --address, bad specs are refused."""

from __future__ import annotations

import csv
import json
import os
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from torchrl_safe.cli import main
from torchrl_safe.studies import StudySpec, load_spec
from torchrl_safe.studies.layout import read_attempts, read_result, read_study, trial_dir, trial_status
from torchrl_safe.studies.sweep import train_trial

ray = pytest.importorskip("ray", reason="the sweep tests need Ray: pip install 'torchrl-safe[sweep]'")

# Each sweep starts a Ray of its own (address "local"), so two can run at once: the slow tests are split
# into two xdist groups, one per worker.
pytestmark = pytest.mark.ray
RAY_A, RAY_B = pytest.mark.xdist_group("ray_a"), pytest.mark.xdist_group("ray_b")

TINY = {"env": "SafetySwimmerVelocity-v1", "total_steps": 600, "steps_per_epoch": 200, "num_envs": 2,
        "update_iters": 2, "minibatch_size": 100, "max_episode_steps": 50, "checkpoint_every": 1}
# longer trials, for killing one part-way: 8 epochs, a checkpoint after each
SLOW = {**TINY, "total_steps": 8000, "steps_per_epoch": 1000, "update_iters": 4, "max_episode_steps": 100}
TIMING = ("env_steps_per_s", "rollout_time", "update_time")
CLI = [sys.executable, "-m", "torchrl_safe.cli"]
ROOT = Path(__file__).resolve().parents[2]


def _logs(run_dir: Path) -> dict[str, list[list[str]]]:
    """Every scalar log of a run but the timings, as rows."""
    out = {}
    for path in sorted((run_dir / "train" / "scalars").glob("*.csv")):
        if path.stem not in TIMING:
            with open(path, newline="") as f:
                out[path.stem] = list(csv.reader(f))
    return out


def _write_spec(path: Path, base: dict, grid: dict, seeds: list[int], **extra) -> Path:
    path.write_text(json.dumps({"base": base, "grid": grid, "seeds": seeds, **extra}))
    return path


def _reference(tmp_path: Path, config: dict, name: str = "reference") -> Path:
    """The same trial trained in this process, without Ray."""
    run_dir = tmp_path / name
    train_trial(run_dir, config)
    return run_dir


def _session_pids(sid: int) -> list[int]:
    pids = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[3]) == sid:
                pids.append(int(entry.name))
    return pids


def _kill_session(proc: subprocess.Popen) -> None:
    """SIGKILL the driver and every process it started (the local Ray's too): as if the machine lost it."""
    for pid in _session_pids(proc.pid):
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    proc.wait(timeout=30)
    deadline = time.time() + 30
    while _session_pids(proc.pid) and time.time() < deadline:
        time.sleep(0.2)


def _wait_for(condition, timeout: float = 240.0, what: str = "") -> None:
    deadline = time.time() + timeout
    while not condition():
        if time.time() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.1)


def _checkpointed(run_dir: Path) -> bool:
    return (run_dir / "checkpoints" / "last.pt").is_file() and read_result(run_dir) is None


@RAY_B
def test_grid_completes_and_trials_equal_plain_runs(tmp_path, capsys):
    """A 2 x 2 grid (2 cost limits x 2 seeds) on a local Ray of 2 CPUs: every trial is an ordinary run
    directory, reported to Tune, bit-identical to the same config trained by `train_trial` without Ray, run
    at the driver's niceness."""
    spec = _write_spec(tmp_path / "grid.json", TINY, {"cost_limit": [5, 50]}, [0, 1])
    out = tmp_path / "study"
    assert main(["sweep", str(spec), "--out", str(out), "--num-cpus", "2", "--quiet"]) == 0
    study = read_study(out)
    names = [t["name"] for t in study["trials"]]
    assert names == ["cost_limit=5,seed=0", "cost_limit=5,seed=1", "cost_limit=50,seed=0", "cost_limit=50,seed=1"]
    for trial in study["trials"]:
        run_dir = trial_dir(out, trial["name"])
        assert trial_status(run_dir) == "finished"
        assert (run_dir / "curves.png").is_file() and (run_dir / "config.json").is_file()
        written = json.loads((run_dir / "config.json").read_text())
        assert set(written.pop("fast_paths")) == {"policy", "rollout", "update"}  # the paths the run took
        assert written == trial["config"]
        assert [a["start_epoch"] for a in read_attempts(run_dir)] == [0]
        assert [a["nice"] for a in read_attempts(run_dir)] == [os.nice(0)]  # train's priority, not Ray's nice 15
        # what Tune was told, epoch by epoch
        tune_dirs = list((out / "ray").glob(f"driver-0/{trial['name']}"))
        assert len(tune_dirs) == 1
        reported = [json.loads(line) for line in (tune_dirs[0] / "result.json").read_text().splitlines()]
        assert [r["epoch"] for r in reported] == [1, 2, 3]
        logged = {int(s): float(v) for s, v in _logs(run_dir)["lagrange_multiplier"]}
        assert [r["lagrange_multiplier"] for r in reported] == [logged[200], logged[400], logged[600]]
    reference = _reference(tmp_path, study["trials"][1]["config"])
    assert _logs(trial_dir(out, names[1])) == _logs(reference)
    # the seeds differ, and the limits change the multiplier
    assert _logs(trial_dir(out, names[0]))["episode_reward"] != _logs(trial_dir(out, names[1]))["episode_reward"]
    assert _logs(trial_dir(out, names[0]))["lagrange_multiplier"] != \
        _logs(trial_dir(out, names[2]))["lagrange_multiplier"]
    # the report's numbers, by hand from the trials' logs: per seed the mean of its last 2 epochs, then the
    # mean and standard error (ddof 1) over the two seeds
    capsys.readouterr()
    assert main(["report", str(out), "--last-epochs", "2", "--json", "--no-plot"]) == 0
    rows = json.loads(capsys.readouterr().out)["rows"]
    for row, limit in zip(rows, (5, 50)):
        assert row["values"] == {"cost_limit": limit} and row["n"] == 2
        for metric in ("episode_reward", "episode_cost"):
            per_seed = [sum(float(v) for _, v in _logs(trial_dir(out, f"cost_limit={limit},seed={s}"))[metric][-2:]) / 2
                        for s in (0, 1)]
            mean = sum(per_seed) / 2
            se = abs(per_seed[0] - per_seed[1]) / 2  # sqrt(((a-m)^2 + (b-m)^2) / 1) / sqrt(2) for two values
            assert row[metric]["mean"] == pytest.approx(mean) and row[metric]["se"] == pytest.approx(se)
    # a second sweep into the same directory is refused; --resume with nothing left to do is a no-op
    assert main(["sweep", str(spec), "--out", str(out), "--num-cpus", "2"]) == 2
    assert main(["sweep", str(spec), "--out", str(out), "--resume", "--quiet"]) == 0
    assert all(len(read_attempts(trial_dir(out, n))) == 1 for n in names)


@RAY_A
def test_killed_driver_resumes_without_rerunning_finished_trials(tmp_path):
    """The driver and its Ray are SIGKILLed while the second of two trials runs; the study directory is
    committed to git (with benchmarks/results/.gitignore) and cloned to another path; `--resume` there keeps
    the first trial (not rerun) and continues the second from its committed checkpoint, ending bit-identical
    to an uninterrupted run."""
    spec = _write_spec(tmp_path / "spec.json", SLOW, {"cost_limit": [25]}, [0, 1])
    origin = tmp_path / "machine_a" / "study"
    first = trial_dir(origin, "cost_limit=25,seed=0")
    proc = subprocess.Popen([*CLI, "sweep", str(spec), "--out", str(origin), "--num-cpus", "1", "--quiet"],
                            start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        _wait_for(lambda: trial_status(first) == "finished"
                  and _checkpointed(trial_dir(origin, "cost_limit=25,seed=1")), what="the second trial")
    finally:
        _kill_session(proc)
    assert trial_status(trial_dir(origin, "cost_limit=25,seed=1")) == "started"
    done = json.loads((first / "result.json").read_text())
    # committed with the results' .gitignore (Tune's ray/ records hold absolute paths; the lock files), then
    # cloned elsewhere: nothing committed names the directory the study ran in
    (origin / ".gitignore").write_bytes((ROOT / "benchmarks" / "results" / ".gitignore").read_bytes())
    git = ["git", "-c", "user.name=t", "-c", "user.email=t@t", "-c", "init.defaultBranch=main"]
    for args in (["init", "-q", "."], ["add", "-A"], ["commit", "-q", "-m", "study"]):
        subprocess.run([*git, *args], cwd=origin, check=True, capture_output=True)
    committed = subprocess.run(["git", "ls-files"], cwd=origin, check=True, capture_output=True,
                               text=True).stdout.split()
    assert not [f for f in committed if f.startswith("ray/") or f.endswith(".lock")]
    assert "trials/cost_limit=25,seed=1/checkpoints/last.pt" in committed
    for name in committed:
        assert str(origin).encode() not in (origin / name).read_bytes(), name
    out = tmp_path / "machine_b" / "elsewhere" / "study"
    subprocess.run(["git", "clone", "-q", str(origin), str(out)], check=True, capture_output=True)
    first, second = (trial_dir(out, f"cost_limit=25,seed={s}") for s in (0, 1))
    rc = subprocess.run([*CLI, "sweep", str(spec), "--out", str(out), "--resume", "--num-cpus", "1", "--quiet"],
                        capture_output=True, text=True, timeout=300)
    assert rc.returncode == 0, rc.stderr[-2000:]
    assert json.loads((first / "result.json").read_text()) == done  # not rerun
    assert len(read_attempts(first)) == 1
    attempts = read_attempts(second)
    assert len(attempts) == 2 and attempts[1]["start_epoch"] >= 1
    assert trial_status(second) == "finished"
    reference = _reference(tmp_path, read_study(out)["trials"][1]["config"])
    assert _logs(second) == _logs(reference)


@RAY_B
def test_failed_trial_is_retried_from_its_checkpoint(tmp_path):
    """The worker of a running trial is SIGKILLed; Tune retries the trial, which continues from its own
    checkpoint (not from scratch) and ends bit-identical to an uninterrupted run."""
    spec = _write_spec(tmp_path / "spec.json", SLOW, {"cost_limit": [25]}, [3], max_failures=1)
    out = tmp_path / "study"
    run_dir = trial_dir(out, "cost_limit=25,seed=3")
    proc = subprocess.Popen([*CLI, "sweep", str(spec), "--out", str(out), "--num-cpus", "1", "--quiet"],
                            start_new_session=True, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        _wait_for(lambda: _checkpointed(run_dir), what="the trial's first checkpoint")
        os.kill(read_attempts(run_dir)[0]["pid"], signal.SIGKILL)
        output, _ = proc.communicate(timeout=300)
    finally:
        if proc.poll() is None:
            _kill_session(proc)
    assert proc.returncode == 0, output[-2000:]
    attempts = read_attempts(run_dir)
    assert len(attempts) == 2 and attempts[1]["start_epoch"] >= 1 and attempts[1]["pid"] != attempts[0]["pid"]
    assert trial_status(run_dir) == "finished"
    assert _logs(run_dir) == _logs(_reference(tmp_path, read_study(out)["trials"][0]["config"]))


@RAY_A
def test_trial_failing_past_its_retries_is_reported_failed(tmp_path, capsys):
    """A trial that cannot train (its directory holds another run's checkpoint) fails after its retries; the
    others finish, the sweep says which failed and exits 1, and the trial's result.json says why."""
    spec_path = _write_spec(tmp_path / "spec.json", TINY, {"cost_limit": [25, 50]}, [0], max_failures=1)
    out = tmp_path / "study"
    spec = load_spec(spec_path)
    alien = spec.trials()[0].config.to_dict() | {"seed": 99}
    train_trial(trial_dir(out, "cost_limit=50,seed=0"), alien)
    (trial_dir(out, "cost_limit=50,seed=0") / "result.json").unlink()
    assert main(["sweep", str(spec_path), "--out", str(out), "--num-cpus", "2", "--quiet"]) == 1
    said = capsys.readouterr().out
    assert "1 finished, 1 failed" in said and "failed: cost_limit=50,seed=0" in said
    result = read_result(trial_dir(out, "cost_limit=50,seed=0"))
    assert result["status"] == "failed" and "seed=0 (the run has 99)" in result["error"]
    # it raised, was retried once (max_failures 1), and raised again: both attempts are on record
    attempts = read_attempts(trial_dir(out, "cost_limit=50,seed=0"))
    assert [a["start_epoch"] for a in attempts] == [0, None, None]  # the alien run's own, then the trial's two
    assert all("holds another run than this trial's" in a["error"] for a in attempts[1:])
    assert trial_status(trial_dir(out, "cost_limit=25,seed=0")) == "finished"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@RAY_B
def test_sweep_joins_a_cluster_started_with_ray_start(tmp_path):
    """`ray start --head` on loopback, then `sweep --address`: the trials run on that cluster's workers."""
    port = _free_port()
    env = {**os.environ, "RAY_ADDRESS": ""}
    temp = Path("/tmp") / f"ray-test-{os.getpid()}"  # short: Ray's socket paths have a length limit
    # --block keeps `ray start` in the foreground, so the head (in its own session) is stopped by killing
    # that session, leaving any other Ray on this machine alone (`ray stop` would stop them all)
    ray_cli = str(Path(sys.executable).parent / "ray")  # the ray of this interpreter's environment
    head = subprocess.Popen([ray_cli, "start", "--head", "--block", "--node-ip-address", "127.0.0.1",
                             "--port", str(port), "--num-cpus", "2", "--include-dashboard", "false",
                             "--temp-dir", str(temp), "--disable-usage-stats"],
                            start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
    try:
        _wait_for(lambda: any(temp.glob("session_*/logs/raylet.out")), timeout=120, what="the Ray head")
        spec = _write_spec(tmp_path / "spec.json", TINY, {"cost_limit": [25]}, [0, 1])
        out = tmp_path / "study"
        rc = subprocess.run([*CLI, "sweep", str(spec), "--out", str(out), "--address", f"127.0.0.1:{port}",
                             "--quiet"], capture_output=True, text=True, env=env, timeout=300)
        assert rc.returncode == 0, rc.stdout[-2000:] + rc.stderr[-2000:]
        assert "2 finished" in rc.stdout
        for trial in read_study(out)["trials"]:
            run_dir = trial_dir(out, trial["name"])
            assert trial_status(run_dir) == "finished"
        workers = list(temp.glob("session_*/logs/worker-*"))
        assert workers, "no worker of the started cluster ran"
    finally:
        _kill_session(head)


@pytest.mark.parametrize("spec, said", [
    ({"grid": {"cost_limt": [25]}}, "grid: 'cost_limt' is not a config field"),
    ({"grid": {"cost_limit": []}}, "grid.cost_limit is an empty list"),
    ({"grid": {}}, "grid has an empty mapping"),
    ({"grid": [{"cost_limit": [25]}, {}]}, "grid has an empty mapping"),
    ({"grid": {"cost_limit": [-1]}}, "cost_limit must be >= 0"),
    ({"grid": {"cost_limit": "25"}}, "grid.cost_limit must be a list of values"),
    ({"grid": {"seed": [0, 1]}}, "list the seeds under `seeds:`"),
    ({"grdi": {}}, "unknown study key 'grdi'"),
    ({"base": {"env": "SafetyPointGoal9-v0"}}, "env: Unknown task id 'SafetyPointGoal9-v0'"),
    ({"base": {"algo": "ppo_lagg"}}, "algo must be one of"),
    ({"base": {"cost_limit": 25}, "grid": {"cost_limit": [25, 50]}}, "cost_limit is set in base and a sweep"),
    ({"zip": {"steps_per_epoch": [1000, 2000], "total_steps": [1000]}}, "must have one length"),
    ({"seeds": [0, 0]}, "seeds must be distinct integers"),
    ({"resources": {"tpu": 1}}, "resources: unknown resource 'tpu'"),
    ({"max_failures": -1}, "max_failures must be an integer >= 0"),
    ({"grid": {"hidden_sizes": [[64, 64], "64x64"]}}, "hidden_sizes"),
])
def test_bad_spec_is_refused_before_anything_runs(tmp_path, capsys, spec, said):
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(spec))
    out = tmp_path / "study"
    assert main(["sweep", str(path), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and said in err, err
    assert not out.exists()


def test_unreachable_address_and_bad_resume_are_refused_before_anything_runs(tmp_path, capsys):
    spec = _write_spec(tmp_path / "spec.json", TINY, {"cost_limit": [25]}, [0])
    out = tmp_path / "study"
    assert main(["sweep", str(spec), "--out", str(out), "--address", f"127.0.0.1:{_free_port()}"]) == 2
    assert "no Ray cluster answers there" in capsys.readouterr().err
    assert main(["sweep", str(spec), "--out", str(out), "--resume"]) == 2
    assert "holds no study" in capsys.readouterr().err
    assert main(["sweep", str(spec), "--out", str(out), "--num-cpus", "0"]) == 2
    assert "--num-cpus must be >= 1" in capsys.readouterr().err
    assert not out.exists()
    # --resume continues the study as specified: another spec is refused, naming what differs
    from torchrl_safe.studies.layout import write_study

    held = load_spec(spec)
    write_study(out, held.to_dict(), [t.to_dict() for t in held.trials()])
    other = _write_spec(tmp_path / "spec.json", TINY, {"cost_limit": [25]}, [0, 1])
    assert main(["sweep", str(other), "--out", str(out), "--resume"]) == 2
    assert "this spec differs from the one in" in capsys.readouterr().err
    assert main(["sweep", str(other), "--out", str(out)]) == 2
    assert "already holds a study" in capsys.readouterr().err


def test_zip_moves_values_together_and_names_never_collide():
    spec = StudySpec.from_dict({"base": {"env": "SafetyPointGoal1-v0"},
                                "grid": {"lambda_lr": [0.035, 0.0035]},
                                "zip": {"steps_per_epoch": [1024, 2048], "total_steps": [10240, 20480]},
                                "seeds": [0, 5]}, name="z")
    trials = spec.trials()
    assert len(trials) == 8 and len({t.name for t in trials}) == 8
    assert {(t.config.steps_per_epoch, t.config.total_steps) for t in trials} == {(1024, 10240), (2048, 20480)}
    assert trials[0].name == "lambda_lr=0.035,steps_per_epoch=1024,total_steps=10240,seed=0"
    assert spec.swept_fields == ["lambda_lr", "steps_per_epoch", "total_steps"]
    # the spec round-trips through its plain form (what study.json holds)
    assert StudySpec.from_dict(spec.to_dict()).trials() == trials


def test_several_grids_sweep_one_field_at_a_time():
    spec = StudySpec.from_dict({"base": {"env": "SafetyPointGoal1-v0"},
                                "grid": [{"cost_limit": [25, 50]}, {"lambda_lr": [0.035, 0.0035]}]}, name="g")
    assert [t.name for t in spec.trials()] == ["cost_limit=25,seed=0", "cost_limit=50,seed=0",
                                               "lambda_lr=0.035,seed=0", "lambda_lr=0.0035,seed=0"]
    assert [(t.config.cost_limit, t.config.lambda_lr) for t in spec.trials()] == \
        [(25, 0.035), (50, 0.035), (25, 0.035), (25, 0.0035)]
    assert spec.swept_fields == ["cost_limit", "lambda_lr"]
    with pytest.raises(ValueError, match="grid must be a mapping"):
        StudySpec.from_dict({"grid": []}, name="g")
    # without a grid, the base config runs over the seeds; the plain form reads back
    seeds_only = StudySpec.from_dict({"base": {"env": "SafetyPointGoal1-v0"}, "seeds": [0, 5]}, name="s")
    assert [t.name for t in seeds_only.trials()] == ["seed=0", "seed=5"]
    assert StudySpec.from_dict(seeds_only.to_dict()).trials() == seeds_only.trials()


def test_shipped_specs_are_valid():
    root = Path(__file__).resolve().parents[2] / "studies"
    specs = {p.stem: load_spec(p) for p in sorted(root.glob("*.yaml"))}
    assert {"safety_first", "omnisafe_benchmark", "smoke", "safety_first_cost_limit", "omnisafe_table2_pointgoal1",
            "safety_first_steps_per_epoch"} <= set(specs)
    for name, spec in specs.items():
        # the compute written at the top of each spec is the spec's
        text = (root / f"{name}.yaml").read_text()
        trials = spec.trials()
        said = re.search(r"# Trials: ([\d,]+) .*= ([\d,]+) env steps", text)
        assert said, f"{name}.yaml does not say its compute"
        assert int(said.group(1).replace(",", "")) == len(trials), name
        assert int(said.group(2).replace(",", "")) == sum(t.config.total_steps for t in trials), name
