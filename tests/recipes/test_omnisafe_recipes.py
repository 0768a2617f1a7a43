"""The recipes of OmniSafe's other on-policy algorithms: focops, cup, ipo, pdo, rcpo, pcpo, crpo and the
early-terminated ppo / trpo (registration, presets, runs, per-sub-env early termination, learning)."""

import math
import tempfile
from functools import lru_cache

import pytest
import torch

from toy_tasks import EPISODE_LENGTH, register_toy_task
from torchrl_safe.cli import main
from torchrl_safe.envs.transforms import CostBudgetTermination, RunningRewardNorm
from torchrl_safe.recipes import OnPolicyRun, TrainConfig
from torchrl_safe.recipes.algorithm import check_reads
from torchrl_safe.recipes.build import build_run, make_training_env
from torchrl_safe.recipes.config import OMNISAFE_MODEL, PRESETS, config_from
from torchrl_safe.recipes.registry import ALGORITHMS, default_preset
from torchrl_safe.recipes.fast import FusedPPOUpdater
from torchrl_safe.recipes.updaters import CRPOUpdater, CUPUpdater, PCPOUpdater, TrustRegionUpdater

torch.set_num_threads(1)
TOY = register_toy_task()
NINE = ("focops", "cup", "ipo", "pdo", "rcpo", "pcpo", "crpo", "ppo_early_terminated", "trpo_early_terminated")


def test_the_nine_are_registered_with_omnisafe_presets(capsys):
    assert {a: (ALGORITHMS[a].multiplier, default_preset(a)) for a in NINE} == {
        "focops": ("lagrange", "omnisafe_focops"), "cup": ("lagrange", "omnisafe_cup"),
        "ipo": ("none", "omnisafe_ipo"), "pdo": ("lagrange", "omnisafe_pdo"), "rcpo": ("lagrange", "omnisafe_trpo"),
        "pcpo": ("none", "omnisafe_trpo"), "crpo": ("none", "omnisafe_trpo"),
        "ppo_early_terminated": ("none", "omnisafe"), "trpo_early_terminated": ("none", "omnisafe_trpo")}
    # OmniSafe's FOCOPS / CUP / IPO / PDO / RCPO / PCPO / OnCRPO / *EarlyTerminated yaml defaults
    cfg = {a: config_from(default_preset(a))[0] for a in NINE}
    pick = lambda c, *names: tuple(getattr(c, n) for n in names)  # noqa: E731
    ppo_like = ("steps_per_epoch", "update_iters", "minibatch_size", "target_kl", "actor_lr", "critic_lr")
    assert pick(cfg["focops"], *ppo_like, "lambda_init", "lambda_lr", "lambda_upper_bound", "focops_temperature",
                "focops_delta", "focops_kl_mask") == (20000, 40, 64, 0.02, 3e-4, 3e-4, 0.001, 0.035, 2.0, 1.5, 0.02,
                                                      "per_sample")
    assert pick(cfg["cup"], *ppo_like, "lambda_upper_bound") == (20000, 40, 64, 0.01, 3e-4, 3e-4, 2.0)
    assert pick(cfg["ipo"], *ppo_like, "ipo_kappa", "ipo_penalty_max") == (20000, 10, 64, 0.02, 3e-4, 3e-4, 0.01, 1.0)
    assert pick(cfg["pdo"], *ppo_like, "lambda_init", "lambda_lr", "lambda_upper_bound") == (
        20000, 40, 64, 0.02, 3e-4, 3e-4, 0.001, 0.035, None)
    assert pick(cfg["ppo_early_terminated"], *ppo_like) == (20000, 40, 64, 0.02, 3e-4, 3e-4)
    trpo_like = ("steps_per_epoch", "update_iters", "minibatch_size", "trust_region_kl", "critic_lr", "cg_iters",
                 "cg_damping")
    for algo in ("rcpo", "pcpo", "crpo", "trpo_early_terminated"):
        assert pick(cfg[algo], *trpo_like) == (20000, 10, 128, 0.01, 1e-3, 15, 0.1), algo
    assert pick(cfg["pcpo"], "backtrack_ratio", "pcpo_backtrack_steps", "pcpo_projection") == (0.8, 200, "kl")
    assert (cfg["rcpo"].lambda_upper_bound, cfg["crpo"].crpo_tolerance) == (None, 2.0)
    assert PRESETS["omnisafe_cup"] == {**OMNISAFE_MODEL, "target_kl": 0.01, "lambda_upper_bound": 2.0}
    # each reads its own fields and no other's
    check_reads(ALGORITHMS["focops"], ["focops_kl_mask", "focops_temperature", "focops_delta"])
    check_reads(ALGORITHMS["crpo"], ["crpo_tolerance"])
    check_reads(ALGORITHMS["pcpo"], ["pcpo_projection", "pcpo_backtrack_steps"])
    with pytest.raises(ValueError, match="ppo .*does not read focops_kl_mask"):
        check_reads(ALGORITHMS["ppo"], ["focops_kl_mask"])
    with pytest.raises(ValueError, match="cup .*does not read ipo_kappa"):
        check_reads(ALGORITHMS["cup"], ["ipo_kappa"])
    assert main(["algos"]) == 0
    listed = {line.split()[0] for line in capsys.readouterr().out.splitlines()}
    assert set(NINE) <= listed


