"""The packed step's policy terms (fast/policy_terms.py) for FOCOPS, IPO, PDO and the penalty losses: each
derivative against autograd through the loss module, and a whole epoch against the loss-module update."""

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.objectives import ValueEstimators

from torchrl_safe.objectives import CELUPenaltyLoss, FOCOPSLoss, IPOLoss, P3OLoss, PDOLoss
from torchrl_safe.recipes import TrainConfig
from torchrl_safe.recipes.algorithms.ppo import shared_loss_kwargs
from torchrl_safe.recipes.fast import FusedPPOUpdater
from torchrl_safe.recipes.feedback import ConstraintFeedback
from torchrl_safe.recipes.models import gaussian_kl, make_actor, make_critic
from torchrl_safe.recipes.updaters import PPOUpdater

OBS, ACT, N = 5, 2, 80

#: name -> (loss class, its keyword arguments, constraints, J_C given to set_episode_cost or None)
VARIANTS = {
    "focops_per_sample": (FOCOPSLoss, dict(temperature=1.5), 1, None),
    "focops_omnisafe_2": (FOCOPSLoss, dict(kl_mask="omnisafe", penalty_normalization="none"), 2, None),
    "ipo": (IPOLoss, dict(cost_limit=25.0, kappa=0.5), 1, [24.0]),
    "ipo_2": (IPOLoss, dict(cost_limit=[25.0, 10.0], kappa=0.5), 2, [20.0, 12.0]),  # one beyond its limit
    "pdo": (PDOLoss, dict(), 1, None),
    "pdo_none_2": (PDOLoss, dict(penalty_normalization="none"), 2, None),
    "ip3o": (CELUPenaltyLoss, dict(cost_limit=25.0, alpha=0.5, eta=3.0), 1, [25.0]),
    "ip3o_cut_clip_horizon_2": (CELUPenaltyLoss, dict(cost_limit=[25.0, 10.0], alpha=0.5, eta=3.0, cut_h=0.2,
                                                      clip_cost_ratio=True, horizon_factor=True), 2, [27.0, 9.5]),
    "p3o": (P3OLoss, dict(cost_limit=25.0, kappa=3.0), 1, [25.2]),
    "p3o_clip_2": (P3OLoss, dict(cost_limit=[25.0, 10.0], kappa=3.0, clip_cost_ratio=True), 2, [25.2, 9.5]),
}


def build(name, fused, *, target_kl=None, update_iters=4, minibatch_size=16, critic_l2=0.001, on_policy=False):
    """`(loss, updater, batch, feedback)` of a variant, the same for both paths: the batch collected by a
    policy the actor has since moved from, or (`on_policy`) by the actor as it is (ratios and KLs from 1 and 0)."""
    cls, kwargs, m, episode_cost = VARIANTS[name]
    torch.manual_seed(0)
    actor = make_actor(OBS, ACT, (8, 8))
    critic, cost_critic = make_critic(OBS, (8, 8)), make_critic(OBS, (8, 8), out_key="cost_value", num_outputs=m)
    shared = shared_loss_kwargs(TrainConfig(critic_l2_coeff=critic_l2))
    if cls in (CELUPenaltyLoss, P3OLoss):
        shared.pop("penalty_normalization", None)
    loss = cls(actor, critic, cost_critic, num_constraints=m, **kwargs, **shared)
    loss.make_value_estimator(ValueEstimators.GAE, gamma=0.9, lmbda=0.95)
    opt = torch.optim.Adam([{"params": actor.parameters(), "lr": 3e-3},
                            {"params": [*critic.parameters(), *cost_critic.parameters()], "lr": 1e-3}])
    if episode_cost is None:
        def apply(feedback):
            loss.set_multiplier(feedback.multiplier)
    else:
        def apply(feedback):
            loss.set_episode_cost(feedback.episode_cost)
    updater_kwargs = dict(clip_groups=[list(actor.parameters()), list(critic.parameters()),
                                       list(cost_critic.parameters())], update_iters=update_iters,
                          minibatch_size=minibatch_size, target_kl=target_kl, max_grad_norm=0.5, apply_feedback=apply)
    updater = (FusedPPOUpdater.build(loss, actor.module[0], opt, **updater_kwargs) if fused
               else PPOUpdater(loss, actor.module[0], opt, **updater_kwargs))
    g = torch.Generator().manual_seed(1)
    with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):  # sampled actions, as a collector's
        batch = actor(TensorDict({"observation": torch.randn(N, OBS, generator=g)}, [N]))
        batch.update({"advantage": torch.randn(N, 1, generator=g), "cost_advantage": torch.randn(N, m, generator=g),
                      "value_target": torch.randn(N, 1, generator=g),
                      "cost_value_target": torch.randn(N, m, generator=g)})
        for p in actor.module[0].module.mean.parameters():  # ratios off 1, some clipped; KLs off 0
            p.add_(0.3 * torch.randn(p.shape, generator=g))
        if on_policy:
            batch.update(actor(batch.select("observation")).select("action", "loc", "scale", "action_log_prob"))
    if on_policy:
        loss.delta = 0.002  # FOCOPS: the mask bites during the epoch
    elif cls is FOCOPSLoss:  # half the samples masked at the start
        with torch.no_grad():
            new = actor.module[0](batch.select("observation"))
            loss.delta = float(gaussian_kl(new["loc"], new["scale"], batch["loc"], batch["scale"]).median())
    cost = torch.zeros(m) if episode_cost is None else torch.tensor(episode_cost)
    feedback = ConstraintFeedback.of(cost, torch.tensor(kwargs.get("cost_limit", 0.0)).expand(m),
                                     torch.tensor([0.6, 1.5][:m]), 1)
    return loss, updater, batch, feedback


