"""Small batched `nn.Module`s for the hybrid-action MADDPG: one weight tensor holds every agent's
layer, so the N actors (and the N critics) run as one batched matmul instead of a Python loop.

Shapes: a stack of `n_nets` networks maps x (n_nets, B, in) to (n_nets, B, out). With parameter
sharing, `n_nets = 1` and the agents are folded into the batch (the agent id is then part of
the input, see `hybrid_maddpg.ActorSpec`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import nn
from torch.nn import functional as F

NEG_INF = -1.0e9
"""Logit given to masked (absent) targets: exp(NEG_INF − max) is exactly 0 in float32."""


class StackedLinear(nn.Module):
    """`n_nets` independent affine layers: y[a] = x[a] @ W[a] + b[a]."""

    def __init__(self, *, n_nets: int, d_in: int, d_out: int) -> None:
        super().__init__()
        self.weight = nn.Parameter(torch.empty(n_nets, d_in, d_out))
        self.bias = nn.Parameter(torch.empty(n_nets, 1, d_out))
        bound = 1.0 / math.sqrt(d_in)  # nn.Linear's default init, per network
        nn.init.uniform_(self.weight, -bound, bound)
        nn.init.uniform_(self.bias, -bound, bound)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.baddbmm(self.bias, x, self.weight)


class StackedMLP(nn.Module):
    """ReLU MLP d_in → hidden… → d_out for `n_nets` networks at once (no activation at the end)."""

    def __init__(
        self, *, n_nets: int, d_in: int, hidden: tuple[int, ...], d_out: int, float_out: bool = True
    ) -> None:
        super().__init__()
        self.float_out = float_out
        """Under a bfloat16 autocast, run the last layer in float32 (an output: Q, logits,
        controls; False for a layer whose output is another network's hidden input)."""
        dims = (d_in, *hidden, d_out)
        self.layers = nn.ModuleList(
            StackedLinear(n_nets=n_nets, d_in=a, d_out=b)
            for a, b in zip(dims[:-1], dims[1:], strict=True)
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.tail(self.layers[0](x))

    def tail(self, h1: torch.Tensor, nets: int | None = None) -> torch.Tensor:
        """The layers after the first, from its pre-activation h1 (n_nets, B, d_1): for callers
        that compute the first layer by parts. `nets`: run only the first `nets` of the stacked
        networks (None: all)."""
        x = h1
        last = len(self.layers) - 2
        for i, layer in enumerate(self.layers[1:]):
            w, b = layer.weight, layer.bias
            if nets is not None:
                w, b = w[:nets], b[:nets]
            if i == last and self.float_out and torch.is_autocast_enabled("cpu"):
                # the output layer in float32 under a bfloat16 autocast: Q ≈ −10 would move
                # in steps of 0.06 in bfloat16, coarser than the rewards it must tell apart
                with torch.autocast("cpu", enabled=False):
                    x = torch.baddbmm(b, F.relu(x).float(), w)
            else:
                x = torch.baddbmm(b, F.relu(x), w)
        return x


@dataclass(frozen=True)
class ActorOut:
    """One actor pass. logits: (n, B, K+1) masked; onehot: (n, B, K+1) the chosen target (hard
    one-hot, straight-through gradient where sampled); u: (n, B, 4) controls in [−1, 1]."""

    logits: torch.Tensor
    onehot: torch.Tensor
    u: torch.Tensor


class DualHeadActor(nn.Module):
    """The paper's dual-head actor μ_θ (Sec. IV-C-1).

    A shared encoder o → h (hidden[:-1] widths, then hidden[-1] features); a discrete head
    h → K+1 target logits (absent neighbours masked to −1e9) — either one linear layer, or, with
    `slot_index`, one small scorer applied to [h, features of slot k] for every slot k (so the
    head ranks slots by what it sees of them, not by their position); a continuous head
    [h, one-hot(target)] → hidden[-1] → 4 controls through tanh, i.e. conditioned on the
    selected discrete action. With `discrete_only` the continuous head is absent (hover at full
    power and CPU); with `hover` the velocity outputs are held at 0.
    """

    def __init__(
        self,
        *,
        n_nets: int,
        obs_dim: int,
        n_targets: int,
        hidden: tuple[int, ...],
        n_controls: int = 4,
        discrete_only: bool = False,
        hover: bool = False,
        slot_index: tuple[tuple[int, ...], ...] | None = None,
        estimator: str = "st",
        factored: bool = False,
    ) -> None:
        super().__init__()
        self.n_targets, self.n_controls, self.discrete_only = n_targets, n_controls, discrete_only
        self.factored = factored  # slot scorer's first layer by parts (`masked_logits`)
        self.sample = ESTIMATORS[estimator]  # how a temperature turns logits into a target
        self.hover = hover  # velocities held at 0 (u[0:2] = 0); P_tx and f_alloc still learned
        self.encoder = StackedMLP(
            n_nets=n_nets, d_in=obs_dim, hidden=hidden[:-1], d_out=hidden[-1], float_out=False
        )
        if slot_index is None:  # one linear layer h → K+1 logits
            self.slot_index = None
            self.disc_head: nn.Module = StackedLinear(
                n_nets=n_nets, d_in=hidden[-1], d_out=n_targets
            )
        else:  # one scorer shared by the K+1 slots: logit_k = g([h, feat_k])
            self.register_buffer("slot_index", torch.tensor(slot_index, dtype=torch.long))
            n_feat = len(slot_index[0])
            self.disc_head = StackedMLP(
                n_nets=n_nets, d_in=hidden[-1] + n_feat, hidden=(hidden[-1],), d_out=1
            )
        self.cont_head = (
            None
            if discrete_only
            else StackedMLP(
                n_nets=n_nets, d_in=hidden[-1] + n_targets, hidden=(hidden[-1],), d_out=n_controls
            )
        )

    def init_controls(self, u0: tuple[float, ...]) -> None:
        """Start the continuous head near u = u0 (last layer: weights ×0.1, bias atanh(u0))."""
        if self.cont_head is None:
            return
        last = self.cont_head.layers[-1]
        with torch.no_grad():
            last.weight.mul_(0.1)
            last.bias.copy_(
                torch.atanh(torch.tensor(u0, dtype=last.bias.dtype)).expand_as(last.bias)
            )

    def features(self, obs: torch.Tensor) -> torch.Tensor:
        return F.relu(self.encoder(obs))

    def masked_logits(self, h: torch.Tensor, mask: torch.Tensor, obs: torch.Tensor) -> torch.Tensor:
        if self.slot_index is None:
            logits = self.disc_head(h)
        else:
            table = slot_table(obs, self.slot_index)  # (n, B, K+1, F)
            n, b, k1, n_feat = table.shape
            if self.factored:  # [h, feat_k] W = h W_h (once per row) + feat_k W_f (per slot)
                first, d_h = self.disc_head.layers[0], h.shape[-1]
                hw = torch.baddbmm(first.bias, h, first.weight[:, :d_h])  # (n, B, H)
                # slot-major (n·(K+1), B, …), so that h W_h broadcasts over the slots
                feat = table.permute(0, 2, 1, 3).reshape(n * k1, b, n_feat)
                w_f = first.weight[:, d_h:].unsqueeze(1).expand(n, k1, n_feat, -1)
                hw = hw if n == 1 else hw.unsqueeze(1).expand(n, k1, b, -1).reshape(n * k1, b, -1)
                z1 = torch.baddbmm(hw, feat, w_f.reshape(n * k1, n_feat, -1))
                out = self.disc_head.tail(z1.view(n, k1 * b, -1))  # (n, (K+1)·B, 1)
                logits = out.view(n, k1, b).transpose(1, 2)
            else:
                z = torch.cat([h.unsqueeze(2).expand(n, b, k1, h.shape[-1]), table], dim=-1)
                logits = self.disc_head(z.reshape(n, b * k1, -1)).reshape(n, b, k1)
        return logits.masked_fill(mask == 0, NEG_INF)

    def controls(self, h: torch.Tensor, onehot: torch.Tensor) -> torch.Tensor:
        if self.cont_head is None:  # hover at full power and full CPU: u = [0, 0, 1, 1]
            u = h.new_zeros((*h.shape[:-1], self.n_controls))
            u[..., 2:] = 1.0
            return u
        u = torch.tanh(self.cont_head(torch.cat([h, onehot], dim=-1)))
        if self.hover:
            u = torch.cat([torch.zeros_like(u[..., :2]), u[..., 2:]], dim=-1)
        return u

    def forward(
        self,
        obs: torch.Tensor,
        mask: torch.Tensor,
        temperature: float | None = None,
        generator: torch.Generator | None = None,
    ) -> ActorOut:
        """temperature None: deterministic (argmax) target; else a Gumbel sample at that
        temperature through the actor's estimator (`ESTIMATORS`)."""
        h = self.features(obs)
        logits = self.masked_logits(h, mask, obs)
        if temperature is None:
            onehot = F.one_hot(logits.argmax(-1), self.n_targets).to(logits.dtype)
        else:
            onehot = self.sample(logits, temperature, generator)
        return ActorOut(logits, onehot, self.controls(h, onehot))


def slot_table(obs: torch.Tensor, slot_index: torch.Tensor) -> torch.Tensor:
    """obs (…, D), slot_index (K+1, F) with −1 for "none" → (…, K+1, F) slot features."""
    padded = torch.cat([obs, obs.new_zeros((*obs.shape[:-1], 1))], dim=-1)
    return padded[..., slot_index]


def gumbel_noise(logits: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
    """Gumbel(0, 1) noise shaped like `logits`: −log(−log U), U ~ Uniform(0, 1)."""
    u = torch.rand(logits.shape, generator=generator, dtype=logits.dtype, device=logits.device)
    e = -torch.log(u.clamp_min(1e-20))  # Exp(1) sample
    return -torch.log(e.clamp_min(1e-20))


def gumbel_softmax_st(
    logits: torch.Tensor, temperature: float, generator: torch.Generator | None = None
) -> torch.Tensor:
    """Straight-through Gumbel-Softmax: forward is the hard one-hot of argmax(logits + g),
    backward is the gradient of softmax((logits + g) / temperature). Masked logits (−1e9) keep
    probability 0 in both."""
    soft = F.softmax((logits + gumbel_noise(logits, generator)) / temperature, dim=-1)
    hard = F.one_hot(soft.argmax(-1), logits.shape[-1]).to(soft.dtype)
    return hard + soft - soft.detach()


def gumbel_softmax_soft(
    logits: torch.Tensor, temperature: float, generator: torch.Generator | None = None
) -> torch.Tensor:
    """Relaxed Gumbel-Softmax (no straight-through): forward and backward are the soft sample
    softmax((logits + g) / temperature); its argmax is the same target the ST sample picks.
    The critic then sees a soft action where the replay holds hard ones."""
    return F.softmax((logits + gumbel_noise(logits, generator)) / temperature, dim=-1)


RAO_SAMPLES = 8
"""Conditional Gumbel draws averaged by the Rao-Blackwellised estimator."""


def gumbel_rao_st(
    logits: torch.Tensor, temperature: float, generator: torch.Generator | None = None
) -> torch.Tensor:
    """Rao-Blackwellised straight-through Gumbel-Softmax (Paulus et al., ICLR 2021): forward is
    the hard one-hot D of argmax(logits + g); backward is the gradient of the mean over
    `RAO_SAMPLES` draws of softmax((logits + g') / T) with g' drawn from the Gumbels
    *conditioned on* argmax = D — same mean gradient as ST-GS, lower variance.

    Conditional draw (E ~ Exp(1), log Z = logsumexp(logits)): the chosen class gets the top
    value log Z − log E_i; every other j the truncated −log(E_j e^{−θ_j} + E_i e^{−log Z})."""
    with torch.no_grad():
        pick = (logits + gumbel_noise(logits, generator)).argmax(-1)
    d = F.one_hot(pick, logits.shape[-1]).to(logits.dtype)
    perturbed = conditional_gumbel(logits.detach(), d, RAO_SAMPLES, generator)
    noise = perturbed - logits.detach()  # held fixed: the gradient flows through `logits`
    soft = F.softmax((logits + noise) / temperature, dim=-1).mean(0)
    return d + soft - soft.detach()


@torch.no_grad()
def conditional_gumbel(
    logits: torch.Tensor, d: torch.Tensor, k: int, generator: torch.Generator | None = None
) -> torch.Tensor:
    """k draws (k, …, K) of logits + Gumbel noise conditioned on argmax = the one-hot d."""
    u = torch.rand((k, *logits.shape), generator=generator, dtype=logits.dtype)
    log_e = torch.log((-torch.log(u.clamp_min(1e-20))).clamp_min(1e-30))  # log Exp(1)
    log_z = torch.logsumexp(logits, dim=-1, keepdim=True)
    log_ei = (d * log_e).sum(-1, keepdim=True)
    top = log_z - log_ei
    rest = -torch.logaddexp(log_e - logits, log_ei - log_z)
    return torch.where(d.bool(), top, rest)


ESTIMATORS = {"st": gumbel_softmax_st, "rao": gumbel_rao_st, "soft": gumbel_softmax_soft}
"""Discrete-action gradient estimators, by `brain.gumbel_estimator` name."""


class CentralCritic(nn.Module):
    """Q_φ_n(s, o_n, a_1…a_N) for every agent n at once (`n_nets` = N, or 1 when shared).

    Input per agent: the global state s, the agent's own observation o_n (so the critic can read
    which neighbour each of its target slots is), and the joint action (every agent's target
    one-hot and controls u). hidden: the paper's 3-layer MLP widths.
    """

    def __init__(self, *, n_nets: int, d_in: int, hidden: tuple[int, ...]) -> None:
        super().__init__()
        self.net = StackedMLP(n_nets=n_nets, d_in=d_in, hidden=hidden, d_out=1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x).squeeze(-1)


def polyak_(target: nn.Module, source: nn.Module, tau: float) -> None:
    """θ' ← τ θ + (1 − τ) θ' for every parameter, in place (Algorithm 1, last step)."""
    with torch.no_grad():
        t_params = list(target.parameters())
        s_params = list(source.parameters())
        torch._foreach_lerp_(t_params, s_params, tau)


__all__ = [
    "NEG_INF",
    "ActorOut",
    "CentralCritic",
    "DualHeadActor",
    "StackedLinear",
    "StackedMLP",
    "ESTIMATORS",
    "conditional_gumbel",
    "gumbel_rao_st",
    "gumbel_softmax_soft",
    "gumbel_softmax_st",
    "polyak_",
]
