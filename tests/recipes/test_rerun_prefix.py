"""`train --config RUN/config.json --stop-after-steps N` and the prefix check: a rerun of the first epochs of a run
reproduces its CSV rows bit for bit; a changed config or row is caught; bad input is one line."""

import json
import runpy
import shutil
from pathlib import Path

import pytest

from conftest import one_line_error, tiny_config
from torchrl_safe.cli import main
from torchrl_safe.record.prefix import check_prefix, first_difference

CHECKER = Path(__file__).resolve().parents[2] / "benchmarks" / "check_prefix.py"
QUIET = ["--no-progress", "--no-plot"]


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """A 4-epoch run (200 steps each) with the actor's lr decaying over the run, trained from a config.json."""
    tmp = tmp_path_factory.mktemp("prefix")
    tiny_config(actor_lr_decay="linear").save(tmp / "config.json")
    assert main(["train", "--config", str(tmp / "config.json"), "--out", str(tmp / "run"), *QUIET]) == 0
    return tmp / "run"


def test_a_prefix_rerun_from_config_json_matches_the_run_bit_for_bit(run, tmp_path, capsys):
    assert check_prefix(run, 400) is None
    assert check_prefix(run, 800) is None  # the whole run, one command from its config.json
    # the prefix stopped after 2 of 4 epochs with a checkpoint, and continues to the same end
    prefix = tmp_path / "prefix"
    assert main(["train", "--config", str(run / "config.json"), "--out", str(prefix), "--stop-after-steps", "400",
                 *QUIET]) == 0
    assert "stopped after 400 env steps (epoch 2/4), checkpointed" in capsys.readouterr().out
    assert [line.split(",")[0] for line in (prefix / "train/scalars/epoch.csv").read_text().splitlines()] == [
        "200", "400"]
    assert main(["train", "--out", str(prefix), "--resume", *QUIET]) == 0
    assert first_difference(run, prefix, 800) is None


def test_the_prefix_needs_the_runs_total_steps(run, tmp_path):
    """A 2-epoch run of the same config (total_steps 400) decays the lr faster: its second epoch differs."""
    short = tmp_path / "short"
    assert main(["train", "--config", str(run / "config.json"), "--total-steps", "400", "--out", str(short),
                 *QUIET]) == 0
    said = first_difference(run, short, 400)
    assert said is not None and "line 2" in said


def test_a_changed_config_or_row_is_caught(run, tmp_path, capsys):
    changed = tmp_path / "changed"
    shutil.copytree(run, changed, ignore=shutil.ignore_patterns(".lock"))
    config = json.loads((changed / "config.json").read_text())
    (changed / "config.json").write_text(json.dumps({**config, "lambda_lr": config["lambda_lr"] * 2}))
    said = check_prefix(changed, 400)
    # the first epoch's update used the multiplier before its first step: the second epoch differs
    assert said is not None and ".csv line 2: the run has '400," in said
    # the checker's command line: the first difference and exit status 1; identical: 0
    checker = runpy.run_path(str(CHECKER))["main"]
    capsys.readouterr()
    assert checker([str(changed), "--steps", "400"]) == 1
    assert f"the first 400 env steps differ: {said}" in capsys.readouterr().out
    tampered = tmp_path / "tampered"
    shutil.copytree(run, tampered, ignore=shutil.ignore_patterns(".lock"))
    rows = (tampered / "train/scalars/episode_reward.csv").read_text().splitlines(keepends=True)
    step, value = rows[0].strip().split(",")
    rows[0] = f"{step},{float(value) + 1e-9!r}\n"
    (tampered / "train/scalars/episode_reward.csv").write_text("".join(rows))
    assert checker([str(tampered), "--steps", "200"]) == 1
    assert "episode_reward.csv line 1" in capsys.readouterr().out
    assert checker([str(run), "--steps", "400"]) == 0
    assert "are identical" in capsys.readouterr().out
    assert checker([str(tmp_path / "nothing"), "--steps", "400"]) == 2
    assert "has no config.json" in capsys.readouterr().err


@pytest.mark.parametrize("extra, said", [
    (["--stop-after-steps", "300"], "--stop-after-steps must be a multiple of steps_per_epoch (200)"),
    (["--stop-after-steps", "1000"], "in [200, total_steps 800], got 1000"),
    (["--stop-after-steps", "0"], "--stop-after-steps must be >= 1"),
    (["--preset", "omnisafe"], "--config gives every field: --preset cannot be used with it"),
])
def test_bad_rerun_flags_are_one_line_and_leave_nothing(run, tmp_path, capsys, extra, said):
    out = tmp_path / "out"
    one_line_error(capsys, main(["train", "--config", str(run / "config.json"), "--out", str(out), *extra, *QUIET]),
                   said)
    assert not out.exists()


def test_config_and_resume_exclude_each_other(run, tmp_path, capsys):
    one_line_error(capsys, main(["train", "--config", str(run / "config.json"), "--out", str(run), "--resume"]),
                   "--config cannot change it")
    one_line_error(capsys, main(["train", "--out", str(run), "--resume", "--stop-after-steps", "400"]),
                   "the run has already done 800 env steps")
    one_line_error(capsys, main(["train", "--config", str(tmp_path / "none.json"), "--out", str(tmp_path / "o")]),
                   "none.json is not a readable config.json")
