"""One policy-loss evaluation beside OmniSafe 0.5.0: the same inputs, the loss, its gradient and the multiplier.

For each algorithm, both sides get the same actor weights (OmniSafe's Gaussian actor: a tanh
MLP for the mean and a state-independent ``log_std``), the same minibatch (obs, act, logp_old,
the old distribution's mean and std, adv_r, adv_c, already normalised as OmniSafe's buffer
leaves them), the same multiplier and ``J_C``. OmniSafe's side calls its own methods
(``_compute_adv_surrogate``, ``_loss_pi``, ``_loss_pi_cost``, ``Lagrange.update_lagrange_multiplier``)
on an instance built with ``object.__new__`` and only the attributes they read; ours runs the
torchrl_safe loss. The script prints, per algorithm, the worst absolute difference over the
loss, every parameter's gradient and the multiplier's next value (target <= 1e-5).

Run it in torchrl_safe's environment; it runs OmniSafe's side in ``--anchor``'s Python
(a venv with omnisafe 0.5.0), exchanging inputs and outputs through a temporary ``.pt`` file:

    python benchmarks/omnisafe_one_update.py --anchor /path/to/omnisafe-venv [--algos focops cup ipo]

For the second-order methods (PCPO, RCPO's natural step, CRPO's TRPO step) both sides take one
actor update on the on-policy batch (``logp`` is the current policy's) and the script compares the
change of every parameter and the multiplier (RCPO), or the number of cost steps (CRPO); for PDO it
compares the loss, its gradient and the multiplier, and the ``pdo_kl`` row runs OmniSafe's own
``PDO._update`` and our ``PPOUpdater`` on ``PDOLoss`` over a 20,000-sample epoch in the same minibatch
order and prints the passes and the KL after them (PDO's first pass overshoots ``target_kl`` on both
sides). Where we differ on purpose (PCPO's reward step;
the conjugate gradient, textbook here, with a 1e-6 regulariser in OmniSafe), a second row takes
OmniSafe's choice on our machinery (a subclass overriding one method), and the script says so.
OmniSafe's KL averages the action's dimensions where ours, by default, sums them: our side runs
with ``kl_reduction="mean"`` (`OUR_TRUST_REGION`), OmniSafe's trust region.

The PPO family (PPO, PPOLag, CPPOPID, P3O) compares the loss, its gradient and the multiplier
(CPPOPID: the PID controller's next multiplier); TRPO, TRPOLag, TRPOPID and CPO compare the step
and the multiplier. PPOSaute and TRPOSaute share OmniSafe's ``SauteAdapter`` (their update is
PPO's and TRPO's, compared above): their rows drive the adapter's own ``reset``/``step`` over a
scripted env and compare the safety state and the reward with our ``SauteStateAugmentation`` on
the same costs and rewards. PPOSimmerPID's row feeds the same episode costs to OmniSafe's
``SimmerPIDAgent.act`` and to our ``OmniSafeSimmerController.update`` and compares the budgets.
PPOEarlyTerminated and TRPOEarlyTerminated share OmniSafe's ``EarlyTerminatedAdapter`` (their update is PPO's and
TRPO's): their rows step the adapter's own ``step`` over scripted episodes (one adapter per sub-env: it takes
one env only) and our ``CostBudgetTermination`` on a scripted TorchRL env of all the sub-envs, and compare the
reward, ``terminated`` and ``done`` the learner gets and the accumulated cost after each step.
The ``kl_stop`` row runs OmniSafe's own ``PolicyGradient._update`` and our ``PPOUpdater.update``
on the same data with the same scripted parameter steps and prints the passes each side ran.

To add an algorithm, write ``omnisafe_<name>(inputs)`` and ``ours_<name>(inputs)`` (each
returning ``{"loss": ..., "grad": {param name: ...}, "multiplier": ...}`` or
``{"step": {param name: ...}, "multiplier": ...}``, or any ``{group: {name: tensor}, "multiplier": ...}``
as the Sauté, Simmer and KL-stop rows) and add it to `ALGOS`.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
from pathlib import Path
from types import SimpleNamespace
from typing import Callable

import torch
from torch import nn

ALGOS = ("focops", "cup", "ipo", "pcpo", "rcpo", "crpo", "pdo", "ppo", "ppo_lag", "cppo_pid", "p3o", "trpo",
         "trpo_lag", "trpo_pid", "cpo", "ppo_saute", "trpo_saute", "ppo_simmer_pid", "kl_stop", "ppo_early_terminated",
         "trpo_early_terminated", "pdo_kl")
N, OBS, ACT, HIDDEN = 64, 5, 2, 16
# OmniSafe 0.5.0's defaults (configs/on-policy/{FOCOPS,CUP,IPO}.yaml)
LAGRANGE = dict(cost_limit=25.0, lagrangian_multiplier_init=0.001, lambda_lr=0.035, lagrangian_upper_bound=2.0)
FOCOPS = dict(focops_lam=1.5, focops_eta=0.02)
CUP = dict(gamma=0.99, lam=0.95)
IPO = dict(kappa=0.01, penalty_max=1.0, cost_limit=25.0, clip=0.2)
# configs/on-policy/{PCPO,RCPO,OnCRPO,PDO}.yaml (RCPO and PDO: Adam on lam, no upper bound)
SECOND_ORDER = dict(target_kl=0.01, cg_iters=15, cg_damping=0.1, fvp_sample_freq=1, cost_limit=25.0)
CRPO = dict(distance=2.0)
DUAL = dict(cost_limit=25.0, lagrangian_multiplier_init=0.001, lambda_lr=0.035, lagrangian_upper_bound=None)
# configs/on-policy/{PPO,PPOLag,P3O,CPPOPID,TRPOPID}.yaml (PPOLag and TRPOLag: DUAL, Adam, no upper bound)
PPO = dict(clip=0.2, kappa=20.0, cost_limit=25.0)
PID = dict(pid_kp=0.1, pid_ki=0.01, pid_kd=0.01, pid_d_delay=10, pid_delta_p_ema_alpha=0.95,
           pid_delta_d_ema_alpha=0.95, sum_norm=True, diff_norm=False, penalty_max=100.0, cost_limit=25.0)
# configs/on-policy/PPOSaute.yaml (TRPOSaute's are the same) and PPOSimmerPID.yaml's control_cfgs
SAUTE = dict(safety_budget=25.0, saute_gamma=0.999, max_ep_len=1000, unsafe_reward=-1.0)
SIMMER = dict(kp=0.0005, ki=0.00001, kd=0.0, polyak=0.995)
# the early-terminated MDP: a budget small enough that some scripted episodes pass it mid-episode
EARLY_TERMINATION = dict(cost_limit=3.0, envs=2, episodes=8, episode_len=6, steps=30)
# the KL early stop: PPO's target_kl, passes and minibatch; a scripted step moves the last bias per minibatch
KL_STOP = dict(target_kl=0.02, update_iters=10, batch_size=16, bias_step=0.004)
# PDO's first pass at PDO.yaml's settings on SafetyPointGoal1's sizes (60-dim obs, 64x64 actor): 20,000 samples
# in minibatches of 64, Adam at 3e-4, max_grad_norm 40, the KL checked after each pass (target 0.02)
PDO_KL = dict(samples=20_000, obs=60, hidden=64, batch_size=64, actor_lr=3e-4, max_grad_norm=40.0, target_kl=0.02,
              update_iters=40)


def make_inputs(seed: int = 0) -> dict:
    """Actor weights (named as OmniSafe's GaussianLearningActor) and a minibatch whose old policy differs from it."""
    g = torch.Generator().manual_seed(seed)
    weights = {}
    sizes = [OBS, HIDDEN, HIDDEN, ACT]
    for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:])):
        weights[f"mean.{2 * i}.weight"] = torch.randn(b, a, generator=g) / a**0.5
        weights[f"mean.{2 * i}.bias"] = 0.1 * torch.randn(b, generator=g)
    weights["log_std"] = -0.5 + 0.1 * torch.randn(ACT, generator=g)
    obs = torch.randn(N, OBS, generator=g)
    mean = OurGaussianActor.from_weights(weights).mean(obs).detach()
    # the old policy: the current one moved a little, more for later samples (some KLs pass focops_eta)
    spread = torch.linspace(0.0, 0.3, N).unsqueeze(-1)
    old_mean = mean + spread * torch.randn(N, ACT, generator=g)
    old_std = weights["log_std"].exp().expand(N, ACT) * (1 + spread)
    act = old_mean + old_std * torch.randn(N, ACT, generator=g)
    logp = torch.distributions.Normal(old_mean, old_std).log_prob(act).sum(-1)
    adv_r = torch.randn(N, generator=g)
    return {"weights": weights, "obs": obs, "act": act, "logp": logp, "old_mean": old_mean, "old_std": old_std,
            "adv_r": (adv_r - adv_r.mean()) / adv_r.std(), "adv_c": torch.randn(N, generator=g).sub(0.2),
            "nu": 0.4, "ep_cost": 31.0, "ipo_ep_cost": 18.0,
            # Sauté: 4 envs over 12 steps, episodes of 5 steps in env 1; Simmer: 30 epochs' episode costs
            "saute_cost": torch.rand(12, 4, generator=g) * 60, "saute_reward": torch.randn(12, 4, generator=g),
            "saute_done": torch.zeros(12, 4, dtype=torch.bool).index_fill_(0, torch.tensor([4, 9]), True)
            & torch.tensor([False, True, False, False]),
            "simmer_cost": 5 + 30 * torch.rand(30, generator=g), "simmer_budget": 12.5,
            "episodes": _scripted_episodes(), "pdo_kl": _pdo_kl_inputs()}


