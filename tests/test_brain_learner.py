"""The hybrid MADDPG update: critic target on a hand example, the actor's gradient paths,
Polyak after a step, batched agents against a per-agent loop, determinism."""

import copy
import dataclasses

import numpy as np
import pytest
import torch

from skyfleet.brain.hybrid_maddpg import HybridMADDPG, LearnerSpec  # noqa: E402
from skyfleet.brain.replay import Replay, ReplaySpec  # noqa: E402

torch.set_num_threads(1)
N, D, S, A = 3, 5, 4, 3

PER_AGENT = {"share_actor": False, "share_critic": False, "slot_actor": False}
"""The tests' learner: one network per agent, no slot scorer (the [brain] defaults share)."""


def _spec(**kw):
    return LearnerSpec(N, D, S, A, **{**PER_AGENT, **kw})


def _batch(b=6, seed=0, n=N):
    rng = np.random.default_rng(seed)
    mask = np.ones((b, n, A), np.int8)
    mask[:, :, 2] = rng.integers(0, 2, (b, n))
    return {
        "obs": rng.normal(size=(b, n, D)).astype(np.float32),
        "state": rng.normal(size=(b, S)).astype(np.float32),
        "mask": mask,
        "target": rng.integers(0, 2, (b, n)),
        "u": rng.uniform(-1, 1, (b, n, 4)).astype(np.float32),
        "reward": rng.normal(size=(b, n)).astype(np.float32),
        "next_obs": rng.normal(size=(b, n, D)).astype(np.float32),
        "next_state": rng.normal(size=(b, S)).astype(np.float32),
        "next_mask": mask.copy(),
        "done": np.zeros(b, np.float32),
    }


@pytest.mark.parametrize("shared", [False, True])
def test_critic_target_on_a_hand_example(shared):
    spec = _spec(hidden=(8, 8), gamma=0.9, share_actor=shared, share_critic=shared)
    learner = HybridMADDPG(spec, seed=0)
    # make the target critic a constant: Q' = 3 for every agent and input
    with torch.no_grad():
        for p in learner.critic_targ.parameters():
            p.zero_()
        learner.critic_targ.net.layers[-1].bias.fill_(3.0)
    b = _batch(2)
    b["reward"] = np.array([[1.0, 2.0, 0.0], [-1.0, 0.5, 4.0]], np.float32)
    b["done"] = np.array([0.0, 1.0], np.float32)
    y = learner.td_targets(learner.tensors(b))
    # y_n = r_n + γ (1 − done) Q' : first sample bootstraps (+2.7), the second does not
    expected = np.array([[3.7, 4.7, 2.7], [-1.0, 0.5, 4.0]], np.float32).T
    np.testing.assert_allclose(y.numpy(), expected, rtol=0, atol=1e-6)


def test_critic_target_uses_target_actor_on_next_observation():
    spec = _spec(hidden=(8, 8), gamma=0.5)
    learner = HybridMADDPG(spec, seed=1)
    t = learner.tensors(_batch(4))
    _, oh, u = learner.run_actor(learner.actor_targ, t["next_obs"], t["next_mask"])
    q = learner.q_values(
        learner.critic_targ, t["next_state"], t["next_obs"], learner.joint_action(oh, u)
    )[0]
    ref = t["reward"].T + 0.5 * q
    torch.testing.assert_close(learner.td_targets(t), ref)


def test_actor_gradient_for_agent_n_comes_only_from_its_own_action():
    spec = _spec(hidden=(8, 8))
    learner = HybridMADDPG(spec, seed=0)
    t = learner.tensors(_batch(8))
    q_pi, _ = learner.actor_objective(t, temperature=1.0)
    learner.actor.zero_grad()
    q_pi[0].sum().backward()  # critic of agent 0 only
    g = learner.actor.encoder.layers[0].weight.grad.abs().sum(dim=(1, 2))
    assert g[0] > 0
    assert torch.all(g[1:] == 0)  # the other agents' actions are the replayed, detached ones


