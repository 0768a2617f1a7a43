"""The fused PPO update: PackedMLPs, PackedAdam and FusedPPOUpdater, against autograd, torch.optim and PPOUpdater."""

import copy
import functools

import pytest
import torch
from torch import nn
from torchrl.modules import MLP

from conftest import tiny_config
from torchrl_safe.recipes import OnPolicyRun, TrainConfig
from torchrl_safe.recipes.feedback import ConstraintFeedback
from torchrl_safe.recipes.fast import FusedPPOUpdater, PackedAdam, PackedMLPs
from torchrl_safe.recipes.fast.ppo import clip_bounds
from torchrl_safe.recipes.updaters import PPOUpdater


def nets(activation=nn.Tanh, outs=(3, 1, 2), seed=0):
    torch.manual_seed(seed)
    return [MLP(in_features=5, out_features=o, num_cells=[7, 6], activation_class=activation) for o in outs]


@pytest.mark.parametrize("activation", [nn.Tanh, nn.ReLU])
def test_packed_forward_and_backward_equal_the_modules_and_autograd(activation):
    mlps = nets(activation)
    extra = nn.Parameter(torch.randn(3))
    reference = copy.deepcopy(mlps)
    packed = PackedMLPs(mlps, extras=[[extra], [], []])
    x = torch.randn(11, 5)
    out, cache = packed.forward(x)
    assert out.shape == (3, 11, 3)
    grad_out = torch.randn_like(out)
    for k, o in enumerate(packed.out_features):
        grad_out[k, :, o:] = 0  # the padding carries no gradient
    total = 0
    for k, (net, o) in enumerate(zip(reference, packed.out_features)):
        y = net(x)
        torch.testing.assert_close(out[k, :, :o], y)
        total = total + (y * grad_out[k, :, :o]).sum()
    total.backward()
    packed.backward(grad_out, cache)
    expected = [p.grad for net in reference for p in net.parameters()]
    got = [view for p, view in packed.views(packed.grad) if p is not extra]
    assert len(got) == len(expected)
    for a, b in zip(got, expected):
        torch.testing.assert_close(a, b)
    assert float(packed.grad.abs().sum()) == pytest.approx(sum(float(g.abs().sum()) for g in expected), rel=1e-5)
    assert torch.equal(packed.extra(0), extra.detach()) and float(packed.extra_grad(0).abs().sum()) == 0


def test_parameters_are_views_of_the_packed_row_and_rebind():
    mlps = nets()
    packed = PackedMLPs(mlps)
    with torch.no_grad():
        packed.data.add_(1.0)  # an optimiser step on the buffer is seen by the modules
    before = mlps[1][0].weight.detach().clone()
    assert torch.equal(mlps[1][0].weight.detach(), packed.weights[0][1])
    mlps[1][0].weight.data = torch.zeros(7, 5)  # someone replaced a parameter's storage
    assert not packed.bound()
    packed.bind()
    assert packed.bound() and float(packed.weights[0][1].abs().sum()) == 0
    assert not torch.equal(before, packed.weights[0][1])


@pytest.mark.parametrize(
    "bad, match",
    [(lambda: [nn.Linear(5, 2)], "nn.Sequential"),
     (lambda: [MLP(in_features=5, out_features=2, num_cells=[7]), MLP(in_features=5, out_features=2, num_cells=[8])],
      "hidden widths"),
     (lambda: [nn.Sequential(nn.Linear(5, 3), nn.Tanh())], "end with a linear"),
     (lambda: [nn.Sequential(nn.Linear(5, 3), nn.Dropout(), nn.Linear(3, 1))], "activation"),
     (lambda: [nn.Sequential(nn.Linear(5, 3, bias=False))], "bias")],
)
def test_what_cannot_be_packed_is_refused(bad, match):
    with pytest.raises(TypeError, match=match):
        PackedMLPs(bad())