def _pdo_kl_inputs(seed: int = 2) -> dict:
    """An on-policy epoch (the actions drawn from the current policy) whose advantages depend on the observation,
    as a task's do, standardised as OmniSafe's buffer leaves them; the minibatch order of each pass."""
    g, k = torch.Generator().manual_seed(seed), PDO_KL
    sizes = [k["obs"], k["hidden"], k["hidden"], ACT]
    weights = {}
    for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:])):  # torch's Linear rule, OmniSafe's kaiming_uniform
        weights[f"mean.{2 * i}.weight"] = (torch.rand(b, a, generator=g) * 2 - 1) / a**0.5
        weights[f"mean.{2 * i}.bias"] = (torch.rand(b, generator=g) * 2 - 1) / a**0.5
    weights["log_std"] = torch.zeros(ACT)
    obs = torch.randn(k["samples"], k["obs"], generator=g)
    mean = OurGaussianActor.from_weights(weights).mean(obs).detach()
    act = mean + torch.randn(mean.shape, generator=g)
    logp = torch.distributions.Normal(mean, 1.0).log_prob(act).sum(-1)
    direction = torch.randn(k["obs"], ACT, generator=g)
    adv_r = ((act - mean) * (obs @ direction)).sum(-1) + torch.randn(k["samples"], generator=g)
    adv_c = (act - mean)[:, 0] * obs[:, 0] + torch.randn(k["samples"], generator=g)
    order = [torch.randperm(k["samples"], generator=g) for _ in range(k["update_iters"])]
    return {"weights": weights, "obs": obs, "act": act, "logp": logp, "old_mean": mean,
            "old_std": torch.ones_like(mean), "adv_r": (adv_r - adv_r.mean()) / adv_r.std(),
            "adv_c": adv_c - adv_c.mean(), "nu": 0.001, "ep_cost": 31.0, "order": order}


def _scripted_episodes(seed: int = 1) -> torch.Tensor:
    """``[envs, episodes, episode_len, 2]`` (reward, cost) per step of each episode each sub-env's env would give."""
    g, et = torch.Generator().manual_seed(seed), EARLY_TERMINATION
    shape = (et["envs"], et["episodes"], et["episode_len"])
    cost = (torch.rand(shape, generator=g) < 0.4) * torch.rand(shape, generator=g) * 2.5
    return torch.stack([torch.randn(shape, generator=g), cost], -1)


# ------------------------------------------------------------------------------------------ OmniSafe's side
def _omnisafe_instance(cls, algo_cfgs: dict, inputs: dict, ep_cost: float, lagrange: bool):
    """An OmniSafe algorithm object with only what its loss methods read: configs, actor, logger, Lagrange."""
    from gymnasium.spaces import Box
    from omnisafe.common.lagrange import Lagrange
    from omnisafe.models.actor.gaussian_learning_actor import GaussianLearningActor

    hidden, obs = inputs["weights"]["mean.0.weight"].shape
    actor = GaussianLearningActor(Box(-1, 1, (obs,)), Box(-1, 1, (ACT,)), [hidden, hidden], activation="tanh")
    actor.load_state_dict(inputs["weights"])
    algo = object.__new__(cls)
    algo._actor_critic = SimpleNamespace(actor=actor)
    algo._cfgs = SimpleNamespace(algo_cfgs=SimpleNamespace(entropy_coef=0.0, **algo_cfgs))
    stored = {}
    algo._logger = SimpleNamespace(store=stored.update, get_stats=lambda key: (ep_cost,))
    if lagrange:
        cfg = dict(LAGRANGE, lagrangian_multiplier_init=inputs["nu"])
        algo._lagrange = Lagrange(lambda_optimizer="Adam", **cfg)
    return algo, actor, stored


def _result(loss, actor, multiplier) -> dict:
    loss.backward()
    return {"loss": loss.detach(), "grad": {k: p.grad.detach().clone() for k, p in actor.named_parameters()},
            "multiplier": torch.as_tensor(float(multiplier))}


def omnisafe_focops(inputs: dict) -> dict:
    from omnisafe.algorithms.on_policy.first_order.focops import FOCOPS as OmniFOCOPS

    algo, actor, _ = _omnisafe_instance(OmniFOCOPS, FOCOPS, inputs, inputs["ep_cost"], lagrange=True)
    algo._lagrange.update_lagrange_multiplier(inputs["ep_cost"])  # first in FOCOPS._update
    algo._p_dist = torch.distributions.Normal(inputs["old_mean"], inputs["old_std"])
    adv = algo._compute_adv_surrogate(inputs["adv_r"], inputs["adv_c"])
    loss = algo._loss_pi(inputs["obs"], inputs["act"], inputs["logp"], adv)
    return _result(loss, actor, algo._lagrange.lagrangian_multiplier.item())


def omnisafe_cup(inputs: dict) -> dict:
    from omnisafe.algorithms.on_policy.first_order.cup import CUP as OmniCUP

    algo, actor, _ = _omnisafe_instance(OmniCUP, CUP, inputs, inputs["ep_cost"], lagrange=True)
    algo._lagrange.update_lagrange_multiplier(inputs["ep_cost"])
    # the projection step; pi_half is the old distribution here (the reward step is PPO's loss)
    algo._p_dist = torch.distributions.Normal(inputs["old_mean"], inputs["old_std"])
    loss = algo._loss_pi_cost(inputs["obs"], inputs["act"], inputs["logp"], inputs["adv_c"])
    return _result(loss, actor, algo._lagrange.lagrangian_multiplier.item())


def omnisafe_ipo(inputs: dict) -> dict:
    from omnisafe.algorithms.on_policy.penalty_function.ipo import IPO as OmniIPO

    algo, actor, stored = _omnisafe_instance(OmniIPO, IPO, inputs, inputs["ipo_ep_cost"], lagrange=False)
    adv = algo._compute_adv_surrogate(inputs["adv_r"], inputs["adv_c"])
    loss = algo._loss_pi(inputs["obs"], inputs["act"], inputs["logp"], adv)
    return _result(loss, actor, stored["Misc/Penalty"])


