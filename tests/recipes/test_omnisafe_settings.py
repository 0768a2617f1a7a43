"""OmniSafe 0.5.0's on-policy settings against our presets (docs/omnisafe-settings.md), written out here."""

import pytest
import torch

from torchrl_safe.recipes.config import PRESETS, TrainConfig, config_from
from torchrl_safe.recipes.lr_decay import ActorLRDecay, actor_lr_at
from torchrl_safe.recipes.registry import default_preset


# -- the actor's learning-rate decay -----------------------------------------------------------
@pytest.mark.parametrize("epochs", [1, 3, 7, 500])
def test_the_actor_lr_of_epoch_k_is_omnisafes_linear_lr_after_k_steps(epochs):
    """OmniSafe steps `LinearLR(start_factor=1, end_factor=0, total_iters=epochs)` once after each epoch's
    update: epoch k updates at the scheduler's value after k steps, bit for bit."""
    param = torch.nn.Parameter(torch.zeros(1))
    opt = torch.optim.Adam([param], lr=3e-4)
    scheduler = torch.optim.lr_scheduler.LinearLR(opt, start_factor=1.0, end_factor=0.0, total_iters=epochs)
    ours = torch.optim.Adam([torch.nn.Parameter(torch.zeros(1))], lr=3e-4)
    decay = ActorLRDecay(ours, 0, 3e-4, epochs, "linear")
    for k in range(epochs + 2):
        assert decay.set_epoch(k) == opt.param_groups[0]["lr"] == ours.param_groups[0]["lr"], k
        assert actor_lr_at(3e-4, k, epochs, "linear") == pytest.approx(3e-4 * max(0.0, 1 - k / epochs), abs=1e-18)
        opt.step()
        scheduler.step()
    assert actor_lr_at(3e-4, epochs, epochs, "linear") == 0.0
    assert [actor_lr_at(3e-4, k, epochs, "none") for k in range(epochs + 1)] == [3e-4] * (epochs + 1)


def test_the_issue_s_three_epochs_decay_as_omnisafe_s():
    assert [actor_lr_at(3e-4, k, 3, "linear") for k in range(3)] == pytest.approx([3e-4, 2e-4, 1e-4], rel=1e-12)


def test_bad_lr_decay_settings_are_refused_naming_the_field():
    with pytest.raises(ValueError, match="actor_lr_decay must be one of none, linear, got 'cosine'"):
        TrainConfig(actor_lr_decay="cosine")
    with pytest.raises(ValueError, match="actor_lr_decay must be one of none, linear"):
        actor_lr_at(1e-3, 0, 3, "exp")


def test_the_omnisafe_presets_decay_the_actor_lr_as_their_yaml_says():
    assert config_from("omnisafe")[0].actor_lr_decay == "linear"  # PPOLag.yaml: linear_lr_decay True
    assert config_from("omnisafe_trpo")[0].actor_lr_decay == "none"  # TRPOLag.yaml: False (and actor lr ~)
    assert TrainConfig().actor_lr_decay == "none"  # the dataclass keeps a constant rate


# -- the initial weights -----------------------------------------------------------------------
def omnisafe_mlp(sizes):
    """OmniSafe's `build_mlp_network(sizes, "tanh", weight_initialization_mode="kaiming_uniform")`, written out:
    each `nn.Linear` made (weight, then bias drawn), then its weight drawn by `kaiming_uniform_(a=sqrt(5))`."""
    layers = []
    for fan_in, fan_out in zip(sizes[:-1], sizes[1:]):
        layer = torch.nn.Linear(fan_in, fan_out)
        torch.nn.init.kaiming_uniform_(layer.weight, a=5 ** 0.5)
        layers.append(layer)
    return layers


def test_omnisafe_weight_init_draws_the_layers_omnisafe_draws_from_the_same_seed():
    from torchrl_safe.recipes.init import init_weights
    from torchrl_safe.recipes.models import make_networks

    nets = make_networks(6, 2, 1, (5, 4), "tanh", 0.0)
    torch.manual_seed(0)
    assert init_weights(nets, "omnisafe") is nets
    torch.manual_seed(0)  # OmniSafe builds the actor's mean, then the reward critic, then the cost critic
    expected = [p for _ in range(3) for layer in omnisafe_mlp([6, 5, 4, 2 if _ == 0 else 1])
                for p in (layer.weight, layer.bias)]
    ours = [p for name, m in nets.modules().items() for n, p in m.named_parameters() if "log_std" not in n]
    assert len(ours) == len(expected) == 18
    for a, b in zip(ours, expected, strict=True):
        assert torch.equal(a, b)
    for layer in omnisafe_mlp([64, 64]):  # torch's own rule: weight and bias in +-1/sqrt(fan_in)
        assert 0.11 < float(layer.weight.detach().abs().max()) <= 1 / 8


