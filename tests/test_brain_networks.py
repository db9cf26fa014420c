"""Pure numerics of the brain's building blocks: batched layers, masking, straight-through
Gumbel-Softmax, Polyak averaging."""

import numpy as np
import torch

from skyfleet.brain.networks import (  # noqa: E402
    NEG_INF,
    DualHeadActor,
    StackedLinear,
    StackedMLP,
    gumbel_softmax_st,
    polyak_,
)

torch.set_num_threads(1)


def test_stacked_linear_equals_one_matmul_per_network():
    torch.manual_seed(0)
    layer = StackedLinear(n_nets=3, d_in=5, d_out=4)
    x = torch.randn(3, 7, 5)
    y = layer(x)
    assert y.shape == (3, 7, 4)
    for a in range(3):
        ref = x[a] @ layer.weight[a] + layer.bias[a, 0]
        torch.testing.assert_close(y[a], ref)


def test_stacked_mlp_networks_are_independent():
    torch.manual_seed(0)
    mlp = StackedMLP(n_nets=4, d_in=6, hidden=(8, 8), d_out=2)
    x = torch.randn(4, 5, 6, requires_grad=True)
    mlp(x)[2].sum().backward()
    g = x.grad.abs().sum(dim=(1, 2))
    assert g[2] > 0 and torch.all(g[[0, 1, 3]] == 0)


def test_actor_shapes_and_bounds():
    torch.manual_seed(0)
    actor = DualHeadActor(n_nets=3, obs_dim=10, n_targets=7, hidden=(16, 16, 8))
    obs = torch.randn(3, 5, 10)
    mask = torch.ones(3, 5, 7, dtype=torch.int8)
    out = actor(obs, mask, temperature=1.0)
    assert out.logits.shape == (3, 5, 7) and out.onehot.shape == (3, 5, 7)
    assert out.u.shape == (3, 5, 4)
    assert torch.all(out.u.abs() <= 1.0)
    torch.testing.assert_close(out.onehot.sum(-1), torch.ones(3, 5))
    hard = torch.nn.functional.one_hot(out.onehot.argmax(-1), 7).float()
    torch.testing.assert_close(out.onehot.detach(), hard, atol=1e-6, rtol=0)


def test_masked_targets_are_never_chosen():
    torch.manual_seed(1)
    actor = DualHeadActor(n_nets=1, obs_dim=4, n_targets=7, hidden=(8, 8))
    # bias the masked slots up so that only the mask can keep them out
    with torch.no_grad():
        actor.disc_head.bias[..., 3:] += 50.0
    obs = torch.randn(1, 2000, 4)
    mask = torch.ones(1, 2000, 7, dtype=torch.int8)
    mask[..., 3:] = 0
    g = torch.Generator().manual_seed(0)
    for temperature in (None, 1.0, 0.1):
        out = actor(obs, mask, temperature, g)
        chosen = out.onehot.argmax(-1)
        assert int(chosen.max()) < 3
        assert torch.all(out.logits[..., 3:] == NEG_INF)
    soft = torch.softmax(out.logits, -1)
    assert torch.all(soft[..., 3:] == 0)


def test_straight_through_gumbel_forward_hard_backward_soft():
    logits = torch.tensor([[1.0, 2.0, 0.5, NEG_INF]], requires_grad=True)
    g = torch.Generator().manual_seed(3)
    y = gumbel_softmax_st(logits, 0.7, g)
    hard = torch.nn.functional.one_hot(y.argmax(-1), 4).float()
    torch.testing.assert_close(y.detach(), hard, atol=1e-6, rtol=0)  # forward: hard one-hot
    (y * torch.tensor([[1.0, -1.0, 2.0, 5.0]])).sum().backward()
    grad = logits.grad[0]
    assert torch.all(torch.isfinite(grad))
    assert grad[:3].abs().sum() > 0  # gradient reaches the live logits
    assert grad[3] == 0  # and not the masked one


def test_rao_blackwellised_draws_are_gumbels_conditioned_on_the_chosen_target():
    logits = torch.tensor([[1.0, 2.0, 0.5, -0.3]]).expand(500, 4)
    g = torch.Generator().manual_seed(0)
    d = torch.nn.functional.one_hot(torch.randint(0, 4, (500,), generator=g), 4).float()
    from skyfleet.brain.networks import conditional_gumbel

    perturbed = conditional_gumbel(logits, d, 8, g)  # (8, 500, 4) perturbed logits
    # every conditional draw keeps the chosen target on top …
    assert torch.all(perturbed.argmax(-1) == d.argmax(-1))
    # … and the top value is Gumbel(log Z): mean log Z + Euler-Mascheroni γ (unconditioned)
    top = (perturbed * d).sum(-1)
    expected = torch.logsumexp(logits[0], -1) + 0.5772
    assert abs(top.mean().item() - expected.item()) < 0.05