def _grads(mlps, scale, seed):
    g = torch.Generator().manual_seed(seed)
    return [[scale * torch.randn(p.shape, generator=g) for p in net.parameters()] for net in mlps]


@pytest.mark.parametrize("fused_kernel", [True, False])
def test_packed_adam_equals_clip_grad_norm_and_torch_adam(fused_kernel):
    mlps = nets()
    reference = copy.deepcopy(mlps)
    ref_opt = torch.optim.Adam([{"params": reference[0].parameters(), "lr": 1e-2},
                                {"params": [*reference[1].parameters(), *reference[2].parameters()], "lr": 3e-3}])
    packed = PackedMLPs(mlps)
    opt = torch.optim.Adam([{"params": mlps[0].parameters(), "lr": 1e-2},
                            {"params": [*mlps[1].parameters(), *mlps[2].parameters()], "lr": 3e-3}])
    adam = PackedAdam(opt, packed, max_grad_norm=1.0)
    adam.fused_kernel = fused_kernel
    for step in range(6):
        grads = _grads(mlps, 0.05 if step % 2 else 2.0, step)  # every other step is clipped
        for net, gs in zip(reference, grads):
            for p, g in zip(net.parameters(), gs):
                p.grad = g.clone()
            torch.nn.utils.clip_grad_norm_(list(net.parameters()), 1.0)
        ref_opt.step()
        views = dict((id(p), v) for p, v in packed.views(packed.grad))
        for k, gs in enumerate(grads):
            for p, g in zip(packed.parameters(k), gs):
                views[id(p)].copy_(g)
        adam.step()
    for a, b in zip([p for n in mlps for p in n.parameters()], [p for n in reference for p in n.parameters()]):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-7)
    ours, theirs = opt.state_dict(), ref_opt.state_dict()
    for idx, st in theirs["state"].items():
        assert float(ours["state"][idx]["step"]) == float(st["step"]) == 6
        torch.testing.assert_close(ours["state"][idx]["exp_avg"], st["exp_avg"], rtol=1e-5, atol=1e-8)
        torch.testing.assert_close(ours["state"][idx]["exp_avg_sq"], st["exp_avg_sq"], rtol=1e-5, atol=1e-10)


def test_packed_adam_takes_over_a_loaded_state_and_new_learning_rates(tmp_path):
    mlps = nets()
    packed = PackedMLPs(mlps)
    opt = torch.optim.Adam([p for k in range(3) for p in packed.parameters(k)], lr=1e-3)
    adam = PackedAdam(opt, packed, max_grad_norm=None)
    for _, view in packed.views(packed.grad):
        view.normal_()
    adam.step()
    adam.step()
    torch.save(opt.state_dict(), tmp_path / "opt.pt")
    moments = adam.exp_avg.clone()
    # a fresh optimiser over the same networks, resumed from the file
    opt2 = torch.optim.Adam([p for k in range(3) for p in packed.parameters(k)], lr=1e-3)
    adam2 = PackedAdam(opt2, packed, max_grad_norm=None)
    assert adam2.steps == 0 and float(adam2.exp_avg.abs().sum()) == 0
    opt2.load_state_dict(torch.load(tmp_path / "opt.pt"))
    opt2.param_groups[0]["lr"] = 0.5  # a scheduler acted
    adam2.sync()
    assert adam2.steps == 2 and torch.equal(adam2.exp_avg, moments)
    assert opt2.state[packed.parameters(0)[0]]["exp_avg"].data_ptr() == adam2.exp_avg.data_ptr()
    before = packed.data.clone()
    packed.grad.normal_()
    adam2.step()
    assert float((packed.data - before).abs().max()) > 0.1  # the new learning rate is used
    assert int(opt2.state_dict()["state"][0]["step"]) == 3