def test_torch_weight_init_leaves_torch_s_draws_and_the_build_applies_the_config():
    from toy_tasks import register_toy_task
    from torchrl_safe.recipes.build import build_run
    from torchrl_safe.recipes.init import init_weights

    layer = torch.nn.Linear(3, 2)
    before = layer.weight.detach().clone()
    assert torch.equal(init_weights(layer, "torch").weight, before)
    with pytest.raises(ValueError, match="weight_init must be one of torch, omnisafe, got 'xavier'"):
        TrainConfig(weight_init="xavier")
    toy = register_toy_task()
    built = {}
    for mode in ("torch", "omnisafe"):
        parts = build_run(TrainConfig(env=toy, total_steps=200, steps_per_epoch=200, minibatch_size=50,
                                      hidden_sizes=(8,), weight_init=mode))
        built[mode] = [p.detach().clone() for p in parts.nets.actor.parameters()]
        parts.env.close()
    assert not torch.equal(built["torch"][1], built["omnisafe"][1])
    assert config_from("omnisafe")[0].weight_init == config_from("omnisafe_trpo")[0].weight_init == "omnisafe"


# -- OmniSafe 0.5.0's YAML, field by field -----------------------------------------------------
#: configs/on-policy/PPOLag.yaml (defaults), written out: the fields a run's numbers depend on.
PPOLAG = {
    "seed": 0, "vector_env_nums": 1, "steps_per_epoch": 20000, "update_iters": 40, "batch_size": 64, "target_kl": 0.02,
    "entropy_coef": 0.0, "reward_normalize": False, "cost_normalize": False, "obs_normalize": True,
    "kl_early_stop": True, "use_max_grad_norm": True, "max_grad_norm": 40.0, "use_critic_norm": True,
    "critic_norm_coef": 0.001, "gamma": 0.99, "cost_gamma": 0.99, "lam": 0.95, "lam_c": 0.95, "clip": 0.2,
    "adv_estimation_method": "gae", "standardized_rew_adv": True, "standardized_cost_adv": True, "penalty_coef": 0.0,
    "weight_initialization_mode": "kaiming_uniform", "actor_type": "gaussian_learning", "linear_lr_decay": True,
    "exploration_noise_anneal": False, "std_range": [0.5, 0.1], "actor_hidden_sizes": [64, 64],
    "actor_activation": "tanh", "actor_lr": 0.0003, "critic_hidden_sizes": [64, 64], "critic_activation": "tanh",
    "critic_lr": 0.0003, "cost_limit": 25.0, "lagrangian_multiplier_init": 0.001, "lambda_lr": 0.035,
    "lambda_optimizer": "Adam",
    # not in the YAML: OmniSafe's code. GaussianLearningActor's log_std starts at zeros (std 1); the logger
    # registers Metrics/EpCost with window_length=50 (the YAML's window_lens: 100 is read by nothing)
    "initial_log_std": 0.0, "episode_window": 50,
}
#: TRPOLag.yaml and CPO.yaml where they differ from PPOLag.yaml (CPO has no lagrange_cfgs).
TRPOLAG = {**PPOLAG, "update_iters": 10, "batch_size": 128, "target_kl": 0.01, "kl_early_stop": False,
           "cg_damping": 0.1, "cg_iters": 15, "fvp_sample_freq": 1, "linear_lr_decay": False, "actor_lr": None,
           "critic_lr": 0.001}
CPO = {**TRPOLAG, "linear_lr_decay": True, "cost_limit": 25.0}
#: PDO.yaml and IPO.yaml where they differ from PPOLag.yaml (IPO has no lagrange_cfgs: its penalty is kappa's).
PDO = {**PPOLAG, "reward_normalize": True, "cost_normalize": True}
IPO = {**PDO, "update_iters": 10}
LAGRANGE_CFGS = ("lagrangian_multiplier_init", "lambda_lr", "lambda_optimizer")