def test_rao_blackwellised_estimator_is_hard_forward_and_unbiased_against_st():
    from skyfleet.brain.networks import gumbel_rao_st

    base = torch.tensor([1.0, 2.0, 0.5, NEG_INF])
    w = torch.tensor([1.0, -1.0, 2.0, 5.0])
    grads, freq = {}, None
    for name, fn in (("st", gumbel_softmax_st), ("rao", gumbel_rao_st)):
        logits = base.repeat(20000, 1).requires_grad_(True)
        y = fn(logits, 0.7, torch.Generator().manual_seed(1))
        hard = torch.nn.functional.one_hot(y.argmax(-1), 4).float()
        torch.testing.assert_close(y.detach(), hard, atol=1e-6, rtol=0)
        (y * w).sum().backward()
        grads[name] = logits.grad.mean(0)
        assert torch.all(logits.grad[:, 3] == 0)  # never the masked target
        freq = y.detach().mean(0)
    # the hard samples follow softmax(logits); the mean gradients agree (same expectation)
    torch.testing.assert_close(freq, torch.softmax(base, -1), atol=0.015, rtol=0)
    torch.testing.assert_close(grads["rao"], grads["st"], atol=0.02, rtol=0)


def test_soft_estimator_is_the_relaxed_sample_with_the_st_argmax():
    from skyfleet.brain.networks import gumbel_softmax_soft

    logits = torch.randn(64, 5)
    soft = gumbel_softmax_soft(logits, 0.5, torch.Generator().manual_seed(4))
    st = gumbel_softmax_st(logits, 0.5, torch.Generator().manual_seed(4))
    torch.testing.assert_close(soft.sum(-1), torch.ones(64))
    assert torch.equal(soft.argmax(-1), st.argmax(-1)) and not torch.equal(soft, st.detach())


def test_continuous_head_is_conditioned_on_the_target_and_passes_gradient_to_it():
    torch.manual_seed(0)
    actor = DualHeadActor(n_nets=1, obs_dim=4, n_targets=3, hidden=(8, 8))
    h = actor.features(torch.randn(1, 1, 4))
    u0 = actor.controls(h, torch.tensor([[[1.0, 0.0, 0.0]]]))
    u1 = actor.controls(h, torch.tensor([[[0.0, 1.0, 0.0]]]))
    assert not torch.allclose(u0, u1)
    # through the straight-through sample, the control loss reaches the discrete logits
    obs = torch.randn(1, 8, 4)
    mask = torch.ones(1, 8, 3, dtype=torch.int8)
    out = actor(obs, mask, temperature=1.0, generator=torch.Generator().manual_seed(0))
    out.u.sum().backward()
    assert actor.disc_head.weight.grad.abs().sum() > 0


def test_discrete_only_actor_hovers_at_full_power_and_cpu():
    actor = DualHeadActor(n_nets=1, obs_dim=4, n_targets=3, hidden=(8, 8), discrete_only=True)
    out = actor(torch.randn(1, 2, 4), torch.ones(1, 2, 3, dtype=torch.int8))
    torch.testing.assert_close(out.u, torch.tensor([[[0.0, 0.0, 1.0, 1.0]] * 2]))
    assert actor.cont_head is None


def test_polyak_update_by_hand():
    src, tgt = (StackedLinear(n_nets=1, d_in=2, d_out=1) for _ in range(2))
    with torch.no_grad():
        src.weight.copy_(torch.tensor([[[1.0], [3.0]]]))
        src.bias.fill_(2.0)
        tgt.weight.copy_(torch.tensor([[[-1.0], [1.0]]]))
        tgt.bias.fill_(0.0)
    polyak_(tgt, src, 0.25)  # 0.25·src + 0.75·tgt
    torch.testing.assert_close(tgt.weight, torch.tensor([[[-0.5], [1.5]]]))
    torch.testing.assert_close(tgt.bias, torch.full((1, 1, 1), 0.5))
    np.testing.assert_array_equal(src.weight.detach().numpy().ravel(), [1.0, 3.0])


def test_convergence_point_on_a_synthetic_curve(tmp_path):
    from skyfleet.brain.convergence import convergence_point, summarize, write_png

    ep = np.arange(300)
    reward = -100 + 50 * (1 - np.exp(-ep / 40.0))  # plateau ≈ −50, start ≈ −100
    hit, r0, r_inf = convergence_point(reward, window=1, tail=20)
    # progress (R − R0)/(R∞ − R0) ≥ 0.95 ⇔ exp(−e/40) ≤ ~0.05 ⇒ e ≈ 40·ln 20 ≈ 120
    assert 100 <= hit <= 125
    assert convergence_point(-reward, window=1)[0] is None  # a run that gets worse
    d = tmp_path / "run"
    d.mkdir()
    lines = ["episode,env_steps,reward,tcr,malicious_share,wall_s"]
    lines += [f"{i + 1},{(i + 1) * 10},{r},0.8,0.01,0.1" for i, r in enumerate(reward)]
    (d / "train.csv").write_text("\n".join(lines) + "\n")
    s = summarize([str(d)], window=1, tail=20)["runs"][0]
    assert s["env_steps_95"] == 10 * s["episode_95"]
    assert summarize([str(d / "train.csv")], window=1, tail=20)["runs"][0] == {
        **s,
        "run": str(d / "train.csv"),
    }  # a log file reads as its directory does
    write_png([str(d)], tmp_path / "c.png", window=5, baselines={"greedy": -60.0})
    assert (tmp_path / "c.png").read_bytes()[:4] == b"\x89PNG"