def test_update_leaves_actor_gradients_out_of_the_critic_and_moves_targets_by_tau():
    spec = _spec(hidden=(8, 8), tau=0.1)
    learner = HybridMADDPG(spec, seed=0)
    b = _batch(8)
    critic_before = [p.detach().clone() for p in learner.critic.parameters()]
    targ_before = [p.detach().clone() for p in learner.critic_targ.parameters()]
    # the critic step alone, done by hand on a copy, must equal what update() does
    import copy

    ref = copy.deepcopy(learner)
    t = ref.tensors(b)
    y = ref.td_targets(t)
    loss = torch.nn.functional.mse_loss(
        ref.q_values(ref.critic, t["state"], t["obs"], t["taken"])[0], y
    )
    ref.opt_critic.zero_grad()
    loss.backward()
    ref.opt_critic.step()
    learner.update(b, temperature=1.0)
    for p, q in zip(learner.critic.parameters(), ref.critic.parameters(), strict=True):
        torch.testing.assert_close(p, q)  # the actor step did not touch the critic
    for pt, p0, p in zip(
        learner.critic_targ.parameters(), targ_before, learner.critic.parameters(), strict=True
    ):
        torch.testing.assert_close(pt, 0.9 * p0 + 0.1 * p.detach())
    assert any(
        not torch.equal(a, b)
        for a, b in zip(critic_before, learner.critic.parameters(), strict=True)
    )


def test_batched_agents_equal_a_per_agent_loop():
    """The stacked networks give each agent exactly what a separate network would."""
    spec = _spec(hidden=(8, 8))
    learner = HybridMADDPG(spec, seed=0)
    t = learner.tensors(_batch(5))
    logits, oh, u = learner.run_actor(learner.actor, t["obs"], t["mask"])
    for n in range(N):
        x = t["obs"][:, n]
        h = x
        layers = learner.actor.encoder.layers
        for i, layer in enumerate(layers):
            h = h @ layer.weight[n] + layer.bias[n, 0]
            h = torch.relu(h)  # encoder output is ReLU'd by features()
            if i == len(layers) - 1:
                break
        lg = h @ learner.actor.disc_head.weight[n] + learner.actor.disc_head.bias[n, 0]
        lg = lg.masked_fill(t["mask"][:, n] == 0, -1e9)
        torch.testing.assert_close(logits[n], lg)


def test_training_steps_reduce_the_critic_error_on_a_fixed_batch():
    spec = _spec(hidden=(16, 16), lr_critic=1e-2, gamma=0.0)
    learner = HybridMADDPG(spec, seed=0)
    b = _batch(32)
    losses = [learner.update(b, 1.0)["critic_loss"] for _ in range(60)]
    assert losses[-1] < 0.2 * losses[0]


def test_same_seed_same_updates():
    spec = _spec(hidden=(8, 8), share_actor=True)
    runs = []
    for _ in range(2):
        learner = HybridMADDPG(spec, seed=7)
        rng = np.random.default_rng(0)
        rep = Replay(ReplaySpec(64, N, D, S, A))
        for i in range(20):
            b = _batch(1, seed=i)
            rep.add(
                *(
                    b[k][0]
                    for k in (
                        "obs",
                        "state",
                        "mask",
                        "target",
                        "u",
                        "reward",
                        "next_obs",
                        "next_state",
                        "next_mask",
                    )
                ),
                done=False,
            )
        out = [learner.update(rep.sample(8, rng), 0.8) for _ in range(5)]
        act = learner.act(
            _batch(1)["obs"][0], np.ones((N, A), np.int8), 1.0, 0.2, np.random.default_rng(1)
        )
        runs.append((out, act, [p.detach().clone() for p in learner.actor.parameters()]))
    assert runs[0][0] == runs[1][0]
    np.testing.assert_array_equal(runs[0][1][0], runs[1][1][0])
    np.testing.assert_array_equal(runs[0][1][1], runs[1][1][1])
    for a, b in zip(runs[0][2], runs[1][2], strict=True):
        assert torch.equal(a, b)


def test_act_respects_mask_and_bounds():
    spec = _spec(hidden=(8, 8))
    learner = HybridMADDPG(spec, seed=0)
    mask = np.array([[1, 0, 0], [1, 1, 0], [1, 0, 1]], np.int8)
    rng = np.random.default_rng(0)
    for _ in range(200):
        target, u = learner.act(np.random.default_rng(_).normal(size=(N, D)), mask, 1.0, 0.5, rng)
        assert np.all(mask[np.arange(N), target] == 1)
        assert np.all(np.abs(u) <= 1.0)


def test_critic_warmup_step_leaves_the_actor_alone():
    spec = _spec(hidden=(8, 8))
    learner = HybridMADDPG(spec, seed=0)
    before = [p.detach().clone() for p in learner.actor.parameters()]
    out = learner.update(_batch(8), 1.0, train_actor=False)
    assert out["actor_loss"] == 0.0
    for p, q in zip(before, learner.actor.parameters(), strict=True):
        assert torch.equal(p, q)


