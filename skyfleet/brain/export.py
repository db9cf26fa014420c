"""Torch-free actor runtime: the trained dual-head actor as plain numpy arrays in one `.npz`.

This module imports numpy only (a test checks it), so the same file runs on an aircraft's
companion computer. `load_actor(path)` returns a `NumpyActor`:

    actor = load_actor("actor.npz")
    target, control = actor(obs)            # one observation (obs_dim,) float32, agent 0
    target, control = actor(obs, mask, agent=3)

`target` is the offload slot (0 = compute locally, 1..K = neighbour slots); `control` is
[v_x m/s, v_y m/s, P_tx W, f_alloc Hz]. The CPU bounds come from the observation itself
(own `cpu_max` feature), so the decoding is right on any aircraft.

File layout: arrays named like the torch state dict (`encoder.layers.0.weight` (n_nets, in,
out), `disc_head.bias` (n_nets, 1, out), …) and `meta`, a JSON string with the shapes, flags
and control-decoding constants.
"""

from __future__ import annotations

import io
import json
from dataclasses import asdict
from pathlib import Path

import numpy as np

from skyfleet.lacnet.controls import ControlDecoding, decode_controls

FORMAT = "skyfleet-actor/1"
NEG_INF = -1.0e9


class NumpyActor:
    """The deterministic dual-head actor μ(o): argmax of the masked target logits, then the
    continuous head conditioned on that one-hot."""

    def __init__(self, arrays: dict[str, np.ndarray], meta: dict) -> None:
        if meta.get("format") != FORMAT:
            raise ValueError(f"not a skyfleet actor file (format {meta.get('format')!r})")
        self.meta = meta
        self.arrays = arrays
        self.n_agents = int(meta["n_agents"])
        self.obs_dim = int(meta["obs_dim"])
        self.n_targets = int(meta["n_targets"])
        self.n_controls = int(meta["n_controls"])
        self.shared = bool(meta["share_actor"])
        self.agent_id = not self.shared or bool(meta.get("agent_id", True))
        """Its output depends on which agent acts (N actors, or a one-hot id input)."""
        self.discrete_only = bool(meta["discrete_only"])
        self.hover = bool(meta.get("hover", False))
        self.zero_features = np.asarray(meta["zero_features"], dtype=np.int64)
        self.decoding = ControlDecoding(**meta["decoding"])
        self.encoder = _layers(arrays, "encoder.layers")
        si = meta.get("slot_index")
        self.slot_index = None if si is None else np.asarray(si, dtype=np.int64)
        if self.slot_index is None:
            self.disc = [(arrays["disc_head.weight"], arrays["disc_head.bias"])]
        else:  # per-slot scorer on [h, slot features]
            self.disc = _layers(arrays, "disc_head.layers")
        self.cont = [] if self.discrete_only else _layers(arrays, "cont_head.layers")

    # ---------------------------------------------------------------- batched forward

    def forward(self, obs: np.ndarray, mask: np.ndarray, agents: np.ndarray):
        """obs (B, obs_dim), mask (B, K+1), agents (B,) → logits (B, K+1), u (B, 4)."""
        x = np.asarray(obs, np.float32).copy()
        if self.zero_features.size:
            x[:, self.zero_features] = 0.0
        if self.shared:
            if self.agent_id:
                x = np.concatenate([x, np.eye(self.n_agents, dtype=np.float32)[agents]], axis=1)
            pick = np.zeros_like(agents)
        else:
            pick = agents
        h = x[:, None, :]  # (B, 1, in): each row meets its own agent's weights
        for w, b in self.encoder:
            h = np.maximum(np.matmul(h, w[pick]) + b[pick], 0.0)
        if self.slot_index is None:
            w, b = self.disc[0]
            logits = (np.matmul(h, w[pick]) + b[pick])[:, 0]
        else:
            padded = np.concatenate([x[:, : self.obs_dim], np.zeros((len(x), 1), np.float32)], 1)
            table = padded[:, self.slot_index]  # (B, K+1, F)
            k1 = table.shape[1]
            z = np.concatenate([np.repeat(h, k1, axis=1), table], axis=-1)  # (B, K+1, H+F)
            for i, (w, b) in enumerate(self.disc):
                z = np.matmul(z, w[pick]) + b[pick]
                if i < len(self.disc) - 1:
                    z = np.maximum(z, 0.0)
            logits = z[..., 0]
        logits = np.where(np.asarray(mask) == 0, np.float32(NEG_INF), logits)
        target = np.argmax(logits, axis=1)
        if self.discrete_only:
            u = np.zeros((len(x), self.n_controls), np.float32)
            u[:, 2:] = 1.0
            return logits, u
        onehot = np.eye(self.n_targets, dtype=np.float32)[target][:, None, :]
        z = np.concatenate([h, onehot], axis=-1)
        for i, (w, b) in enumerate(self.cont):
            z = np.matmul(z, w[pick]) + b[pick]
            if i < len(self.cont) - 1:
                z = np.maximum(z, 0.0)
        u = np.tanh(z[:, 0])
        if self.hover:
            u[:, :2] = 0.0
        return logits, u

    @property
    def fleet_size(self) -> int | None:
        """The N it must run with (None: any N — a shared actor without agent ids)."""
        return self.n_agents if self.agent_id else None

    def act_batch(self, obs: np.ndarray, mask: np.ndarray | None = None, agents=None):
        """obs (B, obs_dim) → target (B,), control (B, 4) physical."""
        obs = np.asarray(obs, np.float32)
        if obs.ndim != 2 or obs.shape[1] != self.obs_dim:
            raise ValueError(f"observation shape {obs.shape}: expected (B, {self.obs_dim})")
        b = obs.shape[0]
        if mask is None:
            mask = np.ones((b, self.n_targets), np.int8)
        agents = np.arange(b) if agents is None else np.asarray(agents, np.int64)
        agents = np.broadcast_to(agents, (b,)).astype(np.int64)
        if self.agent_id and (agents.min() < 0 or agents.max() >= self.n_agents):
            raise ValueError(f"agent ids must be in 0..{self.n_agents - 1}")
        logits, u = self.forward(obs, mask, agents)
        return np.argmax(logits, axis=1), decode_controls(u, obs, self.decoding)

    def __call__(self, obs: np.ndarray, mask: np.ndarray | None = None, agent: int = 0):
        """One observation (obs_dim,) → (target int, control (4,))."""
        obs = np.asarray(obs, np.float32).reshape(1, -1)
        m = None if mask is None else np.asarray(mask).reshape(1, -1)
        target, control = self.act_batch(obs, m, np.array([agent]))
        return int(target[0]), control[0]


