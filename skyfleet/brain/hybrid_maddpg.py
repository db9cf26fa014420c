"""Hybrid-action MADDPG (paper Sec. IV-C, Algorithm 1, Eqs. 24-26), all agents batched.

`HybridMADDPG.update` reads top to bottom: targets (Eq. 25) → critic (Eq. 24) → actor (Eq. 26)
→ Polyak. The N actors and the N critics are stacks of networks (`networks.StackedMLP`), so
one update is a handful of batched matmuls instead of a Python loop over agents; with
`share_actor` / `share_critic` one network serves every agent and reads a one-hot agent id.

Tensors in `update` are (N, B, …): agent first, batch second.
Joint action per agent: [one-hot target (K+1), controls u (4) in [−1, 1]] (u absent when
`discrete_only`).
"""

from __future__ import annotations

import copy
import os
import shutil
from dataclasses import asdict, dataclass, fields
from typing import Any

import numpy as np
import torch
from torch.nn import functional as F

from skyfleet.brain.networks import CentralCritic, DualHeadActor, polyak_, slot_table
from skyfleet.config import BrainConfig
from skyfleet.errors import UsageError

_BRAIN = BrainConfig()
"""The `[brain]` defaults: the learner's hyper-parameters have no second set."""


@dataclass(frozen=True)
class LearnerSpec:
    """Shapes and hyper-parameters of the learner (the checkpoint stores it). Every
    hyper-parameter that `BrainConfig` also has takes its default from there — one source —
    and `from_brain` copies a scenario's `[brain]` values over."""

    n_agents: int
    obs_dim: int
    state_dim: int
    n_targets: int
    """K + 1 (slot 0 = compute locally)."""
    n_controls: int = 4
    hidden: tuple[int, ...] = _BRAIN.hidden
    gamma: float = _BRAIN.gamma
    tau: float = _BRAIN.tau
    lr_actor: float = _BRAIN.lr_actor
    lr_critic: float = _BRAIN.lr_critic
    share_actor: bool = _BRAIN.share_actor
    """One actor for all agents, with a one-hot agent id appended to the observation."""
    agent_id: bool = _BRAIN.agent_id
    """The shared actor reads the one-hot agent id (false: none, so it runs on any N)."""
    share_critic: bool = _BRAIN.share_critic
    """One critic for all agents, with a one-hot agent id appended to its input."""
    discrete_only: bool = _BRAIN.discrete_only
    """Ablation: no continuous head; controls fixed at hover, full power, full CPU."""
    hover: bool = _BRAIN.hover
    """Velocities held at 0 (no trajectory control); P_tx and f_alloc still learned."""
    zero_features: tuple[int, ...] = ()
    """Observation indices zeroed before the actor sees them (ablation: reputation hidden)."""
    logit_reg: float = _BRAIN.logit_reg
    """Weight of mean(logit²) in the actor loss (keeps the Gumbel logits bounded)."""
    slot_index: tuple[tuple[int, ...], ...] | None = None
    """(K+1, F) observation indices of each target slot's features (−1: none; row 0 = the
    agent itself). When set, critic n also reads the features of the slot agent n chose,
    Σ_k onehot_k · feat_k (differentiable through the straight-through sample)."""
    slot_critic: bool = _BRAIN.slot_critic
    """Critics read the chosen slot's features (needs `slot_index`)."""
    slot_actor: bool = _BRAIN.slot_actor
    """The discrete head scores each slot from [h, its features] (needs `slot_index`)."""
    u_init: tuple[float, ...] | None = (0.0, 0.0, 0.9, 0.9)
    """Initial controls u of the continuous head (default: hover, ~95% power and CPU — the
    fixed schemes' operating point); None: plain init (u ≈ 0, i.e. mid-range power/CPU)."""
    center_controls: bool = True
    """Critics read u − u_init instead of u. Replayed controls sit near the head's initial
    operating point (u ≈ 0.9), so uncentred they act as extra bias inputs: while the critic's
    value scale is still moving, their weights absorb the shift and give every control a
    spurious slope that the actor then follows (measured: P_tx and f_alloc both driven to
    their floors within ~12 actor steps, with identical slopes although P_tx barely matters)."""
    gumbel_estimator: str = _BRAIN.gumbel_estimator
    """Discrete-action gradient estimator: "st" (straight-through Gumbel-Softmax), "rao"
    (Rao-Blackwellised ST), "soft" (relaxed, no straight-through); `networks.ESTIMATORS`."""
    twin_critics: bool = _BRAIN.twin_critics
    """Two critics per agent; TD targets take the smaller target Q (clipped double Q, the
    TD3 / MATD3 cure for a critic the actor exploits). The actor ascends the first."""
    target_noise: float = _BRAIN.target_noise
    """Std of the Gaussian noise on the target actors' controls u' (target-policy smoothing)."""
    target_noise_clip: float = _BRAIN.target_noise_clip
    """|noise| bound of the target-policy smoothing."""
    policy_delay: int = _BRAIN.policy_delay
    """Critic updates per actor update (the actor and the Polyak steps run every d-th)."""
    invert_gradients: bool = _BRAIN.invert_gradients
    """Scale the actor's gradient on u by the room left towards the bound it pushes to
    (Hausknecht & Stone's inverting gradients for bounded parameterised actions)."""
    factored: bool = True
    """Compute the critics' first layer (and the slot scorer's) by parts: the columns every
    agent shares (s and the joint action) once per sample instead of once per agent and
    sample, the agent id as a per-agent bias, and the actor step's own-action swap as a
    correction of agent n's block (`HybridMADDPG.q_values`). The same function as the
    concatenated input (False, the reference layout), equal to float rounding."""
    matmul: str = _BRAIN.matmul
    """Precision of the hidden layers' matmuls in `update` ("float32" or "bfloat16": CPU
    autocast around the update's forward passes, each network's output layer run in float32
    (`StackedMLP.tail`); the weights, their gradients and Adam's state stay float32)."""
    compile: bool = _BRAIN.compile
    """Run `td_targets`, `q_values` and `actor_objective` through `torch.compile` (inductor,
    default mode): the first calls of each compile it (on one core ≈ 15 s of CPU and 30-50 s of
    g++ with an empty inductor cache, a few seconds from a warm one), then the generated kernels
    run; the same functions, other float rounding. Acting is eager."""
    fused_adam: bool = True
    """Adam's step as one fused kernel over all parameters (torch's `fused=True`) instead
    of a loop of per-parameter ops (False): the same update rule, other float rounding."""

    @property
    def n_q(self) -> int:
        return 2 if self.twin_critics else 1

    @property
    def act_dim(self) -> int:
        return self.n_targets + (0 if self.discrete_only else self.n_controls)

    @property
    def actor_in(self) -> int:
        return self.obs_dim + (self.n_agents if self.share_actor and self.agent_id else 0)

    @property
    def critic_in(self) -> int:
        extra = self.n_agents if self.share_critic else 0
        if self.slot_index is not None and self.slot_critic:
            extra += len(self.slot_index[0])
        return self.state_dim + self.obs_dim + (1 + self.n_agents) * self.act_dim + extra

    @classmethod
    def from_brain(cls, brain: BrainConfig, **shapes: Any) -> LearnerSpec:
        """The spec of `shapes` (n_agents, obs_dim, …) with every `[brain]` namesake."""
        names = {f.name for f in fields(cls)} & {f.name for f in fields(BrainConfig)}
        return cls(**shapes, **{n: getattr(brain, n) for n in sorted(names - set(shapes))})

    def to_dict(self) -> dict:
        d = asdict(self)
        d["hidden"] = list(self.hidden)
        d["zero_features"] = list(self.zero_features)
        d["u_init"] = None if self.u_init is None else list(self.u_init)
        d["slot_index"] = None if self.slot_index is None else [list(r) for r in self.slot_index]
        return d

    @classmethod
    def from_dict(cls, d: dict) -> LearnerSpec:
        d = dict(d)
        d["hidden"] = tuple(d["hidden"])
        d["zero_features"] = tuple(d.get("zero_features", ()))
        d["u_init"] = None if d.get("u_init") is None else tuple(d["u_init"])
        si = d.get("slot_index")
        d["slot_index"] = None if si is None else tuple(tuple(r) for r in si)
        return cls(**d)