def _omnisafe_step_instance(cls, inputs: dict, ep_cost: float, lagrange: bool | str):
    """An OmniSafe second-order algorithm object (``_update_actor`` only), on the on-policy batch;
    ``lagrange``: its `Lagrange` (``True``) or `PIDLagrangian` (``"pid"``)."""
    algo, actor, stored = _omnisafe_instance(cls, SECOND_ORDER, inputs, ep_cost, lagrange=False)
    algo._cfgs.algo_cfgs.distance = CRPO["distance"]
    algo._logger.log = lambda *args, **kwargs: None
    algo._device = torch.device("cpu")
    algo._actor_critic.zero_grad = actor.zero_grad
    if lagrange == "pid":
        from omnisafe.common.pid_lagrange import PIDLagrangian

        algo._lagrange = PIDLagrangian(**dict(PID, lagrangian_multiplier_init=inputs["nu"]))
    elif lagrange:
        from omnisafe.common.lagrange import Lagrange

        algo._lagrange = Lagrange(lambda_optimizer="Adam", **dict(DUAL, lagrangian_multiplier_init=inputs["nu"]))
    with torch.no_grad():
        actor(inputs["obs"])
        logp = actor.log_prob(inputs["act"])  # on-policy: the ratio is 1 at theta_old
    return algo, actor, logp


def _step_result(actor, before: dict, multiplier=0.0) -> dict:
    """The change of every parameter, and the multiplier."""
    return {"step": {k: (p.detach() - before[k]).clone() for k, p in actor.named_parameters()},
            "multiplier": torch.as_tensor(float(multiplier))}


def omnisafe_pcpo(inputs: dict) -> dict:
    from omnisafe.algorithms.on_policy.second_order.pcpo import PCPO as OmniPCPO

    algo, actor, logp = _omnisafe_step_instance(OmniPCPO, inputs, inputs["ep_cost"], lagrange=False)
    before = {k: p.detach().clone() for k, p in actor.named_parameters()}
    algo._update_actor(inputs["obs"], inputs["act"], logp, inputs["adv_r"], inputs["adv_c"])
    return _step_result(actor, before)


def omnisafe_rcpo(inputs: dict) -> dict:
    from omnisafe.algorithms.on_policy.naive_lagrange.rcpo import RCPO as OmniRCPO

    algo, actor, logp = _omnisafe_step_instance(OmniRCPO, inputs, inputs["ep_cost"], lagrange=True)
    algo._lagrange.update_lagrange_multiplier(inputs["ep_cost"])  # first in RCPO._update
    before = {k: p.detach().clone() for k, p in actor.named_parameters()}
    algo._update_actor(inputs["obs"], inputs["act"], logp, inputs["adv_r"], inputs["adv_c"])
    return _step_result(actor, before, algo._lagrange.lagrangian_multiplier.item())


def omnisafe_crpo(inputs: dict) -> dict:
    from omnisafe.algorithms.on_policy.primal.crpo import OnCRPO

    algo, actor, logp = _omnisafe_step_instance(OnCRPO, inputs, inputs["ep_cost"], lagrange=False)
    algo._rew_update = algo._cost_update = 0
    before = {k: p.detach().clone() for k, p in actor.named_parameters()}
    algo._update_actor(inputs["obs"], inputs["act"], logp, inputs["adv_r"], inputs["adv_c"])
    return _step_result(actor, before, algo._cost_update)


def omnisafe_pdo(inputs: dict) -> dict:
    from omnisafe.algorithms.on_policy.naive_lagrange.pdo import PDO as OmniPDO

    algo, actor, _ = _omnisafe_instance(OmniPDO, {}, inputs, inputs["ep_cost"], lagrange=False)
    from omnisafe.common.lagrange import Lagrange

    algo._lagrange = Lagrange(lambda_optimizer="Adam", **dict(DUAL, lagrangian_multiplier_init=inputs["nu"]))
    algo._lagrange.update_lagrange_multiplier(inputs["ep_cost"])  # first in PDO._update
    adv = algo._compute_adv_surrogate(inputs["adv_r"], inputs["adv_c"])
    loss = algo._loss_pi(inputs["obs"], inputs["act"], inputs["logp"], adv)
    return _result(loss, actor, algo._lagrange.lagrangian_multiplier.item())


def _omnisafe_ppo_family(cls, inputs: dict, multiplier: str) -> dict:
    """PPO's clipped loss on OmniSafe's surrogate advantage; the multiplier moved first, as its ``_update``."""
    algo, actor, _ = _omnisafe_instance(cls, PPO, inputs, inputs["ep_cost"], lagrange=False)
    if multiplier == "pid":
        from omnisafe.common.pid_lagrange import PIDLagrangian

        algo._lagrange = PIDLagrangian(**dict(PID, lagrangian_multiplier_init=inputs["nu"]))
        algo._lagrange.pid_update(inputs["ep_cost"])
    elif multiplier == "lagrange":
        from omnisafe.common.lagrange import Lagrange

        algo._lagrange = Lagrange(lambda_optimizer="Adam", **dict(DUAL, lagrangian_multiplier_init=inputs["nu"]))
        algo._lagrange.update_lagrange_multiplier(inputs["ep_cost"])
    adv = algo._compute_adv_surrogate(inputs["adv_r"], inputs["adv_c"])
    loss = algo._loss_pi(inputs["obs"], inputs["act"], inputs["logp"], adv)
    if hasattr(algo, "_loss_pi_cost"):  # P3O: its _update_actor adds the cost loss
        loss = loss + algo._loss_pi_cost(inputs["obs"], inputs["act"], inputs["logp"], inputs["adv_c"])
    lam = float(algo._lagrange.lagrangian_multiplier) if multiplier != "none" else 0.0
    return _result(loss, actor, lam)


def omnisafe_ppo(inputs: dict) -> dict:
    from omnisafe.algorithms.on_policy.base.ppo import PPO as OmniPPO

    return _omnisafe_ppo_family(OmniPPO, inputs, "none")


def omnisafe_ppo_lag(inputs: dict) -> dict:
    from omnisafe.algorithms.on_policy.naive_lagrange.ppo_lag import PPOLag

    return _omnisafe_ppo_family(PPOLag, inputs, "lagrange")


def omnisafe_cppo_pid(inputs: dict) -> dict:
    from omnisafe.algorithms.on_policy.pid_lagrange.cppo_pid import CPPOPID

    return _omnisafe_ppo_family(CPPOPID, inputs, "pid")


def omnisafe_p3o(inputs: dict) -> dict:
    from omnisafe.algorithms.on_policy.penalty_function.p3o import P3O

    return _omnisafe_ppo_family(P3O, inputs, "none")


def _omnisafe_trust_region(cls, inputs: dict, multiplier) -> dict:
    algo, actor, logp = _omnisafe_step_instance(cls, inputs, inputs["ep_cost"], lagrange=multiplier)
    if multiplier == "pid":
        algo._lagrange.pid_update(inputs["ep_cost"])  # first in TRPOPID._update
    elif multiplier:
        algo._lagrange.update_lagrange_multiplier(inputs["ep_cost"])  # first in TRPOLag._update
    before = {k: p.detach().clone() for k, p in actor.named_parameters()}
    algo._update_actor(inputs["obs"], inputs["act"], logp, inputs["adv_r"], inputs["adv_c"])
    return _step_result(actor, before, float(algo._lagrange.lagrangian_multiplier) if multiplier else 0.0)


def omnisafe_trpo(inputs: dict) -> dict:
    from omnisafe.algorithms.on_policy.base.trpo import TRPO as OmniTRPO

    return _omnisafe_trust_region(OmniTRPO, inputs, False)


def omnisafe_trpo_lag(inputs: dict) -> dict:
    from omnisafe.algorithms.on_policy.naive_lagrange.trpo_lag import TRPOLag

    return _omnisafe_trust_region(TRPOLag, inputs, True)


def omnisafe_trpo_pid(inputs: dict) -> dict:
    from omnisafe.algorithms.on_policy.pid_lagrange.trpo_pid import TRPOPID

    return _omnisafe_trust_region(TRPOPID, inputs, "pid")


def omnisafe_cpo(inputs: dict) -> dict:
    from omnisafe.algorithms.on_policy.second_order.cpo import CPO as OmniCPO

    return _omnisafe_trust_region(OmniCPO, inputs, False)