def ours_as_omnisafe(cfg: TrainConfig) -> dict:
    """Our config in OmniSafe's names (the same meaning: docs/omnisafe-settings.md)."""
    return {
        "seed": cfg.seed, "vector_env_nums": cfg.num_envs, "steps_per_epoch": cfg.steps_per_epoch,
        "update_iters": cfg.update_iters, "batch_size": cfg.minibatch_size, "entropy_coef": cfg.entropy_coeff,
        "obs_normalize": cfg.normalize_obs, "reward_normalize": cfg.normalize_reward,
        "cost_normalize": cfg.normalize_cost, "max_grad_norm": cfg.max_grad_norm,
        "critic_norm_coef": cfg.critic_l2_coeff,
        "gamma": cfg.gamma, "cost_gamma": cfg.gamma, "lam": cfg.gae_lambda, "lam_c": cfg.gae_lambda,
        "weight_initialization_mode": {"omnisafe": "kaiming_uniform"}.get(cfg.weight_init, cfg.weight_init),
        "linear_lr_decay": cfg.actor_lr_decay == "linear", "actor_hidden_sizes": list(cfg.hidden_sizes),
        "actor_activation": cfg.activation, "critic_hidden_sizes": list(cfg.hidden_sizes),
        "critic_activation": cfg.activation, "critic_lr": cfg.critic_lr, "cost_limit": cfg.cost_limit,
        "lagrangian_multiplier_init": cfg.lambda_init, "lambda_lr": cfg.lambda_lr,
        "lambda_optimizer": {"adam": "Adam"}.get(cfg.lambda_optimizer, cfg.lambda_optimizer),
        "initial_log_std": cfg.init_log_std, "episode_window": cfg.episode_window,
    }


def test_the_omnisafe_preset_is_ppolag_yaml():
    cfg = config_from("omnisafe", {"algo": "ppo_lag"})[0]
    ours = ours_as_omnisafe(cfg)
    assert ours == {k: PPOLAG[k] for k in ours}
    assert (cfg.target_kl, cfg.clip_epsilon, cfg.actor_lr) == (PPOLAG["target_kl"], PPOLAG["clip"], PPOLAG["actor_lr"])
    assert cfg.penalty_normalization == "sum" and cfg.cost_surrogate == "mixed"  # PPOLag's (A_R - lam A_C) / (1 + lam)


@pytest.mark.parametrize("algo, yaml", [("pdo", PDO), ("ipo", IPO)])
def test_the_pdo_and_ipo_presets_are_their_yaml_with_the_reward_and_cost_normalised(algo, yaml):
    cfg = config_from(default_preset(algo), {"algo": algo})[0]
    ours = {k: v for k, v in ours_as_omnisafe(cfg).items() if yaml is PDO or k not in LAGRANGE_CFGS}
    assert ours == {k: yaml[k] for k in ours}
    assert cfg.normalize_reward and cfg.normalize_cost


@pytest.mark.parametrize("algo, yaml", [("trpo_lag", TRPOLAG), ("cpo", CPO)])
def test_the_omnisafe_trpo_preset_is_trpolag_and_cpo_yaml(algo, yaml):
    cfg = config_from("omnisafe_trpo", {"algo": algo})[0]
    ours = ours_as_omnisafe(cfg)
    # their actor has no lr (`lr: ~`, one natural-gradient step per epoch): linear_lr_decay decays nothing
    differs = {k for k in ours if ours[k] != yaml[k]}
    assert differs <= {"linear_lr_decay"} and (differs == set()) == (yaml is TRPOLAG)
    assert (cfg.trust_region_kl, cfg.cg_iters, cfg.cg_damping, cfg.fvp_subsample) == (
        yaml["target_kl"], yaml["cg_iters"], yaml["cg_damping"], yaml["fvp_sample_freq"])


def test_the_omnisafe_trpo_preset_averages_the_trust_region_s_kl_over_the_action_as_omnisafe():
    """OmniSafe's TRPO family takes `kl_divergence(...).mean()` of a `Normal` over [N, dim(a)]: the mean over
    the action's dimensions. `omnisafe_trpo` sets it; the dataclass and the `omnisafe` preset keep the sum."""
    for algo in ("trpo", "trpo_lag", "trpo_pid", "cpo"):
        assert config_from("omnisafe_trpo", {"algo": algo})[0].trust_region_kl_reduction == "mean"
    assert TrainConfig().trust_region_kl_reduction == config_from("omnisafe")[0].trust_region_kl_reduction == "sum"
    with pytest.raises(ValueError, match="trust_region_kl_reduction must be one of sum, mean, got 'max'"):
        TrainConfig(trust_region_kl_reduction="max")