def test_packed_adam_refuses_what_it_cannot_reproduce():
    mlps = nets()
    packed = PackedMLPs(mlps)
    params = [p for k in range(3) for p in packed.parameters(k)]
    with pytest.raises(ValueError, match="weight_decay"):
        PackedAdam(torch.optim.Adam(params, weight_decay=0.1), packed, None)
    with pytest.raises(ValueError, match="SGD"):
        PackedAdam(torch.optim.SGD(params, lr=0.1), packed, None)
    with pytest.raises(ValueError, match="exactly the packed"):
        PackedAdam(torch.optim.Adam(params[:-1]), packed, None)
    with pytest.raises(ValueError, match="several param groups"):
        PackedAdam(torch.optim.Adam([{"params": params[:1]}, {"params": params[1:], "lr": 0.1}]), packed, None)


tiny = functools.partial(tiny_config, total_steps=400, update_iters=3, minibatch_size=32, hidden_sizes=(8, 8), seed=3)


def feedback(lam):
    lam = torch.as_tensor(lam, dtype=torch.float32).reshape(-1)
    return ConstraintFeedback.of(torch.zeros_like(lam), torch.zeros_like(lam), lam, 0)


@pytest.mark.parametrize("surrogate, normalization", [("mixed", "sum"), ("pessimistic", "sum"), ("mixed", "none"),
                                                      ("pessimistic", "diff")])
def test_fused_update_equals_the_loss_module_update(tmp_path, surrogate, normalization):
    """A whole epoch's update (several passes, clipped and unclipped ratios, both advantage signs)."""
    cfgs = [tiny(cost_surrogate=surrogate, penalty_normalization=normalization, fused_update=f) for f in (True, False)]
    runs = [OnPolicyRun(cfg, tmp_path / str(cfg.fused_update), progress=False).parts for cfg in cfgs]
    assert type(runs[0].updater) is FusedPPOUpdater and type(runs[1].updater) is PPOUpdater
    with torch.no_grad():
        batch = runs[0].env.rollout(60, runs[0].rollout_policy)
        for p in runs[0].nets.actor.parameters():  # move the policy: ratios differ from 1, some are clipped
            p.add_(0.3 * torch.randn_like(p))
    runs[1].loss.load_state_dict(runs[0].loss.state_dict())
    runs[0].loss.compute_advantage(batch)
    g = torch.Generator().manual_seed(0)
    batch.set("advantage", torch.randn(batch["advantage"].shape, generator=g))
    batch.set("cost_advantage", torch.randn(batch["cost_advantage"].shape, generator=g))
    metrics = []
    for run in runs:
        run.updater.target_kl = None
        torch.manual_seed(11)  # the same minibatch permutations
        metrics.append(run.updater.update(batch.clone(), feedback([0.7])))
        assert run.loss.lagrange_multiplier.tolist() == pytest.approx([0.7])
    for a, b in zip(runs[0].loss.parameters(), runs[1].loss.parameters(), strict=True):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-6)
    assert set(metrics[0]) == set(metrics[1]), "both paths log the same metric names"
    for key in metrics[1]:
        assert metrics[0][key] == pytest.approx(metrics[1][key], rel=1e-4, abs=1e-7), key
    assert 0 < metrics[0]["clip_fraction"] < 1


def test_fused_update_is_used_only_where_it_is_the_same_math(tmp_path):
    for algo in ("ppo_lag", "focops", "ipo", "pdo", "p3o", "ip3o"):
        run = OnPolicyRun(tiny(algo=algo), tmp_path / algo, progress=False)
        assert type(run.parts.updater) is FusedPPOUpdater and "update_declined" not in run.parts.paths, algo
    reasons = {"ent": "entropy bonus", "focops_ent": "entropy bonus", "off": "fused_update is off",
               "compiled": "compile is on"}
    for name, kw in [("ent", dict(entropy_coeff=0.01)), ("focops_ent", dict(algo="focops", entropy_coeff=0.01)),
                     ("off", dict(fused_update=False)), ("compiled", dict(compile=True))]:
        run = OnPolicyRun(tiny(**kw), tmp_path / name, progress=False)
        assert type(run.parts.updater) is PPOUpdater, name
        assert run.parts.paths["update"] == "PPOUpdater" and reasons[name] in run.parts.paths["update_declined"], name


