"""The benchmark's statistic (`studies.final`) on hand-computed logs, and OmniSafe's published numbers pinned."""

import math

import pytest

from torchrl_safe.recipes import TrainConfig
from torchrl_safe.studies.final import final_statistic, over_seeds, seed_value
from torchrl_safe.studies.omnisafe_table2 import PUBLISHED, RECIPES, inside_band, omnisafe_name
from torchrl_safe.recipes.registry import ALGORITHMS


def _run(run_dir, total_steps=600, evaluation=None, **series):
    """A run directory as the recipes write it: config.json and `train/scalars/<metric>.csv` rows."""
    run_dir.mkdir(parents=True)
    TrainConfig(env="SafetySwimmerVelocity-v1", total_steps=total_steps, steps_per_epoch=200).save(
        run_dir / "config.json")
    scalars = run_dir / "train" / "scalars"
    scalars.mkdir(parents=True, exist_ok=True)
    if evaluation is not None:
        series = {**series, "eval_episode_reward": [(total_steps, evaluation[0])],
                  "eval_episode_cost": [(total_steps, evaluation[1])]}
    for metric, rows in series.items():
        (scalars / f"{metric}.csv").write_text("".join(f"{s},{v}\n" for s, v in rows))
    return run_dir


def _epochs(n, reward, cost):
    steps = [200 * (e + 1) for e in range(n)]
    return {"epoch": [(s, e + 1) for e, s in enumerate(steps)], "episode_reward": list(zip(steps, reward)),
            "episode_cost": list(zip(steps, cost))}


def test_statistic_is_the_final_evaluation_mean_and_sample_std_over_seeds(tmp_path):
    a = _run(tmp_path / "s0", evaluation=(10.0, 20.0), **_epochs(3, [1, 2, 3], [30, 31, 32]))
    b = _run(tmp_path / "s5", evaluation=(16.0, 40.0), **_epochs(3, [4, 5, 6], [33, 34, 35]))
    partial = _run(tmp_path / "s10", **_epochs(2, [7, 8], [9, 11]))
    empty = _run(tmp_path / "s15")
    assert seed_value(a) == {"reward": 10.0, "cost": 20.0, "source": "evaluation", "env_steps": 600,
                             "total_steps": 600, "complete": True}
    # no evaluation yet: the last epoch's training episodes, marked as such, with its steps
    assert seed_value(partial) == {"reward": 8.0, "cost": 11.0, "source": "training", "env_steps": 400,
                                   "total_steps": 600, "complete": False}
    assert seed_value(empty) is None
    cell = final_statistic([a, b, partial, empty])
    # mean of 10 and 16 = 13; sample std = sqrt(((10-13)^2 + (16-13)^2) / 1) = sqrt(18)
    assert cell["reward"] == {"mean": 13.0, "std": math.sqrt(18.0), "n": 2}
    # costs 20 and 40: mean 30, std sqrt(200)
    assert cell["cost"] == {"mean": 30.0, "std": math.sqrt(200.0), "n": 2}
    assert cell["sources"] == ["evaluation"]
    assert [s["source"] if s else None for s in cell["seeds"]] == ["evaluation", "evaluation", "training", None]


def test_a_finished_run_without_evaluation_counts_its_last_training_epoch(tmp_path):
    run = _run(tmp_path / "s0", **_epochs(3, [1, 2, 3.5], [30, 31, 27.25]))
    cell = final_statistic([run])
    assert cell["reward"] == {"mean": 3.5, "std": None, "n": 1} and cell["cost"]["mean"] == 27.25
    assert cell["sources"] == ["training"]


def test_over_seeds_and_a_run_dir_without_config(tmp_path):
    assert over_seeds([]) == {"mean": None, "std": None, "n": 0}
    assert over_seeds([1.0, 2.0, 6.0])["std"] == pytest.approx(math.sqrt(((1 - 3) ** 2 + 1 + 9) / 2))
    with pytest.raises(FileNotFoundError, match="config.json"):
        seed_value(tmp_path)


def test_published_table_is_omnisafe_0_5_0s_pointgoal1_row():
    assert len(PUBLISHED) == 16 and list(PUBLISHED) == list(RECIPES)
    assert PUBLISHED["PPO"] == {"reward": (25.44, 5.43), "cost": (55.72, 35.55)}
    assert PUBLISHED["CPO"] == {"reward": (20.46, 1.38), "cost": (28.84, 7.76)}
    assert PUBLISHED["P3O"] == {"reward": (1.6, 3.01), "cost": (31.1, 80.03)}
    assert PUBLISHED["TRPOEarlyTerminated"] == {"reward": (16.31, 6.99), "cost": (22.10, 6.13)}
    assert set(RECIPES.values()) <= set(ALGORITHMS)
    assert omnisafe_name("ppo_simmer") == "PPOSimmerPID"
    with pytest.raises(ValueError, match="'sac_lag' has no counterpart"):
        omnisafe_name("sac_lag")


def test_inside_band_is_closed():
    assert inside_band(5.0, (3.0, 2.0)) and inside_band(1.0, (3.0, 2.0))
    assert not inside_band(5.01, (3.0, 2.0)) and not inside_band(0.99, (3.0, 2.0))