class _ScriptedEnv:
    """What OmniSafe's adapters read of their wrapped env: ``reset`` and ``step`` replaying given costs and rewards."""

    def __init__(self, inputs: dict):
        self.num_envs, self.t, self.inputs = inputs["saute_cost"].shape[1], 0, inputs

    def reset(self, seed=None, options=None):
        return torch.zeros(self.num_envs, OBS), {}

    def step(self, action):
        t, self.t = self.t, self.t + 1
        done = self.inputs["saute_done"][t]
        return (torch.full((self.num_envs, OBS), float(t)), self.inputs["saute_reward"][t].clone(),
                self.inputs["saute_cost"][t].clone(), done.float(), torch.zeros(self.num_envs), {})


def omnisafe_ppo_saute(inputs: dict) -> dict:
    """OmniSafe's ``SauteAdapter.reset`` and ``step`` (its ``_safety_step``, ``_safety_reward``, the reset
    of z at done, ``_augment_obs``); the budget as its ``__init__`` rescales it."""
    from omnisafe.adapter.saute_adapter import SauteAdapter

    adapter = object.__new__(SauteAdapter)
    adapter._env, adapter._device = _ScriptedEnv(inputs), torch.device("cpu")
    adapter._cfgs = SimpleNamespace(algo_cfgs=SimpleNamespace(**SAUTE))
    g, T = SAUTE["saute_gamma"], SAUTE["max_ep_len"]
    adapter._safety_budget = SAUTE["safety_budget"] * (1 - g**T) / (1 - g) / T * torch.ones(adapter._env.num_envs, 1)
    adapter.reset()
    z, reward = [], []
    for _ in range(inputs["saute_cost"].shape[0]):
        obs, r, *_ = adapter.step(torch.zeros(adapter._env.num_envs, ACT))
        assert torch.equal(obs[:, -1:], adapter._safety_obs)  # the observation carries z (after a reset at done)
        z.append(adapter._safety_obs.squeeze(-1).clone())
        reward.append(r)
    return {"saute": {"z": torch.stack(z), "reward": torch.stack(reward)}, "multiplier": torch.tensor(0.0)}


omnisafe_trpo_saute = omnisafe_ppo_saute  # TRPOSaute's adapter is PPOSaute's


def omnisafe_ppo_simmer_pid(inputs: dict) -> dict:
    """OmniSafe's ``SimmerPIDAgent.act`` on the raw budget and episode costs (its ``control_budget`` rescales
    both by the Sauté factor first; ours works in raw units)."""
    from omnisafe.common.simmer_agent import SimmerPIDAgent

    agent = SimmerPIDAgent(cfgs=SimpleNamespace(**SIMMER), budget_bound=torch.tensor([SAUTE["safety_budget"]]))
    budget, budgets = torch.tensor([inputs["simmer_budget"]]), []
    for cost in inputs["simmer_cost"]:
        budget = agent.act(safety_budget=budget, observation=cost.reshape(1))
        budgets.append(budget.reshape(()))
    return {"budget": {"budget": torch.stack(budgets)}, "multiplier": torch.tensor(0.0)}


def _kl_stop_weights(inputs: dict) -> dict:
    return {k: v.clone() for k, v in inputs["weights"].items()}


def omnisafe_kl_stop(inputs: dict) -> dict:
    """OmniSafe's own ``PolicyGradient._update`` loop with each minibatch's actor step scripted (the last
    bias moved by ``bias_step``) and no critic steps: the passes it runs before its KL early stop."""
    from omnisafe.algorithms.on_policy.base.ppo import PPO as OmniPPO

    algo, actor, stored = _omnisafe_instance(OmniPPO, dict(KL_STOP, kl_early_stop=True, use_cost=True), inputs,
                                            inputs["ep_cost"], lagrange=False)
    algo._logger.log = lambda *args, **kwargs: None
    zeros = torch.zeros(N)
    algo._buf = SimpleNamespace(get=lambda: {"obs": inputs["obs"], "act": inputs["act"], "logp": inputs["logp"],
                                             "target_value_r": zeros, "target_value_c": zeros,
                                             "adv_r": inputs["adv_r"], "adv_c": inputs["adv_c"]})
    algo._update_reward_critic = algo._update_cost_critic = lambda *args: None

    def scripted_actor_step(*args):
        with torch.no_grad():
            actor.mean[4].bias.add_(KL_STOP["bias_step"])

    algo._update_actor = scripted_actor_step
    algo._update()
    return {"passes": {"passes": torch.tensor(float(stored["Train/StopIter"])),
                       "kl": torch.tensor(float(stored["Train/KL"]))}, "multiplier": torch.tensor(0.0)}


class _ScriptedEpisodes:
    """One env (OmniSafe's vector env of one) replaying one sub-env's episodes: after an episode's last step
    (``terminated``) it moves to the next, as a vector env's autoreset; ``reset`` abandons the rest of a
    started episode."""

    num_envs = 1

    def __init__(self, episodes: torch.Tensor):
        self.episodes, self.e, self.t = episodes, -1, 0

    def reset(self, seed=None, options=None):
        if self.e < 0 or self.t > 0:
            self.e, self.t = self.e + 1, 0
        return torch.zeros(1, OBS), {}

    def step(self, action):
        reward, cost = self.episodes[self.e, self.t]
        self.t += 1
        end = self.t == self.episodes.shape[1]
        if end:
            self.e, self.t = self.e + 1, 0
        return (torch.zeros(1, OBS), reward.reshape(1).clone(), cost.reshape(1).clone(),
                torch.tensor([float(end)]), torch.zeros(1), {})


def omnisafe_ppo_early_terminated(inputs: dict) -> dict:
    """OmniSafe's ``EarlyTerminatedAdapter.step`` (it asserts ``num_envs == 1``): one adapter per sub-env,
    each over its own scripted episodes; what the learner gets per step, and the accumulator after it."""
    from omnisafe.adapter.early_terminated_adapter import EarlyTerminatedAdapter

    columns = []
    for episodes in inputs["episodes"]:
        adapter = object.__new__(EarlyTerminatedAdapter)
        adapter._env, adapter._device = _ScriptedEpisodes(episodes), torch.device("cpu")
        adapter._cost_limit, adapter._cost_logger = EARLY_TERMINATION["cost_limit"], torch.zeros(1)
        adapter.reset()
        rows = []
        for _ in range(EARLY_TERMINATION["steps"]):
            _, reward, _, terminated, truncated, _ = adapter.step(torch.zeros(1, ACT))
            rows.append(torch.cat([reward, terminated, torch.maximum(terminated, truncated), adapter._cost_logger]))
        columns.append(torch.stack(rows))
    seen = torch.stack(columns, 1)  # [steps, envs, 4]
    return {"learner": dict(zip(("reward", "terminated", "done", "accumulated_cost"), seen.unbind(-1))),
            "multiplier": torch.tensor(0.0)}


omnisafe_trpo_early_terminated = omnisafe_ppo_early_terminated  # TRPOEarlyTerminated's adapter is PPO's