def test_resume_continues_the_fused_optimiser_exactly(tmp_path):
    first = OnPolicyRun(tiny(total_steps=400), tmp_path / "run", progress=False)
    first.train()  # two epochs, checkpointed
    resumed = OnPolicyRun.resume(tmp_path / "run", progress=False)
    a, b = first.parts, resumed.parts
    with torch.no_grad():
        batch = a.env.rollout(50, a.rollout_policy)
    a.loss.compute_advantage(batch)
    for run in (a, b):  # the same next update from the live run and from the checkpoint
        torch.manual_seed(5)
        run.updater.update(batch.clone(), feedback([0.3]))
    assert b.updater.adam.steps == a.updater.adam.steps > 12
    for x, y in zip(a.loss.parameters(), b.loss.parameters(), strict=True):
        assert torch.equal(x, y)
    ours, theirs = b.optimizer.state_dict()["state"], a.optimizer.state_dict()["state"]
    for idx in theirs:
        assert torch.equal(ours[idx]["exp_avg_sq"], theirs[idx]["exp_avg_sq"])


def test_fused_update_with_several_constraints_and_learning_rates():
    from tensordict import TensorDict

    from torchrl_safe.objectives import ClipPPOLagLoss
    from torchrl_safe.recipes.algorithms.ppo import set_multiplier, shared_loss_kwargs
    from torchrl_safe.recipes.models import make_actor, make_critic

    def build(fused):
        torch.manual_seed(0)
        actor = make_actor(4, 2, (8, 8))
        critic, cost_critic = make_critic(4, (8, 8)), make_critic(4, (8, 8), out_key="cost_value", num_outputs=2)
        loss = ClipPPOLagLoss(actor, critic, cost_critic, num_constraints=2, **shared_loss_kwargs(TrainConfig()))
        opt = torch.optim.Adam([{"params": actor.parameters(), "lr": 3e-3},
                                {"params": [*critic.parameters(), *cost_critic.parameters()], "lr": 1e-3}])
        kwargs = dict(clip_groups=[list(actor.parameters()), list(critic.parameters()),
                                   list(cost_critic.parameters())],
                      update_iters=3, minibatch_size=16, target_kl=None, max_grad_norm=0.5,
                      apply_feedback=set_multiplier(loss))
        if fused:
            return loss, FusedPPOUpdater.build(loss, actor.module[0], opt, **kwargs)
        return loss, PPOUpdater(loss, actor.module[0], opt, **kwargs)

    (loss_a, packed), (loss_b, reference) = build(True), build(False)
    assert packed is not None
    g = torch.Generator().manual_seed(1)
    with torch.no_grad():
        batch = loss_a.actor_network(TensorDict({"observation": torch.randn(50, 4, generator=g)}, [50]))
        batch.update({"advantage": torch.randn(50, 1, generator=g), "cost_advantage": torch.randn(50, 2, generator=g),
                      "value_target": torch.randn(50, 1, generator=g),
                      "cost_value_target": torch.randn(50, 2, generator=g)})
    for loss, updater in ((loss_a, packed), (loss_b, reference)):
        with torch.no_grad():  # the same moved policy: clipped and unclipped ratios
            for p in loss.actor_network.parameters():
                p.add_(0.3 * torch.randn(p.shape, generator=torch.Generator().manual_seed(p.numel())))
        torch.manual_seed(2)
        metrics = updater.update(batch.clone(), feedback([0.5, 2.0]))
    for a, b in zip(loss_a.parameters(), loss_b.parameters(), strict=True):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-6)
    assert metrics["gradient_steps"] == 12


