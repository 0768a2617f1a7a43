"""The ip3o and p3o recipes: tiny runs through OnPolicyRun, the J_C hand-off, the preset, the CLI."""

import argparse
import functools
import math

import pytest
import torch
import torch.nn.functional as F

from conftest import tiny_config
from toy_tasks import register_toy_task
from torchrl_safe.objectives import CELUPenaltyLoss
from torchrl_safe.recipes import ALGORITHMS, PRESETS, OnPolicyRun, TrainConfig
from torchrl_safe.recipes.checkpoint import load_checkpoint
from torchrl_safe.recipes.config import config_from
from torchrl_safe.recipes.registry import default_preset
from torchrl_safe.cli.train import _configure_train, config_from_args
from torchrl_safe.recipes.run import CHECKPOINT

torch.set_num_threads(1)
TOY = register_toy_task()


tiny = functools.partial(tiny_config, total_steps=600)


@pytest.mark.parametrize("algo,penalty", [("ip3o", "celu"), ("p3o", "relu")])
def test_tiny_run_hands_episode_cost_to_the_loss(algo, penalty, tmp_path):
    run = OnPolicyRun(tiny(algo=algo, celu_alpha=1.5, penalty_eta=3.0), tmp_path, progress=False)
    loss = run.parts.loss
    assert isinstance(loss, CELUPenaltyLoss) and loss.penalty == penalty
    assert loss.alpha == 1.5 and float(loss.eta) == 3.0 and loss.cost_limit.tolist() == [2.0]
    history = run.train()
    assert len(history) == 3
    for m in history:
        assert {"loss_penalty", "penalty_start", "loss_objective", "loss_cost_critic"} <= set(m)
        assert m["lagrange_multiplier"] == 0.0
        assert all(math.isfinite(m[k]) for k in ("loss_penalty", "penalty_start", "loss_objective"))
        # the hook gave the loss this epoch's J_C: the penalty at the start of the update is eta * f(J_C - d)
        gap = torch.tensor(m["episode_cost_estimate"] - 2.0)
        f = F.celu(gap, 1.5) if penalty == "celu" else F.relu(gap)
        assert m["penalty_start"] == pytest.approx(3.0 * float(f), rel=1e-5, abs=1e-6)
        slope = (torch.exp(gap.clamp_max(0) / 1.5) if penalty == "celu" else (gap > 0).float())
        assert m["penalty_slope_start"] == pytest.approx(float(slope), rel=1e-5)
    assert float(loss.episode_cost) == pytest.approx(history[-1]["episode_cost_estimate"])
    # J_C is saved with the loss, so a resumed run continues with it
    state = load_checkpoint(tmp_path / CHECKPOINT)
    assert float(state["loss"]["episode_cost"]) == pytest.approx(history[-1]["episode_cost_estimate"])


def test_registry_and_preset():
    assert {"ip3o", "p3o"} <= set(ALGORITHMS)
    assert ALGORITHMS["ip3o"].multiplier == "none" and ALGORITHMS["p3o"].tags == ("penalty",)
    assert PRESETS["ip3o"] == {"steps_per_epoch": 5000, "update_iters": 10, "minibatch_size": 64,
                               "penalty_eta": 20.0}
    cfg = TrainConfig(algo="ip3o", **PRESETS["ip3o"])
    assert (cfg.penalty_eta, cfg.celu_alpha, cfg.penalty_clip_ratio, cfg.penalty_horizon_factor,
            cfg.penalty_cut_h) == (20.0, 5.0, False, False, None)
    # OmniSafe 0.5.0's P3O.yaml: update_iters 10, batch_size 64, steps_per_epoch 20000, target_kl 0.02, kappa 20
    p3o = config_from(default_preset("p3o"))[0]
    assert default_preset("p3o") == "omnisafe_p3o"
    assert (p3o.update_iters, p3o.minibatch_size, p3o.steps_per_epoch, p3o.target_kl, p3o.penalty_eta,
            p3o.actor_lr_decay, p3o.weight_init) == (10, 64, 20000, 0.02, 20.0, "linear", "omnisafe")


def test_cli_flags_reach_the_loss(tmp_path):
    parser = argparse.ArgumentParser()
    _configure_train(parser)  # the train command's own flags
    args = parser.parse_args(["--algo", "ip3o", "--env", TOY, "--preset", "ip3o", "--out", str(tmp_path),
                              "--set", "celu_alpha=2.5", "--set", "penalty_cut_h=0.4",
                              "--set", "penalty_clip_ratio=true", "--set", "penalty_horizon_factor=true"])
    cfg, notes = config_from_args(args)
    assert (cfg.steps_per_epoch, cfg.update_iters, cfg.minibatch_size) == (5000, 10, 64)
    assert cfg.total_steps == 1_000_000 and notes == []
    run = OnPolicyRun(cfg, tmp_path, progress=False)
    loss = run.parts.loss
    assert (loss.alpha, loss.cut_h, loss.clip_cost_ratio, loss.horizon_factor) == (2.5, 0.4, True, True)


@pytest.mark.parametrize("kw,match", [(dict(algo="p3o", penalty_cut_h=0.5), "ReLU has none"),
                                      (dict(algo="ip3o", celu_alpha=0.0), "celu_alpha must be"),
                                      (dict(algo="ip3o", penalty_eta=-1.0), "penalty_eta must be")])
def test_invalid_penalty_settings_raise(kw, match, tmp_path):
    with pytest.raises(ValueError, match=match):
        OnPolicyRun(tiny(**kw), tmp_path, progress=False)


def test_an_epoch_where_no_episode_ends(tmp_path):
    # 100-step epochs of 2 envs: 50 steps each, no 1000-step episode ends; the loss's own J_C output
    # (`episode_cost`) is not mistaken for the episode statistic
    cfg = TrainConfig(algo="ip3o", env="SafetySwimmerVelocity-v1", total_steps=200, steps_per_epoch=100,
                      num_envs=2, update_iters=1, minibatch_size=50, hidden_sizes=(8,))
    history = OnPolicyRun(cfg, tmp_path, progress=False).train()
    assert [m["episodes"] for m in history] == [0, 0]
    assert all("episode_reward" not in m and "episode_cost" not in m for m in history)
    assert all(math.isfinite(m["episode_cost_estimate"]) for m in history)