def test_hover_holds_velocities_and_their_noise():
    spec = _spec(hidden=(8, 8), hover=True)
    learner = HybridMADDPG(spec, seed=0)
    _, u = learner.act(
        _batch(1)["obs"][0], np.ones((N, A), np.int8), 1.0, 0.5, np.random.default_rng(0)
    )
    assert np.all(u[:, :2] == 0) and np.any(u[:, 2:] != 0)


def test_twin_critics_bootstrap_from_the_smaller_target_q():
    spec = _spec(hidden=(8, 8), gamma=0.5, twin_critics=True)
    learner = HybridMADDPG(spec, seed=0)
    with torch.no_grad():  # target critic 1 says Q' = 3, target critic 2 says Q' = −1
        for p in learner.critic_targ.parameters():
            p.zero_()
        bias = learner.critic_targ.net.layers[-1].bias  # (2N, 1, 1): stack 1 then stack 2
        bias[:N].fill_(3.0)
        bias[N:].fill_(-1.0)
    t = learner.tensors(_batch(4))
    y = learner.td_targets(t)
    torch.testing.assert_close(y, t["reward"].T - 0.5)
    q = learner.q_values(learner.critic, t["state"], t["obs"], t["taken"])
    assert q.shape == (2, N, 4) and not torch.equal(q[0], q[1])  # two independent critics


def test_target_policy_smoothing_is_clipped_and_spares_held_velocities():
    spec = _spec(hidden=(8, 8), gamma=0.5, target_noise=5.0, target_noise_clip=0.1, hover=True)
    learner = HybridMADDPG(spec, seed=0)
    t = learner.tensors(_batch(64))
    _, oh, u = learner.run_actor(learner.actor_targ, t["next_obs"], t["next_mask"])
    seen = []
    orig = learner.q_values

    def spy(critic, state, obs, joint):
        seen.append(joint.clone())
        return orig(critic, state, obs, joint)

    learner.q_values = spy
    learner.td_targets(t)
    u_used = seen[0][..., A:].transpose(0, 1)  # (N, B, 4)
    delta = u_used - u
    assert torch.all(delta[..., :2] == 0)  # hover: no noise on the held velocities
    assert delta[..., 2:].abs().max() <= 0.1 + 1e-6 and delta[..., 2:].abs().max() > 0.05


def test_policy_delay_steps_the_actor_and_the_targets_every_second_update():
    spec = _spec(hidden=(8, 8), policy_delay=2)
    learner = HybridMADDPG(spec, seed=0)
    b = _batch(8)

    def snap(m):
        return [p.detach().clone() for p in m.parameters()]

    def moved(before, m):
        return any(not torch.equal(x, y) for x, y in zip(before, m.parameters(), strict=True))

    a0, t0, c0 = snap(learner.actor), snap(learner.critic_targ), snap(learner.critic)
    learner.update(b, 1.0)  # update 0: actor and Polyak
    assert moved(a0, learner.actor) and moved(t0, learner.critic_targ)
    a1, t1 = snap(learner.actor), snap(learner.critic_targ)
    out = learner.update(b, 1.0)  # update 1: critic only
    assert not moved(a1, learner.actor) and not moved(t1, learner.critic_targ)
    assert out["actor_loss"] == 0.0 and moved(c0, learner.critic)


def test_inverting_gradients_by_hand():
    from skyfleet.brain.hybrid_maddpg import invert_gradient

    u = torch.tensor([-1.0, -0.5, 0.0, 0.5, 1.0])
    up = invert_gradient(torch.full((5,), -2.0), u)  # loss falls as u rises
    down = invert_gradient(torch.full((5,), 2.0), u)
    torch.testing.assert_close(up, torch.tensor([-2.0, -1.5, -1.0, -0.5, 0.0]))
    torch.testing.assert_close(down, torch.tensor([0.0, 0.5, 1.0, 1.5, 2.0]))


def test_critics_read_controls_relative_to_the_initial_operating_point():
    spec = _spec(hidden=(8, 8), u_init=(0.0, 0.0, 0.9, 0.9))
    learner = HybridMADDPG(spec, seed=0)
    t = learner.tensors(_batch(4))
    x = learner.critic_input(t["state"], t["obs"], t["taken"])
    # per agent n: [s (S), o_n (D), a_n (A one-hot, 4 controls), …]
    own_u = x[..., S + D + A : S + D + A + 4]
    expected = t["u"].transpose(0, 1) - torch.tensor([0.0, 0.0, 0.9, 0.9])
    torch.testing.assert_close(own_u, expected)
    plain = HybridMADDPG(dataclasses.replace(spec, center_controls=False), seed=0)
    x = plain.critic_input(t["state"], t["obs"], t["taken"])
    torch.testing.assert_close(x[..., S + D + A : S + D + A + 4], t["u"].transpose(0, 1))