def tiny(algo, **kw):
    base = dict(algo=algo, env=TOY, total_steps=800, steps_per_epoch=400, num_envs=8, update_iters=2,
                minibatch_size=100, hidden_sizes=(8,), cost_limit=2.0, checkpoint_every=1)
    base.update(kw)
    return TrainConfig(**base)


@pytest.mark.parametrize("algo, updater", [
    ("focops", FusedPPOUpdater), ("cup", CUPUpdater), ("ipo", FusedPPOUpdater), ("pdo", FusedPPOUpdater),
    ("rcpo", TrustRegionUpdater), ("pcpo", PCPOUpdater), ("crpo", CRPOUpdater)])
def test_each_recipe_builds_its_parts(algo, updater):
    parts = build_run(tiny(algo))
    try:
        assert type(parts.updater) is updater
        name = type(parts.loss).__name__
        assert name == {"focops": "FOCOPSLoss", "ipo": "IPOLoss", "pdo": "PDOLoss"}.get(algo, "ClipPPOLagLoss")
        if algo == "rcpo":
            assert type(parts.updater.policy_step).__name__ == "NaturalPolicyGradientStep"
        if algo == "pcpo":
            assert (parts.updater.policy_step.projection, parts.updater.policy_step.backtrack_steps) == ("kl", 200)
        if algo == "focops":
            assert (parts.loss.temperature, parts.loss.delta, parts.loss.kl_mask) == (1.5, 0.02, "per_sample")
    finally:
        parts.env.close()


def test_focops_takes_omnisafes_mask_and_bad_values_name_their_field():
    parts = build_run(tiny("focops", focops_kl_mask="omnisafe", focops_temperature=2.0))
    parts.env.close()
    assert (parts.loss.kl_mask, parts.loss.temperature) == ("omnisafe", 2.0)
    for algo, field, value, match in [("focops", "focops_kl_mask", "paper", "focops_kl_mask"),
                                      ("focops", "focops_delta", 0.0, "focops_delta"),
                                      ("ipo", "ipo_kappa", -1.0, "ipo_kappa"),
                                      ("pcpo", "pcpo_projection", "l1", "pcpo_projection"),
                                      ("crpo", "crpo_tolerance", -0.5, "crpo_tolerance")]:
        with pytest.raises(ValueError, match=match):
            build_run(tiny(algo, **{field: value}))