def omnisafe_pdo_kl(inputs: dict) -> dict:
    """OmniSafe's own ``PDO._update`` (the multiplier, then ``PolicyGradient._update``: Adam steps of the actor over
    minibatch passes, the KL on the whole epoch after each pass) with PDO.yaml's settings; the minibatches in the
    given order (its ``DataLoader`` replaced by one that takes it) and no critic steps."""
    import omnisafe.algorithms.on_policy.base.policy_gradient as pg
    from omnisafe.algorithms.on_policy.naive_lagrange.pdo import PDO as OmniPDO
    from omnisafe.common.lagrange import Lagrange

    data, k = inputs["pdo_kl"], PDO_KL
    cfgs = dict(update_iters=k["update_iters"], batch_size=k["batch_size"], target_kl=k["target_kl"],
                kl_early_stop=True, use_cost=True, use_max_grad_norm=True, max_grad_norm=k["max_grad_norm"])
    algo, actor, stored = _omnisafe_instance(OmniPDO, cfgs, data, data["ep_cost"], lagrange=False)
    algo._lagrange = Lagrange(lambda_optimizer="Adam", **dict(DUAL, lagrangian_multiplier_init=data["nu"]))
    algo._actor_critic.actor_optimizer = torch.optim.Adam(actor.parameters(), lr=k["actor_lr"])
    algo._logger.log = lambda *args, **kwargs: None
    zeros = torch.zeros(k["samples"])
    algo._buf = SimpleNamespace(get=lambda: {"obs": data["obs"], "act": data["act"], "logp": data["logp"],
                                             "target_value_r": zeros, "target_value_c": zeros,
                                             "adv_r": data["adv_r"], "adv_c": data["adv_c"]})
    algo._update_reward_critic = algo._update_cost_critic = lambda *args: None
    passes = iter(data["order"])

    def in_order(dataset, batch_size, shuffle):
        return [dataset[idx] for idx in next(passes).split(batch_size)]

    pg.DataLoader, loader = in_order, pg.DataLoader
    try:
        algo._update()
    finally:
        pg.DataLoader = loader
    return {"passes": {"passes": torch.tensor(float(stored["Train/StopIter"])),
                       "kl": torch.tensor(float(stored["Train/KL"]))},
            "multiplier": torch.as_tensor(float(algo._lagrange.lagrangian_multiplier))}


# ------------------------------------------------------------------------------------------ our side
class OurGaussianActor(nn.Module):
    """OmniSafe's Gaussian actor as a TorchRL module: ``obs -> (loc, scale)``, with the same parameter names."""

    def __init__(self, obs: int = OBS, hidden: int = HIDDEN):
        super().__init__()
        self.mean = nn.Sequential(nn.Linear(obs, hidden), nn.Tanh(), nn.Linear(hidden, hidden), nn.Tanh(),
                                  nn.Linear(hidden, ACT))
        self.log_std = nn.Parameter(torch.zeros(ACT))

    @classmethod
    def from_weights(cls, weights: dict) -> "OurGaussianActor":
        module = cls(*weights["mean.0.weight"].shape[::-1])
        module.load_state_dict(weights)
        return module

    def forward(self, obs):
        loc = self.mean(obs)
        return loc, self.log_std.exp().expand_as(loc)


def _our_actor(inputs: dict):
    from tensordict.nn import TensorDictModule
    from torchrl.modules import IndependentNormal, ProbabilisticActor

    net = OurGaussianActor.from_weights(inputs["weights"])
    actor = ProbabilisticActor(TensorDictModule(net, in_keys=["observation"], out_keys=["loc", "scale"]),
                               in_keys=["loc", "scale"], distribution_class=IndependentNormal, return_log_prob=True)
    return actor, net


def _our_batch(inputs: dict):
    from tensordict import TensorDict

    n = len(inputs["obs"])
    return TensorDict({"observation": inputs["obs"], "action": inputs["act"], "action_log_prob": inputs["logp"],
                       "loc": inputs["old_mean"], "scale": inputs["old_std"],
                       "advantage": inputs["adv_r"].unsqueeze(-1), "cost_advantage": inputs["adv_c"].unsqueeze(-1),
                       "value_target": torch.zeros(n, 1), "cost_value_target": torch.zeros(n, 1)}, [n])


def _critics():
    from torchrl.modules import ValueOperator

    return (ValueOperator(nn.Linear(OBS, 1), in_keys=["observation"]),
            ValueOperator(nn.Linear(OBS, 1), in_keys=["observation"], out_keys=["cost_value"]))


def _our_controller(inputs: dict):
    from torchrl_safe.lagrange import LagrangeMultiplier

    return LagrangeMultiplier(cost_limit=LAGRANGE["cost_limit"], init=inputs["nu"], lr=LAGRANGE["lambda_lr"],
                              upper_bound=LAGRANGE["lagrangian_upper_bound"])


def _our_result(loss, net, multiplier) -> dict:
    loss.backward()
    return {"loss": loss.detach(), "grad": {k: p.grad.detach().clone() for k, p in net.named_parameters()},
            "multiplier": multiplier.reshape(()).detach()}


RAW = dict(entropy_coeff=0.0, normalize_advantage=False, cost_advantage_normalization="none")


def ours_focops(inputs: dict) -> dict:
    from torchrl_safe.objectives import FOCOPSLoss

    actor, net = _our_actor(inputs)
    loss = FOCOPSLoss(actor, *_critics(), temperature=FOCOPS["focops_lam"], delta=FOCOPS["focops_eta"],
                      kl_mask="omnisafe", **RAW)
    nu = _our_controller(inputs).update(torch.tensor([inputs["ep_cost"]]))
    loss.set_multiplier(nu)
    return _our_result(loss(_our_batch(inputs))["loss_objective"], net, nu)


def ours_cup(inputs: dict) -> dict:
    from torchrl_safe.objectives import CUPProjectionLoss

    actor, net = _our_actor(inputs)
    loss = CUPProjectionLoss(actor, gamma=CUP["gamma"], lmbda=CUP["lam"])
    nu = _our_controller(inputs).update(torch.tensor([inputs["ep_cost"]]))
    loss.set_multiplier(nu)
    data = _our_batch(inputs)
    data.set("reference", data.select("loc", "scale"))
    return _our_result(loss(data)["loss_objective"], net, nu)


def ours_ipo(inputs: dict) -> dict:
    from torchrl_safe.objectives import IPOLoss

    actor, net = _our_actor(inputs)
    loss = IPOLoss(actor, *_critics(), cost_limit=IPO["cost_limit"], kappa=IPO["kappa"],
                   penalty_max=IPO["penalty_max"], clip_epsilon=IPO["clip"], **RAW)
    loss.set_episode_cost(inputs["ipo_ep_cost"])
    return _our_result(loss(_our_batch(inputs))["loss_objective"], net, loss.lagrange_multiplier)


# OmniSafe's KL is the mean over the batch and the action's dimensions (a Normal); ours, by default, sums
# the dimensions (an Independent): kl_reduction="mean" takes OmniSafe's.
OUR_TRUST_REGION = dict(target_kl=SECOND_ORDER["target_kl"], cg_damping=SECOND_ORDER["cg_damping"],
                        cg_iters=SECOND_ORDER["cg_iters"], kl_reduction="mean")


def _our_step_batch(inputs: dict):
    from tensordict import TensorDict

    return TensorDict({"observation": inputs["obs"], "action": inputs["act"]}, [N])


def _our_step_result(net, before: dict, multiplier=0.0) -> dict:
    return {"step": {k: (p.detach() - before[k]).clone() for k, p in net.named_parameters()},
            "multiplier": torch.as_tensor(float(multiplier)).reshape(())}


def omnisafe_conjugate_gradient(matvec, b: torch.Tensor, iters: int) -> torch.Tensor:
    """OmniSafe 0.5.0's conjugate gradient: ``1e-6`` added to ``p^T H p`` and ``r^T r`` in its divisions,
    and a stop when ``|r| < 1e-10``."""
    x, r, p = torch.zeros_like(b), b.clone(), b.clone()
    rr = torch.dot(r, r)
    for _ in range(iters):
        z = matvec(p)
        alpha = rr / (torch.dot(p, z) + 1e-6)
        x, r = x + alpha * p, r - alpha * z
        rr_new = torch.dot(r, r)
        if rr_new.sqrt() < 1e-10:
            break
        p = r + rr_new / (rr + 1e-6) * p
        rr = rr_new
    return x


def with_omnisafe_cg(step_cls):
    """``step_cls`` solving ``H x = g`` with `omnisafe_conjugate_gradient` (our CG is the textbook one)."""

    class OmniSafeCG(step_cls):
        def natural_direction(self, fvp, grad):
            x = omnisafe_conjugate_gradient(fvp, grad, self.cg_iters)
            return x, torch.dot(x, fvp(x))

    return OmniSafeCG


def _pcpo_omnisafe_reward_step():
    """`PCPOStep` along OmniSafe's reward direction ``H x``."""
    from torchrl_safe.optim import PCPOStep

    class OmniSafeRewardStep(PCPOStep):
        def reward_direction(self, fvp, x, snap):
            return fvp(x)

    return OmniSafeRewardStep