def test_fused_update_follows_the_actor_lr_decay_as_the_loss_module_update_does(tmp_path):
    """With `actor_lr_decay="linear"` the packed Adam steps the actor at each epoch's decayed rate, as torch's Adam."""
    cfgs = [tiny(total_steps=800, actor_lr_decay="linear", fused_update=f) for f in (True, False)]
    runs = [OnPolicyRun(cfg, tmp_path / str(cfg.fused_update), progress=False).parts for cfg in cfgs]
    assert type(runs[0].updater) is FusedPPOUpdater and type(runs[1].updater) is PPOUpdater
    runs[1].loss.load_state_dict(runs[0].loss.state_dict())
    with torch.no_grad():
        batch = runs[0].env.rollout(60, runs[0].rollout_policy)
    runs[0].loss.compute_advantage(batch)
    moved = []
    for run in runs:
        before = [p.detach().clone() for p in run.nets.actor.parameters()]
        for epoch in (0, 2):  # epoch 2 of 4: the actor at half the rate, the critics at theirs
            assert run.actor_lr.set_epoch(epoch) == pytest.approx(3e-4 * (1 - epoch / 4), rel=1e-12)
            run.updater.target_kl = None
            torch.manual_seed(11 + epoch)
            run.updater.update(batch.clone(), feedback([0.7]))
        moved.append([(p - b).abs().max() for p, b in zip(run.nets.actor.parameters(), before)])
    assert runs[0].optimizer.param_groups[0]["lr"] == runs[1].optimizer.param_groups[0]["lr"] == pytest.approx(1.5e-4)
    for a, b in zip(runs[0].loss.parameters(), runs[1].loss.parameters(), strict=True):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-6)
    assert all(m > 0 for m in moved[0])


class StepBefore(FusedPPOUpdater):
    """`FusedPPOUpdater.step` as it was at 324a9f4: Python-number scalars, a fresh output gradient each step,
    and the mixed advantage formed per minibatch (what the reworked step must reproduce bit for bit)."""

    @torch.inference_mode()
    def step(self, data, idx):
        from torchrl_safe._math import LOG_SQRT_2PI
        from torchrl_safe.recipes.fast.ppo import surrogate_and_grad

        packed = self.packed
        minibatch = data.index_select(0, idx)
        obs, action, log_prob_old, adv, cost_adv, value_target, cost_value_target = (
            minibatch[:, c] for c in self._columns)
        out, cache = packed.forward(obs)
        act_dim, num_costs = packed.out_features[0], packed.out_features[2]
        log_std = self._log_std
        inv_scale = (-log_std).exp()
        z = (action - out[0, :, :act_dim]) * inv_scale
        z2 = z * z
        log_weight = (-0.5 * z2 - log_std).sum(-1, keepdim=True) - act_dim * LOG_SQRT_2PI - log_prob_old
        clipped = log_weight.clamp(*self._clip)
        value_error = out[1, :, :1] - value_target
        cost_value_error = out[2, :, :num_costs] - cost_value_target
        gain, d_gain = surrogate_and_grad(self.loss, log_weight.exp(), clipped.exp(), adv, cost_adv)
        critic_coeff, cost_critic_coeff = self._critic_coeffs
        terms = [-gain.mean(), critic_coeff * value_error.square().mean(),
                 cost_critic_coeff * cost_value_error.square().mean()]
        l2 = self.loss.critic_l2_coeff
        if l2:
            terms.append(l2 * packed.data[1:].square().sum())
        terms.append((clipped != log_weight).float().mean())
        d_log_prob = d_gain.mul_(-1.0 / len(obs))
        grad_out = torch.zeros_like(out)
        grad_out[0, :, :act_dim] = d_log_prob * z * inv_scale
        torch.mul(value_error, 2 * critic_coeff / value_error.numel(), out=grad_out[1, :, :1])
        torch.mul(cost_value_error, 2 * cost_critic_coeff / cost_value_error.numel(), out=grad_out[2, :, :num_costs])
        packed.backward(grad_out, cache)
        if l2:
            packed.grad[1:].add_(packed.data[1:], alpha=2 * l2)
        torch.sum(d_log_prob * (z2 - 1), 0, out=self._log_std_grad)
        self.adam.step()
        return torch.stack(terms)

    def begin_epoch(self, flat):  # the columns as they were: both advantages, side by side
        self.adam.sync()
        self._clip = clip_bounds(self.loss)
        self._critic_coeffs = (float(self.loss.critic_coeff), float(self.loss.cost_critic_coeff))
        keys = self.loss.tensor_keys
        columns = [flat.get(k).reshape(flat.numel(), -1) for k in (
            self.policy_head.in_keys[0], keys.action, keys.sample_log_prob, keys.advantage, keys.cost_advantage,
            keys.value_target, keys.cost_value_target)]
        self._columns, start = [], 0
        for c in columns:
            self._columns.append(slice(start, start + c.shape[-1]))
            start += c.shape[-1]
        return torch.cat(columns, -1)


