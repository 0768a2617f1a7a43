"""The fast paths together: each gate's reason recorded in config.json and the logs, the one MLP layer, old paths."""

import json

import pytest
import torch
from torch import nn
from torchrl.modules import MLP

from toy_tasks import register_toy_task
from torchrl_safe.recipes import OnPolicyRun, TrainConfig
from torchrl_safe.recipes import build as build_module
from torchrl_safe.recipes.fast.mlp import mlp_forward, mlp_layers
from torchrl_safe.recipes.fast.policy import GaussianPolicy
from torchrl_safe.recipes.models import GaussianHead, networks_for
from torchrl_safe.recipes.off_policy import OffPolicyRun

TOY = register_toy_task()
METRICS = ("fast_rollout", "plain_forward", "fused_update")


def on_policy(**kw):
    base = dict(algo="ppo_lag", env=TOY, total_steps=100, steps_per_epoch=100, num_envs=2, update_iters=1,
                minibatch_size=50, hidden_sizes=(8,), checkpoint_every=1, seed=3)
    return TrainConfig(**{**base, **kw})


def recorded(run_dir):
    """`config.json`'s `fast_paths` and the last logged value of each path metric (CSV logger)."""
    paths = json.loads((run_dir / "config.json").read_text())["fast_paths"]
    scalars = run_dir / "train" / "scalars"
    logged = {m: float((scalars / f"{m}.csv").read_text().split()[-1].split(",")[-1])
              for m in METRICS if (scalars / f"{m}.csv").exists()}
    return paths, logged


def wrapped_mean(cfg, algorithm, env):
    """The run's networks, with the actor's mean no longer a plain MLP (the same function, one more module)."""
    nets = networks_for(cfg, algorithm, env)
    nets.head.mean = nn.Sequential(*nets.head.mean, nn.Identity())
    return nets


def test_the_default_run_records_every_fast_path_taken(tmp_path):
    OnPolicyRun(on_policy(), tmp_path, progress=False).train()
    paths, logged = recorded(tmp_path)
    assert paths == {"rollout": "EpochCollector", "policy": "plain forward", "update": "FusedPPOUpdater"}
    assert logged == {"fast_rollout": 1.0, "plain_forward": 1.0, "fused_update": 1.0}


@pytest.mark.parametrize("gate, settings, stage, reason", [
    ("EpochCollector", dict(algo="ppo_saute"), "rollout", "its transforms are"),
    ("reward normalisation", dict(normalize_reward=True), "rollout", "'RunningRewardNorm'], not make_env's"),
    ("EpochCollector switch", dict(fast_rollout=False), "rollout", "fast_rollout is off"),
    ("plain forward", dict(), "policy", "the actor's mean is not a plain MLP (layer 3 of the MLP is Identity()"),
    ("fused PPO", dict(entropy_coeff=0.01), "update", "without an entropy bonus"),
    ("fused PPO switch", dict(fused_update=False), "update", "fused_update is off"),
    ("compile", dict(compile=True), "update", "compile is on"),
])
def test_each_declined_on_policy_gate_is_recorded_with_its_reason(tmp_path, monkeypatch, gate, settings, stage,
                                                                  reason):
    if gate == "plain forward":
        monkeypatch.setattr(build_module, "networks_for", wrapped_mean)
    if gate == "compile":  # the record, not the compiler, is under test: compiling would take a minute
        monkeypatch.setattr(torch, "compile", lambda fn, **_: fn)
    run = OnPolicyRun(on_policy(**settings), tmp_path, progress=False)
    run.train()
    paths, logged = recorded(tmp_path)
    metric = dict(zip(("rollout", "policy", "update"), METRICS))[stage]
    assert reason in paths[f"{stage}_declined"], paths
    assert logged[metric] == 0.0
    fast = {"rollout": "EpochCollector", "policy": "plain forward", "update": "FusedPPOUpdater"}
    for other in set(fast) - {stage}:  # the other stages keep their fast path unless this gate blocks them too
        if f"{other}_declined" not in paths:
            assert paths[other] == fast[other] and logged[dict(zip(fast, METRICS))[other]] == 1.0, other


def test_a_declined_fused_sac_step_is_recorded_with_its_reason(tmp_path):
    cfg = TrainConfig(algo="td3_lag", env=TOY, total_steps=80, steps_per_epoch=80, num_envs=2, update_every=8,
                      update_iters=2, minibatch_size=16, start_learning_steps=40, hidden_sizes=(8,),
                      normalize_obs=False, checkpoint_every=1, replay_size=1_000)
    OffPolicyRun(cfg, tmp_path, progress=False).train()
    paths, logged = recorded(tmp_path)
    assert paths["update"] == "OffPolicyUpdater" and "the loss is a TD3LagLoss" in paths["update_declined"]
    assert logged == {"fast_rollout": 0.0, "fused_update": 0.0}