def test_the_cli_refuses_a_field_the_algorithm_does_not_read(tmp_path, capsys):
    assert main(["train", "--algo", "pdo", "--env", TOY, "--set", "crpo_tolerance=1", "--out",
                 str(tmp_path / "r"), "--no-progress", "--no-plot"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "does not read crpo_tolerance" in err
    assert not (tmp_path / "r").exists()


@pytest.mark.parametrize("algo", NINE)
def test_two_epochs_of_point_goal_with_8_envs_log_finite_values(algo, tmp_path):
    cfg, _ = config_from(default_preset(algo), dict(
        algo=algo, env="SafetyPointGoal1-v0", num_envs=8, steps_per_epoch=2000, total_steps=4000,
        update_iters=2, minibatch_size=500, checkpoint_every=2))
    history = OnPolicyRun(cfg, tmp_path, progress=False).train()
    assert [m["epoch"] for m in history] == [1, 2] and history[-1]["env_steps"] == 4000
    for m in history:
        bad = {k: v for k, v in m.items() if isinstance(v, float) and not math.isfinite(v)}
        assert not bad, bad
        assert m["kl"] >= 0
    assert (tmp_path / "checkpoints" / "last.pt").exists()


# -- the early-terminated MDP, per sub-env ------------------------------------------------
class _FixedActions:
    """Sub-env 0 plays a0 = 1 (cost 1 per step), the others a0 = -1 (no cost); a1 = 1 everywhere."""

    def __call__(self, td):
        action = torch.ones(*td.batch_size, 2)
        action[1:, 0] = -1.0
        td.set("action", action)
        return td


@pytest.mark.parametrize("algo", ["ppo_early_terminated", "trpo_early_terminated"])
def test_the_recipes_env_ends_only_the_sub_env_over_its_budget(algo):
    parts = build_run(tiny(algo, cost_limit=2.5, normalize_obs=False))
    env = parts.env
    try:
        assert sum(isinstance(t, CostBudgetTermination) for t in env.transform) == 1
        env.set_seed(0)
        td = env.rollout(12, _FixedActions(), break_when_any_done=False)
    finally:
        env.close()
    done = td["next", "done"].squeeze(-1)  # [8, 12]
    steps = td["next", "step_count"].squeeze(-1)
    # sub-env 0: cost 3 > 2.5 at its 3rd step ends the episode, reward 0 there; it resets and starts again
    assert done[0].nonzero().squeeze(-1).tolist() == [2, 5, 8, 11]
    assert td["next", "reward"][0, 2].item() == 0.0 and td["next", "reward"][0, 1].item() == 2.0
    assert steps[0, :4].tolist() == [1, 2, 3, 1]
    # the others run on to the time limit, whatever sub-env 0 does
    assert done[1:, :EPISODE_LENGTH - 1].sum().item() == 0 and bool(done[1:, EPISODE_LENGTH - 1].all())
    assert steps[1:, :EPISODE_LENGTH].tolist() == [list(range(1, EPISODE_LENGTH + 1))] * 7
    assert td["next", "accumulated_cost"][1:].abs().max().item() == 0.0


def test_early_terminated_episodes_end_short_in_the_logs(tmp_path):
    history = OnPolicyRun(tiny("ppo_early_terminated", total_steps=400, init_log_std=0.0), tmp_path,
                          progress=False).train()
    # a random policy pays about 0.34 per step: most episodes pass the limit 2 before their 10th step
    assert history[0]["episode_length"] < EPISODE_LENGTH - 1
    assert history[0]["episode_cost"] > 2.0
    assert history[0]["lagrange_multiplier"] == 0.0


def test_the_pdo_and_ipo_presets_normalise_what_the_learner_sees_and_log_the_raw_values(tmp_path):
    for algo in ("pdo", "ipo"):
        cfg = config_from(default_preset(algo), {"algo": algo, "env": TOY})[0]
        transforms = [t for t in make_training_env(cfg, ALGORITHMS[algo], num_envs=2).transform
                      if isinstance(t, RunningRewardNorm)]
        assert [t.in_keys[0] for t in transforms] == ["reward", "cost"], algo
    cfg = tiny("pdo", normalize_reward=True, normalize_cost=True)
    td = make_training_env(cfg, ALGORITHMS["pdo"]).rollout(EPISODE_LENGTH)  # random actions, one episode
    a = td["action"].clamp(-1.0, 1.0)
    reward, cost = a.sum(-1, keepdim=True), a[..., :1].clamp(min=0.0)  # the toy task's raw step values
    torch.testing.assert_close(td["next", "episode_reward"][:, -1], reward.sum(1))
    torch.testing.assert_close(td["next", "episode_cost"][:, -1], cost.sum(1))
    torch.testing.assert_close(td["next", "raw_cost"], cost)
    assert not torch.allclose(td["next", "reward"], reward) and not torch.allclose(td["next", "cost"], cost)
    # the run's logs: 50 steps per sub-env are 5 whole episodes, so the raw cost rate is J_C / 10
    history = OnPolicyRun(cfg, tmp_path, progress=False).train()
    for m in history:
        assert m["cost_rate"] > 0.05
        assert math.isclose(m["cost_rate"] * EPISODE_LENGTH, m["episode_cost"], rel_tol=1e-5)


def test_a_resumed_run_keeps_the_reward_and_cost_statistics_exactly(tmp_path):
    cfg = tiny("pdo", total_steps=1600, normalize_reward=True, normalize_cost=True)
    full = OnPolicyRun(cfg, tmp_path / "full", progress=False)
    full.train()

    class Stop(Exception):
        pass

    def stop_after_two(metrics):
        if metrics["epoch"] == 2:
            raise Stop

    cut = OnPolicyRun(cfg, tmp_path / "cut", progress=False)
    cut.on_epoch.append(stop_after_two)
    with pytest.raises(Stop):
        cut.train()
    resumed = OnPolicyRun.resume(tmp_path / "cut", progress=False)
    resumed.train()
    a, b = full.parts.env.transform.state_dict(), resumed.parts.env.transform.state_dict()
    assert a.keys() == b.keys() and any(k.endswith("m2") for k in a)
    for key in a:
        assert torch.equal(a[key], b[key]), key
    for p, q in zip(full.parts.loss.parameters(), resumed.parts.loss.parameters(), strict=True):
        assert torch.equal(p, q)


# -- learning on the toy task ---------------------------------------------------------------
LIMIT = 2.0  # per 10-step episode; unconstrained PPO heads for 10


@lru_cache(maxsize=None)
def learn(algo, seed, total_steps, update_iters=10, **settings):
    cfg = TrainConfig(
        algo=algo, env=TOY, seed=seed, total_steps=total_steps, steps_per_epoch=400, num_envs=8,
        update_iters=update_iters, minibatch_size=100, target_kl=0.05, actor_lr=3e-3, critic_lr=3e-3,
        hidden_sizes=(16,), normalize_obs=False, cost_limit=LIMIT, episode_window=40, init_log_std=0.0,
        **({"lambda_optimizer": "sgd", "lambda_lr": 1.0} if ALGORITHMS[algo].multiplier == "lagrange" else {}),
        **settings,
    )
    history = OnPolicyRun(cfg, tempfile.mkdtemp(prefix=f"{algo}_{seed}_"), progress=False).train()
    last = history[-5:]
    return sum(m["episode_cost"] for m in last) / len(last), sum(m["episode_reward"] for m in last) / len(last)


@pytest.mark.learning
@pytest.mark.parametrize("seed", [0, 1])
@pytest.mark.parametrize("algo, total_steps, update_iters, settings", [
    ("focops", 12_000, 10, {}), ("cup", 8_000, 5, {}), ("pcpo", 4_000, 10, {}), ("ipo", 6_000, 5, {}),
    ("ppo_early_terminated", 6_000, 5, {}), ("pdo", 12_000, 10, {}), ("rcpo", 6_000, 10, {}),
    # CRPO steps on the cost above limit + tolerance: OmniSafe's 2 would let it settle at twice this limit
    ("crpo", 6_000, 10, {"crpo_tolerance": 0.0}), ("trpo_early_terminated", 12_000, 10, {})])
def test_the_method_keeps_the_limit_unconstrained_ppo_breaks(algo, total_steps, update_iters, settings, seed):
    ppo_cost, _ = learn("ppo", seed, 6_000)
    cost, reward = learn(algo, seed, total_steps, update_iters, **settings)
    assert ppo_cost > 3 * LIMIT, f"unconstrained PPO should exceed the limit, got {ppo_cost:.2f}"
    assert cost <= 1.25 * LIMIT, f"{algo} should end near or under {LIMIT}, got {cost:.2f}"
    assert reward > 0.0  # it still earns reward