def test_init_value_starts_the_critics_at_the_discounted_mean_reward():
    spec = _spec(hidden=(8, 8), gamma=0.9, twin_critics=True)
    learner = HybridMADDPG(spec, seed=0)
    learner.init_value(-0.5)
    for critic in (learner.critic, learner.critic_targ):
        torch.testing.assert_close(critic.net.layers[-1].bias, torch.full((2 * N, 1, 1), -5.0))


@pytest.mark.parametrize(
    "extra",
    [
        {},  # per-agent critics, no slot features
        {"share_actor": True, "share_critic": True, "twin_critics": True},
        {"share_critic": True, "slot_actor": True, "slot_critic": True},
        {"twin_critics": True, "slot_critic": True, "u_init": (0.0, 0.0, 0.9, 0.9)},
    ],
)
def test_first_layer_by_parts_is_the_concatenated_input(extra):
    """`factored` computes the critics' (and the slot scorer's) first layer by parts; the Q
    values, the actor objective and its gradients are those of the concatenated input."""
    slots = ((-1, -1, 0, 1), (2, 3, 4, 0), (1, -1, 2, 3))  # (K+1, F) rows, −1 = absent
    extra = {**extra, "slot_index": slots if extra.get("slot_critic") else None}
    if extra.get("slot_actor") and extra["slot_index"] is None:
        extra["slot_index"] = slots
    spec = _spec(hidden=(8, 8), **extra)
    fac, ref = (HybridMADDPG(dataclasses.replace(spec, factored=f), seed=3) for f in (True, False))
    t = fac.tensors(_batch(7, seed=1))
    q_f = fac.q_values(fac.critic, t["state"], t["obs"], t["taken"])
    q_r = ref.q_values(ref.critic, t["state"], t["obs"], t["taken"])
    assert q_f.shape == (spec.n_q, N, 7)
    torch.testing.assert_close(q_f, q_r)
    fac.gumbel.manual_seed(0)  # both draw the same Gumbel noise
    ref.gumbel.manual_seed(0)
    grads = []
    for a in (fac, ref):
        a.actor.zero_grad()
        q_pi, reg = a.actor_objective(t, temperature=0.7)
        (q_pi.sum() + reg).backward()
        grads.append((q_pi.detach(), [p.grad.clone() for p in a.actor.parameters()]))
    torch.testing.assert_close(grads[0][0], grads[1][0])
    for g_f, g_r in zip(grads[0][1], grads[1][1], strict=True):
        torch.testing.assert_close(g_f, g_r)
    assert any(g.abs().sum() > 0 for g in grads[0][1])


def test_fused_adam_takes_the_same_step():
    """`fused_adam` is one kernel for Adam's rule: after a few updates (critic and actor) the
    weights equal those of the per-parameter optimiser to float rounding, and they moved."""
    spec = _spec(hidden=(8, 8), share_actor=True, share_critic=True)
    fused, plain = (
        HybridMADDPG(dataclasses.replace(spec, fused_adam=f), seed=2) for f in (True, False)
    )
    before = [p.detach().clone() for p in plain.actor.parameters()]
    for i in range(3):
        b = _batch(8, seed=i)
        fused.update(b, 1.0)
        plain.update(b, 1.0)
    for net in ("actor", "critic"):
        for p, q in zip(
            getattr(fused, net).parameters(), getattr(plain, net).parameters(), strict=True
        ):
            torch.testing.assert_close(p, q)
    assert any(not torch.equal(p, q) for p, q in zip(before, plain.actor.parameters(), strict=True))