@pytest.mark.parametrize("name", VARIANTS)
def test_packed_gradient_equals_autograd_through_the_loss(name):
    """The packed step's gradient (before the clip and Adam) is autograd's through the loss module's forward."""
    loss, packed, batch, feedback = build(name, True)
    assert type(packed) is FusedPPOUpdater
    packed.apply_feedback(feedback)
    data = packed.begin_epoch(batch)
    grads = []
    packed.adam.step = lambda: grads.append(packed.packed.grad.clone())  # stop before the clip and Adam
    idx = torch.randperm(N, generator=torch.Generator().manual_seed(3))[:40]
    values = packed.step(data, idx)
    out = loss(batch[idx])
    sum(v for k, v in out.items() if k.startswith("loss_")).backward()
    views = dict((id(p), v) for p, v in packed.packed.views(grads[0]))
    params = list(loss.parameters())
    assert len(views) == len(params)
    for p in params:
        torch.testing.assert_close(views[id(p)], p.grad, rtol=1e-4, atol=1e-6)
    for key, value in zip(packed.metric_names, values):
        assert float(value) == pytest.approx(float(out[key].detach()), rel=1e-5, abs=1e-7), key
    assert 0 < float(out["clip_fraction"]) < 1
    if isinstance(loss, FOCOPSLoss):
        assert 0.2 < float(out["kl_masked_fraction"]) < 0.8  # both sides of the mask
    if isinstance(loss, CELUPenaltyLoss):
        assert float(out["penalty_slope"].abs().sum()) > 0  # the coupled term carries a gradient


@pytest.mark.parametrize("name", VARIANTS)
def test_packed_epoch_equals_the_loss_module_epoch(name):
    """A whole epoch: the same parameters, metrics by name, and the KL early stop at the same pass."""
    results = []
    for fused in (True, False):
        loss, updater, batch, feedback = build(name, fused, target_kl=0.01, update_iters=8, on_policy=True)
        assert type(updater) is (FusedPPOUpdater if fused else PPOUpdater)
        torch.manual_seed(2)
        results.append((loss, updater.update(batch, feedback)))
    (loss_a, metrics_a), (loss_b, metrics_b) = results
    for a, b in zip(loss_a.parameters(), loss_b.parameters(), strict=True):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-6)
    assert set(metrics_a) == set(metrics_b)
    for key in metrics_b:
        assert metrics_a[key] == pytest.approx(metrics_b[key], rel=1e-4, abs=1e-7), key
    assert 1 < metrics_a["update_iters_done"] < 8, "the KL early stop ends the passes"
    assert metrics_a["update_iters_done"] == metrics_b["update_iters_done"]


def test_the_gate_names_what_it_declines():
    from torchrl_safe.objectives import ClipPPOLagLoss

    class Mine(ClipPPOLagLoss):
        pass

    actor = make_actor(OBS, ACT, (8, 8))
    loss = Mine(actor, make_critic(OBS, (8, 8)), make_critic(OBS, (8, 8), out_key="cost_value"),
                **shared_loss_kwargs(TrainConfig()))
    opt = torch.optim.Adam(loss.parameters())
    groups = [list(actor.parameters()), list(loss.critic_network.parameters()),
              list(loss.cost_critic_network.parameters())]
    reason = FusedPPOUpdater.unsupported(loss, actor.module[0], opt, clip_groups=groups)
    assert "no closed form for Mine's policy objective" in reason and "FOCOPSLoss" in reason
    _, fused, _, _ = build("focops_per_sample", True)
    focops = fused.loss
    focops.actor_network.module[-1].distribution_class = torch.distributions.Normal
    assert "IndependentNormal" in FusedPPOUpdater.unsupported(focops, focops.actor_network.module[0],
                                                              fused.optimizer, clip_groups=fused.clip_groups)


def test_packed_ipo_and_penalty_refuse_an_update_without_the_episode_cost():
    for name in ("ipo", "ip3o"):
        _, updater, batch, _ = build(name, True)
        with pytest.raises(RuntimeError, match="set_episode_cost"):
            updater.begin_epoch(batch)