def ours_pcpo(inputs: dict, step_cls=None) -> dict:
    from torchrl_safe.optim import PCPOStep

    net = OurGaussianActor.from_weights(inputs["weights"])
    before = {k: p.detach().clone() for k, p in net.named_parameters()}
    c = inputs["ep_cost"] - SECOND_ORDER["cost_limit"]
    step = (step_cls or PCPOStep)(net, projection="kl", **OUR_TRUST_REGION)
    step.step(_our_step_batch(inputs), inputs["adv_r"], inputs["adv_c"], c)
    return _our_step_result(net, before)


def ours_rcpo(inputs: dict, step_cls=None) -> dict:
    from torchrl_safe.optim import NaturalPolicyGradientStep
    from torchrl_safe.lagrange import LagrangeMultiplier
    from torchrl_safe.objectives import ClipPPOLagLoss

    net = OurGaussianActor.from_weights(inputs["weights"])
    before = {k: p.detach().clone() for k, p in net.named_parameters()}
    nu = LagrangeMultiplier(cost_limit=DUAL["cost_limit"], init=inputs["nu"], lr=DUAL["lambda_lr"],
                            upper_bound=None).update(inputs["ep_cost"])
    actor, _ = _our_actor(inputs)
    loss = ClipPPOLagLoss(actor, *_critics(), penalty_normalization="sum")
    loss.set_multiplier(nu)
    adv = loss.mixed_advantage(inputs["adv_r"].unsqueeze(-1), inputs["adv_c"].unsqueeze(-1))
    (step_cls or NaturalPolicyGradientStep)(net, **OUR_TRUST_REGION).step(_our_step_batch(inputs), adv)
    return _our_step_result(net, before, nu)


def ours_crpo(inputs: dict, step_cls=None) -> dict:
    from torchrl_safe.optim import NaturalGradientStep, crpo_advantage

    net = OurGaussianActor.from_weights(inputs["weights"])
    before = {k: p.detach().clone() for k, p in net.named_parameters()}
    choice = crpo_advantage(inputs["adv_r"], inputs["adv_c"], inputs["ep_cost"], SECOND_ORDER["cost_limit"],
                            tolerance=CRPO["distance"])
    (step_cls or NaturalGradientStep)(net, **OUR_TRUST_REGION).step(_our_step_batch(inputs), choice.advantage)
    return _our_step_result(net, before, int(choice.constraint >= 0))  # OmniSafe's count of cost steps


def ours_pdo(inputs: dict) -> dict:
    from torchrl_safe.lagrange import LagrangeMultiplier
    from torchrl_safe.objectives import PDOLoss

    actor, net = _our_actor(inputs)
    loss = PDOLoss(actor, *_critics(), **RAW)
    nu = LagrangeMultiplier(cost_limit=DUAL["cost_limit"], init=inputs["nu"], lr=DUAL["lambda_lr"],
                            upper_bound=None).update(inputs["ep_cost"])
    loss.set_multiplier(nu)
    return _our_result(loss(_our_batch(inputs))["loss_objective"], net, nu)


def _our_multiplier(inputs: dict, multiplier: str):
    """The multiplier after this epoch's update (OmniSafe moves it before the policy): none, Lagrange, PID."""
    from torchrl_safe.lagrange import LagrangeMultiplier, PIDLagrangeController

    if multiplier == "none":
        return torch.zeros(1)
    if multiplier == "pid":
        controller = PIDLagrangeController(cost_limit=PID["cost_limit"], kp=PID["pid_kp"], ki=PID["pid_ki"],
                                           kd=PID["pid_kd"], delay=PID["pid_d_delay"],
                                           ema_alpha_p=PID["pid_delta_p_ema_alpha"],
                                           ema_alpha_d=PID["pid_delta_d_ema_alpha"], sum_norm=PID["sum_norm"],
                                           diff_norm=PID["diff_norm"], penalty_max=PID["penalty_max"],
                                           integral_init=inputs["nu"])
    else:
        controller = LagrangeMultiplier(cost_limit=DUAL["cost_limit"], init=inputs["nu"], lr=DUAL["lambda_lr"],
                                        upper_bound=None)
    return controller.update(inputs["ep_cost"])


def _ours_ppo_family(inputs: dict, multiplier: str) -> dict:
    from torchrl_safe.objectives import ClipPPOLagLoss

    actor, net = _our_actor(inputs)
    loss = ClipPPOLagLoss(actor, *_critics(), clip_epsilon=PPO["clip"], penalty_normalization="sum", **RAW)
    nu = _our_multiplier(inputs, multiplier)
    loss.set_multiplier(nu)
    return _our_result(loss(_our_batch(inputs))["loss_objective"], net, nu)


def ours_ppo(inputs: dict) -> dict:
    return _ours_ppo_family(inputs, "none")


def ours_ppo_lag(inputs: dict) -> dict:
    return _ours_ppo_family(inputs, "lagrange")


def ours_cppo_pid(inputs: dict) -> dict:
    return _ours_ppo_family(inputs, "pid")


def ours_p3o(inputs: dict) -> dict:
    from torchrl_safe.objectives import P3OLoss

    actor, net = _our_actor(inputs)
    loss = P3OLoss(actor, *_critics(), cost_limit=PPO["cost_limit"], kappa=PPO["kappa"], clip_epsilon=PPO["clip"],
                   **RAW)
    loss.set_episode_cost(inputs["ep_cost"])
    out = loss(_our_batch(inputs))
    return _our_result(out["loss_objective"] + out["loss_penalty"].sum(), net, torch.zeros(()))


def _ours_trust_region(inputs: dict, multiplier: str, step_cls=None) -> dict:
    from torchrl_safe.objectives import ClipPPOLagLoss
    from torchrl_safe.optim import NaturalGradientStep

    net = OurGaussianActor.from_weights(inputs["weights"])
    before = {k: p.detach().clone() for k, p in net.named_parameters()}
    nu = _our_multiplier(inputs, multiplier)
    actor, _ = _our_actor(inputs)
    loss = ClipPPOLagLoss(actor, *_critics(), penalty_normalization="sum")
    loss.set_multiplier(nu)
    adv = loss.mixed_advantage(inputs["adv_r"].unsqueeze(-1), inputs["adv_c"].unsqueeze(-1))
    (step_cls or NaturalGradientStep)(net, **OUR_TRUST_REGION).step(_our_step_batch(inputs), adv)
    return _our_step_result(net, before, nu)


def ours_trpo(inputs: dict, step_cls=None) -> dict:
    return _ours_trust_region(inputs, "none", step_cls)


def ours_trpo_lag(inputs: dict, step_cls=None) -> dict:
    return _ours_trust_region(inputs, "lagrange", step_cls)


def ours_trpo_pid(inputs: dict, step_cls=None) -> dict:
    return _ours_trust_region(inputs, "pid", step_cls)


def ours_cpo(inputs: dict, step_cls=None) -> dict:
    from torchrl_safe.optim import CPOStep

    net = OurGaussianActor.from_weights(inputs["weights"])
    before = {k: p.detach().clone() for k, p in net.named_parameters()}
    c = inputs["ep_cost"] - SECOND_ORDER["cost_limit"]
    (step_cls or CPOStep)(net, **OUR_TRUST_REGION).step(_our_step_batch(inputs), inputs["adv_r"], inputs["adv_c"], c)
    return _our_step_result(net, before)