@pytest.mark.parametrize("surrogate, normalization", [("mixed", "sum"), ("pessimistic", "diff")])
def test_fused_step_is_bit_identical_to_the_step_before_its_rework(surrogate, normalization):
    """An epoch of several passes (a ragged last minibatch, clipped gradients and ratios, the KL early stop)
    ends on exactly the parameters, moments and metrics of the step as it was (`StepBefore`)."""
    from tensordict import TensorDict

    from torchrl_safe.objectives import ClipPPOLagLoss
    from torchrl_safe.recipes.algorithms.ppo import set_multiplier, shared_loss_kwargs
    from torchrl_safe.recipes.models import make_actor, make_critic

    def build(cls):
        torch.manual_seed(0)
        actor = make_actor(6, 2, (16, 16))
        critic, cost_critic = make_critic(6, (16, 16)), make_critic(6, (16, 16), out_key="cost_value")
        cfg = TrainConfig(cost_surrogate=surrogate, penalty_normalization=normalization)
        loss = ClipPPOLagLoss(actor, critic, cost_critic, num_constraints=1, **shared_loss_kwargs(cfg))
        opt = torch.optim.Adam([{"params": actor.parameters(), "lr": 3e-4},
                                {"params": [*critic.parameters(), *cost_critic.parameters()], "lr": 1e-3}])
        updater = cls.build(loss, actor.module[0], opt, clip_groups=[list(actor.parameters()),
                            list(critic.parameters()), list(cost_critic.parameters())], update_iters=6,
                            minibatch_size=16, target_kl=0.002, max_grad_norm=0.3, apply_feedback=set_multiplier(loss))
        g = torch.Generator().manual_seed(1)
        with torch.no_grad():
            batch = loss.actor_network(TensorDict({"observation": torch.randn(90, 6, generator=g)}, [90]))
            batch.update({k: torch.randn(90, 1, generator=g)
                          for k in ("advantage", "cost_advantage", "value_target", "cost_value_target")})
            for p in actor.parameters():  # ratios off 1 (the stored log-probabilities are the old policy's)
                p.add_(0.2 * torch.randn(p.shape, generator=g))
            batch.update(actor.module[0](batch.select("observation")))  # the KL starts from 0
        torch.manual_seed(2)
        return updater, updater.update(batch, feedback([0.8]))

    (now, metrics_now), (before, metrics_before) = build(FusedPPOUpdater), build(StepBefore)
    assert type(before) is StepBefore
    assert 1 < metrics_now["update_iters_done"] < 6, "the KL early stop ends the passes"
    assert metrics_now == metrics_before  # the same stopping pass, KL and metric values
    assert torch.equal(now.packed.data, before.packed.data)
    assert torch.equal(now.adam.exp_avg, before.adam.exp_avg) and torch.equal(now.adam.exp_avg_sq,
                                                                              before.adam.exp_avg_sq)
    assert 0 < metrics_now["clip_fraction"] < 1