def test_the_paths_line_names_each_stage_and_why_a_fast_path_was_declined(tmp_path, monkeypatch):
    monkeypatch.setattr(build_module, "networks_for", wrapped_mean)
    line = OnPolicyRun(on_policy(), tmp_path, progress=False)._paths_line()
    assert line.startswith("paths: rollout EpochCollector, policy module forward (fast path declined: the actor's "
                           "mean is not a plain MLP")
    assert "update PPOUpdater (fast path declined: the networks cannot be packed" in line


def test_the_module_forward_gives_what_the_plain_one_gives():
    torch.manual_seed(0)
    head = GaussianHead(4, 2, (8, 8))
    plain = GaussianPolicy(head)
    wrapped = GaussianHead(4, 2, (8, 8))
    wrapped.load_state_dict(head.state_dict())
    wrapped.mean = nn.Sequential(*wrapped.mean, nn.Identity())
    module = GaussianPolicy(wrapped)
    assert plain.plain_forward_declined is None and "Identity" in module.plain_forward_declined
    obs = torch.randn(6, 4)
    for a, b in zip(plain._head(obs), module._head(obs)):
        assert torch.equal(a, b)


@pytest.mark.parametrize("activation", [nn.Tanh, nn.ReLU])
def test_the_plain_forward_equals_the_modules_on_plain_and_stacked_weights(activation):
    torch.manual_seed(0)
    nets = [MLP(in_features=5, out_features=3, num_cells=[7, 6], activation_class=activation) for _ in range(2)]
    x = torch.randn(2, 11, 5)
    linears, act = mlp_layers(nets[0])
    assert act is activation and [lin.out_features for lin in linears] == [7, 6, 3]
    assert torch.equal(mlp_forward(x[0], [(lin.weight, lin.bias) for lin in linears], act), nets[0](x[0]))
    stacked = [(torch.stack([mlp_layers(n)[0][i].weight for n in nets]), torch.stack([mlp_layers(n)[0][i].bias
                                                                                     for n in nets]))
               for i in range(3)]
    cache = []
    out = mlp_forward(x, stacked, act, cache)
    assert len(cache) == 2 and cache[0].shape == (2, 11, 7)
    for k, net in enumerate(nets):
        torch.testing.assert_close(out[k], net(x[k]), rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize("bad, said", [
    (lambda: MLP(in_features=5, out_features=(2, 3), num_cells=[4]), "reshapes its output"),
    (lambda: nn.Sequential(nn.Linear(5, 4), nn.Tanh(), nn.Linear(4, 4), nn.ReLU(), nn.Linear(4, 1)),
     "one activation"),
    (lambda: nn.ModuleList([nn.Linear(5, 1)]), "nn.Sequential"),
])
def test_what_is_not_a_plain_mlp_is_named(bad, said):
    with pytest.raises(TypeError, match=said):
        mlp_layers(bad())


def test_the_old_import_paths_are_the_new_objects():
    from torchrl_safe.recipes import fast, nonfinite
    from torchrl_safe.recipes.fast_paths import rollout_path
    from torchrl_safe.recipes.fused import FusedPPOUpdater, PackedAdam
    from torchrl_safe.recipes.fused.sac import FusedSACUpdater
    from torchrl_safe.recipes.rollout import EpochCollector, NonFiniteObservation

    assert (FusedPPOUpdater, PackedAdam, FusedSACUpdater, EpochCollector) == (
        fast.FusedPPOUpdater, fast.PackedAdam, fast.FusedSACUpdater, fast.EpochCollector)
    assert NonFiniteObservation is nonfinite.NonFiniteObservation
    assert rollout_path is fast.gates.rollout_path


class _Stopped(Exception):
    pass


def _stop(metrics):
    raise _Stopped()


def test_a_resume_on_other_fast_paths_warns_that_it_is_not_bit_identical(tmp_path):
    import warnings

    from torchrl_safe.recipes.run import FastPathChangedWarning

    run = OnPolicyRun(on_policy(total_steps=300), tmp_path, progress=False)
    run.on_epoch.append(_stop)  # after the first epoch's checkpoint
    with pytest.raises(_Stopped):
        run.train()
    with warnings.catch_warnings():
        warnings.simplefilter("error", FastPathChangedWarning)  # the same code: the same paths, no warning
        OnPolicyRun.resume(tmp_path, progress=False).close()
    config = tmp_path / "config.json"
    data = json.loads(config.read_text())
    data["fast_paths"]["update"] = "PPOUpdater"  # as if an older version had trained it on the loss module
    config.write_text(json.dumps(data))
    with pytest.warns(FastPathChangedWarning, match="update: 'PPOUpdater' -> 'FusedPPOUpdater'.*not bit-identical"):
        run = OnPolicyRun.resume(tmp_path, progress=False)
    run.train()
    assert json.loads(config.read_text())["fast_paths"]["update"] == "FusedPPOUpdater"  # the record follows