def _layers(arrays: dict[str, np.ndarray], prefix: str) -> list[tuple[np.ndarray, np.ndarray]]:
    out = []
    i = 0
    while f"{prefix}.{i}.weight" in arrays:
        out.append((arrays[f"{prefix}.{i}.weight"], arrays[f"{prefix}.{i}.bias"]))
        i += 1
    return out


def actor_bytes(arrays: dict[str, np.ndarray], meta: dict) -> bytes:
    """Arrays + meta (JSON) as the bytes of an actor file (.npz, uncompressed, no pickles)."""
    meta = dict(meta, format=FORMAT)
    if isinstance(meta.get("decoding"), ControlDecoding):
        meta["decoding"] = asdict(meta["decoding"])
    payload = {k: np.asarray(v, np.float32) for k, v in arrays.items()}
    buf = io.BytesIO()
    np.savez(buf, meta=np.array(json.dumps(meta)), **payload)
    return buf.getvalue()


def save_actor(path: str | Path, arrays: dict[str, np.ndarray], meta: dict) -> Path:
    """Write arrays + meta (JSON) to `path` (`actor_bytes`)."""
    path = Path(path)
    path.write_bytes(actor_bytes(arrays, meta))
    return path


def load_actor(path: str | Path) -> NumpyActor:
    """Load an actor written by `skyfleet export` (numpy only)."""
    with np.load(Path(path), allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files if k != "meta"}
        meta = json.loads(str(z["meta"]))
    return NumpyActor(arrays, meta)


__all__ = [
    "FORMAT",
    "ControlDecoding",
    "NumpyActor",
    "actor_bytes",
    "decode_controls",
    "load_actor",
    "save_actor",
]