class HybridMADDPG:
    """N dual-head actors μ_θn, N centralised critics Q_φn, their targets, two Adam optimisers."""

    def __init__(self, spec: LearnerSpec, seed: int = 0) -> None:
        self.spec = s = spec
        with torch.random.fork_rng():  # seeded init without touching the global RNG
            torch.manual_seed(seed)
            n_a = 1 if s.share_actor else s.n_agents
            n_c = 1 if s.share_critic else s.n_agents
            self.actor = DualHeadActor(
                n_nets=n_a,
                obs_dim=s.actor_in,
                n_targets=s.n_targets,
                hidden=s.hidden,
                n_controls=s.n_controls,
                discrete_only=s.discrete_only,
                hover=s.hover,
                slot_index=s.slot_index if s.slot_actor else None,
                estimator=s.gumbel_estimator,
                factored=s.factored,
            )
            self.critic = CentralCritic(n_nets=n_c * s.n_q, d_in=s.critic_in, hidden=s.hidden)
            if s.u_init is not None:
                self.actor.init_controls(s.u_init)
        self.actor_targ = copy.deepcopy(self.actor).requires_grad_(False)
        self.critic_targ = copy.deepcopy(self.critic).requires_grad_(False)
        fused = {"fused": True} if s.fused_adam else {}
        self.opt_actor = torch.optim.Adam(self.actor.parameters(), lr=s.lr_actor, **fused)
        self.opt_critic = torch.optim.Adam(self.critic.parameters(), lr=s.lr_critic, **fused)
        self._eye = torch.eye(s.n_agents)
        # critic-side offset of the joint action: 0 on the one-hots, u_init on the controls
        offset = torch.zeros(s.act_dim)
        if s.center_controls and s.u_init is not None and not s.discrete_only:
            offset[s.n_targets :] = torch.tensor(s.u_init)
        self._act_offset = offset
        self._zero = torch.tensor(list(s.zero_features), dtype=torch.long)
        # the chosen slot's features for the critic (`networks.slot_table`; −1 → 0)
        self._slot = (
            torch.tensor(s.slot_index, dtype=torch.long)
            if s.slot_index is not None and s.slot_critic
            else None
        )
        self._rows = self._critic_rows()
        self.gumbel = torch.Generator().manual_seed(seed + 1)
        self.smoothing = torch.Generator().manual_seed(seed + 2)
        self.updates = 0
        if s.compile:
            require_cxx()
            self.td_targets = torch.compile(self.td_targets)  # type: ignore[method-assign]
            self.q_values = torch.compile(self.q_values)  # type: ignore[method-assign]
            self.actor_objective = torch.compile(self.actor_objective)  # type: ignore[method-assign]

    # ------------------------------------------------------------------ input plumbing

    def actor_input(self, obs: torch.Tensor) -> torch.Tensor:
        """obs (B, N, D) → actor input (n_nets, B', D'): agents first; shared: agents folded
        into the batch and (with `agent_id`) a one-hot id appended."""
        x = obs.transpose(0, 1)  # (N, B, D)
        if self._zero.numel():
            x = x.index_fill(-1, self._zero, 0.0)
        if not self.spec.share_actor:
            return x
        n, b, _ = x.shape
        if not self.spec.agent_id:
            return x.reshape(1, n * b, -1)
        ids = self._eye[:, None, :].expand(n, b, n)
        return torch.cat([x, ids], dim=-1).reshape(1, n * b, -1)

    def _unfold(self, t: torch.Tensor, b: int) -> torch.Tensor:
        """(1, N·B, …) → (N, B, …) for a shared actor; identity otherwise."""
        return t.reshape(self.spec.n_agents, b, *t.shape[2:]) if self.spec.share_actor else t

    def run_actor(self, actor, obs, mask, temperature=None, generator=None):
        """Actor pass on (B, N, …) inputs; returns logits, one-hot, u as (N, B, …)."""
        b = obs.shape[0]
        m = mask.transpose(0, 1)
        if self.spec.share_actor:
            m = m.reshape(1, -1, m.shape[-1])
        out = actor(self.actor_input(obs), m, temperature, generator)
        return self._unfold(out.logits, b), self._unfold(out.onehot, b), self._unfold(out.u, b)

    def joint_action(self, onehot: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """(N, B, K+1), (N, B, 4) → (B, N, act_dim)."""
        a = onehot if self.spec.discrete_only else torch.cat([onehot, u], dim=-1)
        return a.transpose(0, 1)

    def critic_input(self, state, obs, joint) -> torch.Tensor:
        """state (B, S), obs (B, N, D), joint (N, B, N, act_dim) (critic n's joint action) or
        (B, N, act_dim) (one for all) → (N, B, critic_in): per agent n [s, o_n, a_n, a_1…a_N]
        (shared critic: (1, N·B, …) with a one-hot agent id). a_n is repeated in front so that
        a shared critic need not find agent n's block among the N by its id."""
        s = self.spec
        n, b = s.n_agents, state.shape[0]
        if joint.dim() == 3:
            joint = joint.unsqueeze(0).expand(n, b, n, s.act_dim)
        joint = joint - self._act_offset
        ids = torch.arange(n)
        own = joint[ids, :, ids]  # (N, B, act_dim): agent n's own action
        obs_n = obs.transpose(0, 1)  # (N, B, D)
        parts = [
            state.unsqueeze(0).expand(n, b, s.state_dim),
            obs_n,
            own,
            joint.reshape(n, b, n * s.act_dim),
        ]
        if self._slot is not None:
            table = slot_table(obs_n, self._slot)  # (N, B, K+1, F)
            parts.append((own[..., : s.n_targets, None] * table).sum(-2))
        if s.share_critic:
            parts.append(self._eye[:, None, :].expand(n, b, n))
            return torch.cat(parts, dim=-1).reshape(1, n * b, -1)
        return torch.cat(parts, dim=-1)

    def q_values(self, critic, state, obs, joint, live=None, n_q=None) -> torch.Tensor:
        """(n_q, N, B) Q_n for every agent n from the first `n_q` (default: all; 2 when twin)
        critics. joint (B, N, act_dim): the joint action every critic reads; live (N, B,
        act_dim), when given: critic n reads agent n's action from live[n] instead (the actor
        step), the others from joint."""
        if self.spec.factored:
            return self._q_factored(critic, state, obs, joint, live, n_q or self.spec.n_q)
        if live is not None:
            own = self._eye[:, None, :, None].bool()  # (N, 1, N, 1): critic n swaps in agent n
            joint = torch.where(own, live[:, :, None, :], joint[None])  # (N, B, N, act_dim)
        x = self.critic_input(state, obs, joint)
        q = critic(x.repeat(self.spec.n_q, 1, 1) if self.spec.n_q > 1 else x)
        q = q.reshape(self.spec.n_q, self.spec.n_agents, state.shape[0])
        return q if n_q is None else q[:n_q]

    def _critic_rows(self) -> dict[str, torch.Tensor]:
        """Rows of the critics' first-layer weight by what they read (`critic_input`'s order
        [s, o_n, a_n, a_1…a_N, chosen slot's features, agent id]): "shared" the columns equal
        for every agent n (s, a_1…a_N), "agent" those of agent n (o_n, a_n, its slot's
        features), "joint" a_1…a_N, "id" the agent id."""
        s = self.spec
        n_joint = s.n_agents * s.act_dim
        a0 = s.state_dim + s.obs_dim  # a_n starts here
        j0 = a0 + s.act_dim  # a_1…a_N start here
        f0 = j0 + n_joint  # slot features (or the id) start here
        n_feat = 0 if self._slot is None else len(s.slot_index[0])
        rows = {
            "shared": [*range(s.state_dim), *range(j0, f0)],
            "agent": [*range(s.state_dim, j0), *range(f0, f0 + n_feat)],
            "joint": list(range(j0, f0)),
            "id": list(range(f0 + n_feat, s.critic_in)),
        }
        return {k: torch.tensor(v, dtype=torch.long) for k, v in rows.items()}

    def _q_factored(self, critic, state, obs, joint, live, n_q: int) -> torch.Tensor:
        """`q_values` with the first layer by parts (`LearnerSpec.factored`): per critic
        h_1[n] = b + [s, a]·W_shared + [o_n, a_n, feat_n]·W_agent + W_id[n]
        (+ (live_n − a_n)·W_joint[block n] in the actor step)."""
        s = self.spec
        n, b, d_a = s.n_agents, state.shape[0], s.act_dim
        first = critic.net.layers[0]
        n_c = first.weight.shape[0] // s.n_q  # 1 (shared critic) or N
        w = first.weight[: n_q * n_c].view(n_q, n_c, s.critic_in, -1)
        width = w.shape[-1]
        base = joint - self._act_offset  # (B, N, act_dim)
        own = base.transpose(0, 1)  # (N, B, act_dim): agent n's own action
        if live is not None:
            own_live = live - self._act_offset
            delta, own = own_live - own, own_live
        obs_n = obs.transpose(0, 1)  # (N, B, D)
        parts = [obs_n, own]
        if self._slot is not None:
            table = slot_table(obs_n, self._slot)  # (N, B, K+1, F)
            parts.append((own[..., : s.n_targets, None] * table).sum(-2))
        x_agent = torch.cat(parts, dim=-1)  # (N, B, D + act_dim + F)
        x_shared = torch.cat([state, base.reshape(b, n * d_a)], dim=-1)  # (B, S + N·act_dim)
        bias = first.bias[: n_q * n_c].view(n_q, n_c, 1, width)
        if self._rows["id"].numel():  # one-hot id · W_id = row n of W_id
            bias = bias + w[:, 0, self._rows["id"]].unsqueeze(2)  # (n_q, N, 1, H)
        # the per-sample part plus the biases, (n_q, N, B, H): the matmuls below add onto it
        h = torch.matmul(x_shared, w[:, :, self._rows["shared"]]) + bias
        h = h.expand(n_q, n, b, width)
        w_agent = w[:, :, self._rows["agent"]]  # (n_q, n_c, D + act_dim + F, H)
        if n_c == 1:  # one critic for all: agents folded into the rows of one matmul
            x = x_agent.reshape(1, n * b, -1).expand(n_q, n * b, -1)
            h = torch.baddbmm(h.reshape(n_q, n * b, width), x, w_agent[:, 0])
        else:
            x = x_agent.expand(n_q, *x_agent.shape).reshape(n_q * n, b, -1)
            h = torch.baddbmm(h.reshape(n_q * n, b, width), x, w_agent.flatten(0, 1))
        if live is not None:
            w_joint = w[:, :, self._rows["joint"]].view(n_q, n_c, n, d_a, width)
            ids = torch.arange(n)
            block = w_joint[:, 0] if n_c == 1 else w_joint[:, ids, ids]  # (n_q, N, act_dim, H)
            x = delta.expand(n_q, *delta.shape).reshape(n_q * n, b, d_a)
            h = torch.baddbmm(h.view(n_q * n, b, width), x, block.flatten(0, 1))
        q = critic.net.tail(h.reshape(n_q * n_c, -1, width), nets=n_q * n_c).squeeze(-1)
        return q.reshape(n_q, n, b)

    @torch.no_grad()
    def init_value(self, mean_reward: float) -> None:
        """Start every critic (and its target) at Q = r̄ / (1 − γ), the value of a policy that
        earns the replay's mean reward forever, so the first updates learn the value's shape
        rather than its scale (output bias of the last layer; its weights are left as drawn)."""
        q0 = mean_reward / (1.0 - self.spec.gamma)
        for critic in (self.critic, self.critic_targ):
            critic.net.layers[-1].bias.fill_(q0)

    # ------------------------------------------------------------------ acting

    @torch.no_grad()
    def act(
        self,
        obs: np.ndarray,
        mask: np.ndarray,
        temperature: float | None,
        noise_std: float,
        rng: np.random.Generator,
    ) -> tuple[np.ndarray, np.ndarray]:
        """One slot for all agents: obs (N, D), mask (N, K+1) → target (N,), u (N, 4) in
        [−1, 1]; or a batched env's slot, obs (E, N, D), mask (E, N, K+1) → (E, N), (E, N, 4).
        temperature None and noise_std 0: the deterministic policy."""
        one = np.ndim(obs) == 2
        o = torch.from_numpy(np.asarray(obs, np.float32))
        m = torch.from_numpy(np.asarray(mask))
        if one:
            o, m = o[None], m[None]
        _, onehot, u = self.run_actor(self.actor, o, m, temperature, self.gumbel)
        target = onehot.argmax(-1).transpose(0, 1).numpy()  # run_actor's (N, B, …): agents first
        u = u.transpose(0, 1).numpy().astype(np.float64)
        if one:
            target, u = target[0], u[0]
        if noise_std > 0 and not self.spec.discrete_only:
            noise = rng.normal(0.0, noise_std, u.shape)
            if self.spec.hover:
                noise[..., :2] = 0.0  # held velocities stay held
            u = np.clip(u + noise, -1.0, 1.0)
        return target, u

    # ------------------------------------------------------------------ learning

    def update(
        self, batch: dict[str, np.ndarray], temperature: float, train_actor: bool = True
    ) -> dict[str, float]:
        """One gradient step of every critic and (unless `train_actor` is False: critic warm-up)
        every actor on a minibatch (numpy arrays (B, …))."""
        temp: float | torch.Tensor = temperature
        if self.spec.compile:  # as a tensor the compiled graph takes the annealed temperature
            temp = torch.tensor(temperature, dtype=torch.float32)  # as an input (no recompile)
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=self.spec.matmul == "bfloat16"):
            return self._update(self.tensors(batch), temp, train_actor)

    def _update(
        self, t: dict[str, torch.Tensor], temperature: float | torch.Tensor, train_actor: bool
    ) -> dict[str, float]:
        # 1. targets (Eq. 25): y_n = r_n + γ Q'_n(s', o', a') with a'_j = μ'_j(o'_j)
        y = self.td_targets(t)

        # 2. critic (Eq. 24): minimise the MSBE of every agent's critic (of both, when twin)
        q = self.q_values(self.critic, t["state"], t["obs"], t["taken"])
        critic_loss = F.mse_loss(q, y.expand_as(q))
        self.opt_critic.zero_grad(set_to_none=True)
        critic_loss.backward()
        self.opt_critic.step()

        # 3. actor (Eq. 26): ascend Q_n(s, o_n, a_1…a_n…a_N)|a_n = μ_θn(o_n)
        actor_loss = torch.zeros(())
        delayed = self.updates % self.spec.policy_delay != 0
        if train_actor and not delayed:
            self.critic.requires_grad_(False)  # the actor step leaves the critics untouched
            q_pi, reg = self.actor_objective(t, temperature)
            self.critic.requires_grad_(True)
            actor_loss = -q_pi.mean() + self.spec.logit_reg * reg
            self.opt_actor.zero_grad(set_to_none=True)
            actor_loss.backward()
            self.opt_actor.step()

        # 4. Polyak: φ' ← τφ + (1−τ)φ', θ' ← τθ + (1−τ)θ' (with the actor, when delayed)
        if not delayed:
            polyak_(self.critic_targ, self.critic, self.spec.tau)
            polyak_(self.actor_targ, self.actor, self.spec.tau)
        self.updates += 1
        return {
            "critic_loss": critic_loss.item(),
            "actor_loss": actor_loss.item(),
            "q_mean": q.detach().mean().item(),
        }

    def tensors(self, batch: dict[str, np.ndarray]) -> dict[str, torch.Tensor]:
        """Minibatch as tensors, plus `taken`: the replayed joint action (B, N, act_dim)."""
        s = self.spec
        t = {k: torch.from_numpy(np.asarray(v)) for k, v in batch.items()}
        onehot = F.one_hot(t["target"].long(), s.n_targets).float()  # (B, N, K+1)
        t["taken"] = onehot if s.discrete_only else torch.cat([onehot, t["u"].float()], dim=-1)
        return t

    @torch.no_grad()
    def td_targets(self, t: dict[str, torch.Tensor]) -> torch.Tensor:
        """(N, B) y_n = r_n + γ (1 − done) Q'_n(s', o', μ'(o')); μ' deterministic (argmax),
        its controls smoothed by clipped noise when `target_noise` > 0; twin: min of the two Q'."""
        s = self.spec
        _, oh_next, u_next = self.run_actor(self.actor_targ, t["next_obs"], t["next_mask"])
        if s.target_noise > 0 and not s.discrete_only:
            eps = torch.randn(u_next.shape, generator=self.smoothing) * s.target_noise
            eps = eps.clamp(-s.target_noise_clip, s.target_noise_clip)
            if s.hover:
                eps[..., :2] = 0.0
            u_next = (u_next + eps).clamp(-1.0, 1.0)
        a_next = self.joint_action(oh_next, u_next)
        q_next = self.q_values(self.critic_targ, t["next_state"], t["next_obs"], a_next)
        q_next = q_next.min(dim=0).values
        return t["reward"].T + s.gamma * (1.0 - t["done"])[None, :] * q_next

    def actor_objective(self, t: dict[str, torch.Tensor], temperature: float):
        """(q_pi (N, B), logit regulariser): critic n sees agent n's live action μ_θn(o_n) and
        the other agents' replayed (detached) actions. The straight-through Gumbel sample
        carries the discrete head's gradient; the tanh head carries that of the controls."""
        logits, oh_live, u_live = self.run_actor(
            self.actor, t["obs"], t["mask"], temperature=temperature, generator=self.gumbel
        )
        if self.spec.invert_gradients and not self.spec.discrete_only and u_live.requires_grad:
            u_now = u_live.detach()
            u_live.register_hook(lambda g: invert_gradient(g, u_now))
        live = self.joint_action(oh_live, u_live).transpose(0, 1)  # (N, B, act_dim)
        q_pi = self.q_values(self.critic, t["state"], t["obs"], t["taken"], live, n_q=1)[0]
        valid = t["mask"].transpose(0, 1).bool()
        reg = logits.masked_fill(~valid, 0.0).pow(2).mean()
        return q_pi, reg

    # ------------------------------------------------------------------ persistence

    def state_dict(self) -> dict:
        return {
            "spec": self.spec.to_dict(),
            "actor": self.actor.state_dict(),
            "critic": self.critic.state_dict(),
            "actor_targ": self.actor_targ.state_dict(),
            "critic_targ": self.critic_targ.state_dict(),
            "opt_actor": self.opt_actor.state_dict(),
            "opt_critic": self.opt_critic.state_dict(),
            "gumbel": self.gumbel.get_state(),
            "smoothing": self.smoothing.get_state(),
            "updates": self.updates,
        }

    def load_state_dict(self, d: dict) -> None:
        for name in ("actor", "critic", "actor_targ", "critic_targ", "opt_actor", "opt_critic"):
            getattr(self, name).load_state_dict(d[name])
        for opt in (self.opt_actor, self.opt_critic):  # the spec's Adam, not the checkpoint's
            for group in opt.param_groups:
                group["fused"] = True if self.spec.fused_adam else None
        self.gumbel.set_state(d["gumbel"])
        if "smoothing" in d:
            self.smoothing.set_state(d["smoothing"])
        self.updates = int(d["updates"])


def require_cxx() -> None:
    """UsageError unless a C++ compiler is there for torch.compile's CPU backend (inductor
    builds its kernels with $CXX, else g++ or clang++)."""
    if not (os.environ.get("CXX") or shutil.which("g++") or shutil.which("clang++")):
        raise UsageError(
            "brain.compile = true: torch.compile's CPU backend needs a C++ compiler "
            "(g++ or clang++ on the PATH, or $CXX), and none was found"
        )


def invert_gradient(grad: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
    """Inverting gradients for u ∈ [−1, 1] (Hausknecht & Stone 2016): a step that raises u
    (loss gradient < 0) is scaled by (1 − u)/2, one that lowers it by (u + 1)/2, so the
    actor slows down as it nears a bound instead of being driven into it."""
    return grad * torch.where(grad < 0, (1.0 - u) * 0.5, (u + 1.0) * 0.5)


__all__ = ["HybridMADDPG", "LearnerSpec", "invert_gradient"]