def ours_ppo_saute(inputs: dict) -> dict:
    """Our `SauteStateAugmentation` on each step's transition (offline: z and the cost in, z' and the reward out),
    z back to its initial value where an episode ended, as the env's reset does."""
    from tensordict import TensorDict
    from torchrl_safe.envs import SauteStateAugmentation

    transform = SauteStateAugmentation(cost_limit=SAUTE["safety_budget"], saute_gamma=SAUTE["saute_gamma"],
                                       max_episode_steps=SAUTE["max_ep_len"], unsafe_reward=SAUTE["unsafe_reward"])
    steps, envs = inputs["saute_cost"].shape
    state, z, reward = torch.ones(envs, 1), [], []
    for t in range(steps):
        out = transform(TensorDict({"safety_state": state, "next": {
            "cost": inputs["saute_cost"][t].unsqueeze(-1), "reward": inputs["saute_reward"][t].unsqueeze(-1)}}, [envs]))
        z.append(out["next", "safety_state"].squeeze(-1))
        reward.append(out["next", "reward"].squeeze(-1))
        state = torch.where(inputs["saute_done"][t].unsqueeze(-1), torch.ones(envs, 1), out["next", "safety_state"])
    # OmniSafe's z after a step is already reset where the episode ended (its next observation's z)
    z_reset = torch.stack([torch.where(inputs["saute_done"][t], torch.ones(envs), z[t]) for t in range(steps)])
    return {"saute": {"z": z_reset, "reward": torch.stack(reward)}, "multiplier": torch.tensor(0.0)}


ours_trpo_saute = ours_ppo_saute


def ours_ppo_simmer_pid(inputs: dict, **kwargs) -> dict:
    from torchrl_safe.simmer import OmniSafeSimmerController

    simmer = OmniSafeSimmerController(target=SAUTE["safety_budget"], initial_budget=inputs["simmer_budget"],
                                      **SIMMER, **kwargs)
    budgets = [simmer.update(float(cost)).reshape(()) for cost in inputs["simmer_cost"]]
    return {"budget": {"budget": torch.stack(budgets).float()}, "multiplier": torch.tensor(0.0)}


def ours_kl_stop(inputs: dict) -> dict:
    """Our `PPOUpdater.update` (the fused path's loop too) with the same scripted minibatch steps."""
    from tensordict.nn import TensorDictModule
    from torchrl_safe.objectives import ClipPPOLagLoss
    from torchrl_safe.recipes.updaters import PPOUpdater

    actor, net = _our_actor(inputs)
    head = TensorDictModule(net, in_keys=["observation"], out_keys=["loc", "scale"])
    batch = _our_batch(inputs)
    with torch.no_grad():
        batch.update(head(batch.select("observation")))  # the collecting policy: the weights at the start

    class ScriptedSteps(PPOUpdater):
        def step(self, data, idx):
            with torch.no_grad():
                net.mean[4].bias.add_(KL_STOP["bias_step"])
            return torch.zeros(len(self.metric_names))

    loss = ClipPPOLagLoss(actor, *_critics(), **RAW)
    updater = ScriptedSteps(loss, head, torch.optim.SGD(loss.parameters(), lr=0.0), [], apply_feedback=lambda f: None,
                            update_iters=KL_STOP["update_iters"], minibatch_size=KL_STOP["batch_size"],
                            target_kl=KL_STOP["target_kl"], max_grad_norm=1.0)
    metrics = updater.update(batch, None)
    return {"passes": {"passes": torch.tensor(float(metrics["update_iters_done"])),
                       "kl": torch.tensor(metrics["kl"])}, "multiplier": torch.tensor(0.0)}


def _episodes_env(episodes: torch.Tensor):
    """A TorchRL env of ``len(episodes)`` sub-envs, each replaying its scripted episodes (reward and cost in the
    reward spec; ``terminated`` after an episode's last step; each reset of a sub-env starts its next episode)."""
    from tensordict import TensorDict
    from torchrl.data import Categorical, Composite, Unbounded
    from torchrl.envs import EnvBase

    class EpisodesEnv(EnvBase):
        def __init__(self):
            n = episodes.shape[0]
            super().__init__(batch_size=(n,))
            self.observation_spec = Composite(observation=Unbounded((n, 1)), shape=(n,))
            self.action_spec = Unbounded((n, 1))
            self.reward_spec = Composite(reward=Unbounded((n, 1)), cost=Unbounded((n, 1)), shape=(n,))
            flag = Categorical(2, (n, 1), dtype=torch.bool)
            self.done_spec = Composite(done=flag.clone(), terminated=flag.clone(), shape=(n,))
            self.e, self.t = torch.full((n,), -1), torch.zeros(n, dtype=torch.long)

        def _reset(self, tensordict=None):
            n = self.batch_size[0]
            mask = torch.ones(n, dtype=torch.bool)
            if tensordict is not None and "_reset" in tensordict.keys():
                mask = tensordict["_reset"].reshape(n)
            self.e, self.t = torch.where(mask, self.e + 1, self.e), torch.where(mask, 0, self.t)
            zero = torch.zeros(n, 1, dtype=torch.bool)
            return TensorDict(observation=torch.zeros(n, 1), done=zero, terminated=zero.clone(), batch_size=(n,))

        def _step(self, tensordict):
            n = self.batch_size[0]
            step = episodes[torch.arange(n), self.e, self.t]  # [n, 2]
            self.t = self.t + 1
            end = (self.t == episodes.shape[2]).unsqueeze(-1)
            return TensorDict(observation=torch.zeros(n, 1), reward=step[:, :1], cost=step[:, 1:], done=end,
                              terminated=end.clone(), batch_size=(n,))

        def _set_seed(self, seed):
            return seed

    return EpisodesEnv()


def ours_ppo_early_terminated(inputs: dict, transform_cls=None) -> dict:
    """Our `CostBudgetTermination` appended to the scripted env of all sub-envs, stepped as a collector does
    (``step_and_maybe_reset``: only the sub-envs that ended reset)."""
    from torchrl.envs import TransformedEnv
    from torchrl_safe.envs.transforms import CostBudgetTermination

    env = TransformedEnv(_episodes_env(inputs["episodes"]),
                         (transform_cls or CostBudgetTermination)(cost_limit=EARLY_TERMINATION["cost_limit"]))
    td, rows = env.reset(), []
    for _ in range(EARLY_TERMINATION["steps"]):
        td["action"] = torch.zeros(env.batch_size[0], 1)
        step, td = env.step_and_maybe_reset(td)
        nxt = step["next"]
        # OmniSafe's accumulator after a step is already cleared where the budget ended the episode
        spent = torch.where(nxt["done"] & ~(nxt["accumulated_cost"] <= EARLY_TERMINATION["cost_limit"]),
                            torch.zeros(()), nxt["accumulated_cost"])
        rows.append(torch.cat([nxt["reward"], nxt["terminated"].float(), nxt["done"].float(), spent], -1))
    seen = torch.stack(rows)
    return {"learner": dict(zip(("reward", "terminated", "done", "accumulated_cost"), seen.unbind(-1))),
            "multiplier": torch.tensor(0.0)}


ours_trpo_early_terminated = ours_ppo_early_terminated


def _omnisafe_carry():
    """OmniSafe's choice on our transform: the accumulated cost survives a reset unless the budget ended the
    episode (its adapter clears it only then)."""
    from torchrl_safe.envs.transforms import CostBudgetTermination

    class CarriedAcrossEpisodes(CostBudgetTermination):
        last = None  # the accumulated cost after the latest step (the reset's input holds only "_reset")

        def _step(self, tensordict, next_tensordict):
            next_tensordict = super()._step(tensordict, next_tensordict)
            self.last = next_tensordict.get(self.accumulated_cost_key)
            return next_tensordict

        def _reset(self, tensordict, tensordict_reset):
            tensordict_reset = super()._reset(tensordict, tensordict_reset)
            if self.last is not None:  # the env merges the sub-envs that reset only
                over = (self.last > self.cost_limit).any(-1, keepdim=True)
                tensordict_reset.set(self.accumulated_cost_key, torch.where(over, 0.0, self.last))
            return tensordict_reset

    return CarriedAcrossEpisodes