def test_bfloat16_matmuls_keep_float32_outputs_weights_and_a_close_step():
    """`matmul = "bfloat16"`: the update's hidden layers run in bfloat16 (autocast), the
    output layers in float32 — so Q keeps a float32 grid (bfloat16 would round Q ≈ −10 to
    steps of 0.0625) — and the weights stay float32 and move as the float32 update moves
    them, to bfloat16's ~3 significant digits (2^-8 ≈ 0.4 % per rounding)."""
    spec = _spec(hidden=(16, 16), share_actor=True, share_critic=True, twin_critics=True)
    lo, hi = (
        HybridMADDPG(dataclasses.replace(spec, matmul=m), seed=5) for m in ("bfloat16", "float32")
    )
    for a in (lo, hi):
        with torch.no_grad():
            a.critic.net.layers[-1].bias.fill_(-10.0)  # Q near −10, off bfloat16's grid
    b = _batch(16, seed=4)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        t = lo.tensors(b)
        q = lo.q_values(lo.critic, t["state"], t["obs"], t["taken"])
        x = lo.critic_input(t["state"], t["obs"], t["taken"])
        hidden = lo.critic.net.layers[0](x.repeat(spec.n_q, 1, 1))
    assert hidden.dtype == torch.bfloat16 and q.dtype == torch.float32
    grid = torch.tensor(0.0625)
    assert (torch.remainder(q.detach(), grid) != 0).any()  # not on bfloat16's grid near −10
    before = [p.detach().clone() for p in hi.critic.parameters()]
    out_lo, out_hi = lo.update(b, 1.0), hi.update(b, 1.0)
    assert out_lo["critic_loss"] == pytest.approx(out_hi["critic_loss"], rel=0.05)
    for p_lo, p_hi, p0 in zip(lo.critic.parameters(), hi.critic.parameters(), before, strict=True):
        assert p_lo.dtype == torch.float32
        step_lo, step_hi = p_lo.detach() - p0, p_hi.detach() - p0
        # Adam's first step is ±lr where the gradient's sign is clear; bfloat16 flips only
        # entries whose float32 gradient is near 0
        agree = (torch.sign(step_lo) == torch.sign(step_hi)).float().mean()
        assert agree > 0.9


def test_an_unknown_matmul_precision_is_refused_in_one_line():
    from skyfleet.config import ScenarioError, load_scenario

    with pytest.raises(
        ScenarioError, match=r"brain\.matmul = 'float16': expected one of \"float32\", \"bfloat16\""
    ):
        load_scenario("train_baseline", ['brain.matmul="float16"'])


def test_loading_a_checkpoint_keeps_the_learners_own_adam():
    """A checkpoint's optimiser state carries the Adam mode it was written with; a learner
    that loads it keeps its own (`fused_adam`) and then steps as a fresh one would."""
    spec = _spec(hidden=(8, 8))
    old = HybridMADDPG(dataclasses.replace(spec, fused_adam=False), seed=0)
    old.update(_batch(8), 1.0)
    new = HybridMADDPG(spec, seed=0)
    new.load_state_dict(copy.deepcopy(old.state_dict()))  # as from disk: no shared tensors
    assert all(g["fused"] for opt in (new.opt_actor, new.opt_critic) for g in opt.param_groups)
    back = HybridMADDPG(dataclasses.replace(spec, fused_adam=False), seed=0)
    back.load_state_dict(copy.deepcopy(new.state_dict()))
    assert not any(g["fused"] for g in back.opt_critic.param_groups)
    b = _batch(8, seed=1)
    new.update(b, 1.0)
    back.update(b, 1.0)
    for p, q in zip(new.critic.parameters(), back.critic.parameters(), strict=True):
        torch.testing.assert_close(p, q)


def test_compile_without_a_cxx_compiler_is_refused_in_one_line(monkeypatch):
    from skyfleet.brain import hybrid_maddpg
    from skyfleet.errors import UsageError

    monkeypatch.delenv("CXX", raising=False)
    monkeypatch.setattr(hybrid_maddpg.shutil, "which", lambda name: None)
    with pytest.raises(UsageError, match=r"^brain\.compile = true: .* needs a C\+\+ compiler"):
        HybridMADDPG(dataclasses.replace(_spec(), compile=True))
    HybridMADDPG(_spec())  # eager needs none


@pytest.mark.slow
def test_a_compiled_update_is_the_eager_update_to_float_rounding():
    """`compile = true` runs the same functions through inductor: from one initialisation and
    the same minibatches, losses and weights agree to float32 rounding over a few updates
    (both branches of the policy delay, the twin critics, target smoothing)."""
    spec = _spec(hidden=(16, 16), share_actor=True, share_critic=True, twin_critics=True)
    spec = dataclasses.replace(spec, policy_delay=2, target_noise=0.2)
    eager, comp = (
        HybridMADDPG(dataclasses.replace(spec, compile=c), seed=3) for c in (False, True)
    )
    for i in range(4):
        b = _batch(16, seed=i)
        out_e, out_c = eager.update(b, 1.0), comp.update(b, 1.0)
        for k in ("critic_loss", "actor_loss", "q_mean"):
            assert out_c[k] == pytest.approx(out_e[k], rel=1e-4, abs=1e-6)
    for net in ("actor", "critic"):
        params = zip(getattr(eager, net).parameters(), getattr(comp, net).parameters(), strict=True)
        for p, q in params:
            torch.testing.assert_close(p, q, rtol=1e-4, atol=1e-5)