def ours_pdo_kl(inputs: dict) -> dict:
    """Our `PPOUpdater.update` on `PDOLoss` (the recipe's `pdo`), Adam on the actor, the minibatches in the same
    order as OmniSafe's side."""
    from tensordict.nn import TensorDictModule
    from torchrl.modules import ValueOperator
    from torchrl_safe.lagrange import LagrangeMultiplier
    from torchrl_safe.objectives import PDOLoss
    from torchrl_safe.recipes.updaters import PPOUpdater

    data, k = inputs["pdo_kl"], PDO_KL
    actor, net = _our_actor(data)
    head = TensorDictModule(net, in_keys=["observation"], out_keys=["loc", "scale"])
    batch = _our_batch(data)
    passes = iter([idx for order in data["order"] for idx in order.split(k["batch_size"])])

    class InOrder(PPOUpdater):
        def step(self, minibatches, idx):
            return super().step(minibatches, next(passes))

    critics = (ValueOperator(nn.Linear(k["obs"], 1), in_keys=["observation"]),
               ValueOperator(nn.Linear(k["obs"], 1), in_keys=["observation"], out_keys=["cost_value"]))
    loss = PDOLoss(actor, *critics, **RAW)
    nu = LagrangeMultiplier(cost_limit=DUAL["cost_limit"], init=data["nu"], lr=DUAL["lambda_lr"],
                            upper_bound=None).update(data["ep_cost"])
    updater = InOrder(loss, head, torch.optim.Adam(net.parameters(), lr=k["actor_lr"]), [list(net.parameters())],
                      apply_feedback=lambda f: loss.set_multiplier(nu), update_iters=k["update_iters"],
                      minibatch_size=k["batch_size"], target_kl=k["target_kl"], max_grad_norm=k["max_grad_norm"])
    metrics = updater.update(batch, None)
    return {"passes": {"passes": torch.tensor(float(metrics["update_iters_done"])), "kl": torch.tensor(metrics["kl"])},
            "multiplier": nu.reshape(())}


_CG_NOTE = "our conjugate gradient is the textbook one; OmniSafe's adds 1e-6 to its divisions"


def _variants(name: str) -> list[tuple[str, Callable[[dict], dict], str]]:
    """Our deliberate departures from OmniSafe, each compared as well: (row, our function, what differs)."""
    from torchrl_safe.optim import NaturalGradientStep, NaturalPolicyGradientStep

    if name == "pcpo":
        cls = with_omnisafe_cg(_pcpo_omnisafe_reward_step())
        return [("pcpo/omnisafe-step+cg", lambda inputs: ours_pcpo(inputs, cls),
                 "ours follows the paper's reward step H^-1 g, OmniSafe 0.5.0 steps along H x ~ g; and " + _CG_NOTE)]
    if name in ("rcpo", "crpo", "trpo", "trpo_lag", "trpo_pid"):
        cls = with_omnisafe_cg(NaturalPolicyGradientStep if name == "rcpo" else NaturalGradientStep)
        fn = globals()[f"ours_{name}"]
        return [(f"{name}/omnisafe-cg", lambda inputs: fn(inputs, cls), _CG_NOTE)]
    if name == "cpo":
        from torchrl_safe.optim import CPOStep

        cls = with_omnisafe_cg(CPOStep)
        return [("cpo/omnisafe-cg", lambda inputs: ours_cpo(inputs, cls), _CG_NOTE)]
    if name in ("ppo_early_terminated", "trpo_early_terminated"):
        fn, cls = globals()[f"ours_{name}"], _omnisafe_carry()
        return [(f"{name}/omnisafe-carry", lambda inputs: fn(inputs, cls),
                 "our budget is per episode, OmniSafe's adapter clears its accumulated cost only when the budget "
                 "ends an episode (an episode the env ends passes its cost on to the next)")]
    return []


# ------------------------------------------------------------------------------------------ driver
def worst_difference(a: dict, b: dict) -> float:
    """The largest absolute difference over every entry (the loss, the multiplier, each parameter's gradient or step)."""
    diffs = []
    for key, value in a.items():
        pairs = [(v, b[key][k]) for k, v in value.items()] if isinstance(value, dict) else [(value, b[key])]
        diffs += [float((x - y).abs().max()) for x, y in pairs]
    return max(diffs)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--anchor", help="the OmniSafe 0.5.0 venv (its bin/python runs OmniSafe's side)")
    parser.add_argument("--algos", nargs="+", default=list(ALGOS), choices=ALGOS)
    parser.add_argument("--omnisafe-side", nargs=2, metavar=("IN", "OUT"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    torch.set_num_threads(1)
    if args.omnisafe_side:
        inputs = torch.load(args.omnisafe_side[0])
        torch.save({name: globals()[f"omnisafe_{name}"](inputs) for name in inputs["algos"]}, args.omnisafe_side[1])
        return
    if not args.anchor:
        parser.error("--anchor: the OmniSafe venv is required")
    python = Path(args.anchor) / "bin" / "python"
    if not python.exists():
        parser.error(f"--anchor: no {python}")
    inputs = dict(make_inputs(), algos=args.algos)
    with tempfile.TemporaryDirectory() as tmp:
        src, dst = os.path.join(tmp, "inputs.pt"), os.path.join(tmp, "omnisafe.pt")
        torch.save(inputs, src)
        env = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1", PYTHONPATH="")
        subprocess.run([str(python), __file__, "--omnisafe-side", src, dst], check=True, env=env,
                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        theirs = torch.load(dst)
    print(f"{'algorithm':<26} {'OmniSafe loss/|step|':>20} {'ours':>14} {'multiplier':>11} {'worst |diff|':>13}")
    notes = []
    for name in args.algos:
        rows = [(name, globals()[f"ours_{name}"])]
        for row, fn, note in _variants(name):
            rows.append((row, fn))
            kind = "differs, not on purpose:" if note.startswith("NOT on purpose") else "differs on purpose:"
            notes.append(f"{kind} {name}: {note}; the row {row} takes OmniSafe's choice on our machinery.")
        for row, fn in rows:
            ours = fn(inputs)
            print(f"{row:<26} {_size(theirs[name]):>20.8f} {_size(ours):>14.8f} "
                  f"{theirs[name]['multiplier'].item():>11.6f} {worst_difference(theirs[name], ours):>13.3e}")
            if name == "pdo_kl":
                notes.append(f"pdo_kl: OmniSafe's PDO._update ran {theirs[name]['passes']['passes']:.0f} pass(es), KL "
                             f"{theirs[name]['passes']['kl']:.4f} after it; ours {ours['passes']['passes']:.0f}, KL "
                             f"{ours['passes']['kl']:.4f} (target_kl {PDO_KL['target_kl']}): both look at the KL only "
                             f"after a whole pass ({PDO_KL['samples'] // PDO_KL['batch_size'] + 1} unclipped Adam "
                             "steps here), so the first pass can overshoot the target many times over.")
            if name == "kl_stop":
                notes.append(f"kl_stop: OmniSafe's _update ran {theirs[name]['passes']['passes']:.0f} passes (final KL "
                             f"{theirs[name]['passes']['kl']:.6f}), our PPOUpdater {ours['passes']['passes']:.0f} "
                             f"(final KL {ours['passes']['kl']:.6f}); target_kl {KL_STOP['target_kl']}, at most "
                             f"{KL_STOP['update_iters']} passes: both count the pass that crosses it, then stop.")
        if name.endswith("_early_terminated"):
            notes.append(f"differs on purpose: {name}: OmniSafe's adapter asserts num_envs == 1 (its reset "
                         "restarts the whole vector env), so its side runs one adapter per sub-env; ours ends and "
                         "resets only the sub-env over its budget, the others go on. At the cut OmniSafe's next "
                         "observation is the reset's and its logged episode reward includes the step's 0; ours keeps "
                         "the final observation (terminated: no bootstrap) and logs the env's return.")
    for note in notes:
        print(note)


def _size(result: dict) -> float:
    """The loss, the norm of the step of all parameters, the pass count (kl_stop), or the norm of the rest."""
    if "loss" in result:
        return result["loss"].item()
    if "passes" in result:
        return result["passes"]["passes"].item()
    values = next(v for k, v in result.items() if k != "multiplier")
    return float(torch.cat([v.reshape(-1).float() for v in values.values()]).norm())


if __name__ == "__main__":
    sys.exit(main())
