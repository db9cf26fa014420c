"""`gto`: non-cooperative game-theoretic offloading (the paper's GTO baseline, after Chen et al.
2024), trust-agnostic.

Each slot is a one-shot game. The players are the aircraft with tasks homed on them; a
player's strategy is one of its available targets (0 = compute locally, 1..K = a neighbour
slot); its cost is the predicted latency and energy of its batch at that target *given where
the others send theirs*: every player's batch adds its cycles to the CPU it picks, so a
popular provider gets slower (a weighted singleton congestion game). Players best-respond in
turn, in a fixed order (row 0, 1, …), starting from "everyone computes locally", until a full
round changes nothing — a pure Nash equilibrium of the slot's game — or `max_rounds` rounds
have run. Weighted congestion games with player-specific costs need not have a pure
equilibrium, so the cap can bind; `stats()` counts how often.

Everything a player prices comes from the observation (through the env's `ObsLayout` and
`Scales`): its batch summary (count, bits, cycles, tightest deadline, longest upload), its own
backlog and f^max, and per neighbour slot the A2A rate at P^max, backlog, f^max and the CPU
frequency it allocated last slot. Which aircraft sits in a neighbour slot (needed to know who
else loads it) is matched from the observed offsets: a neighbour's position is
``(dx + x·L/R)·R`` and equals some aircraft's own observed position (Sybil identities sit at
their owner's position, so they load their owner's CPU, as in the env). The players' chosen
targets and batch cycles are what the best-response rounds exchange; the computation here is
that exchange, done for all rows at once. The constants (κ, P^max, the reward's weights and
normalisers, the failure factor) are the scenario's. Reputation is never read.

Controls are fixed: hover, P^max, full CPU (as `greedy`).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np

from skyfleet.brain.schemes.fixed import _Fixed

MATCH_TOL_M = 1.0
"""A neighbour slot is an aircraft whose observed position is within this of the slot's."""


class SlotGame(NamedTuple):
    """One slot's game: the players and what each target costs them apart from the others."""

    players: np.ndarray
    """(P,) rows with tasks this slot, in the order they best-respond."""
    provider: np.ndarray
    """(N, K+1) the aircraft behind each target (column 0: the row itself; −1: none)."""
    cycles: np.ndarray
    """(N,) each row's batch work, cycles (what it adds to the CPU it picks)."""
    t_fixed_s: np.ndarray
    """(N, K+1) upload + per-task transmission + the provider's backlog still queued, s."""
    e_fixed_j: np.ndarray
    """(N, K+1) the requester's energy: κ f² c locally, P^max × airtime when offloading, J."""
    speed_hz: np.ndarray
    """(N, K+1) the CPU frequency the batch would run at."""
    deadline_s: np.ndarray
    """(N,) the batch's tightest T^max."""
    usable: np.ndarray
    """(N, K+1) targets a player may pick."""


class GtoScheme(_Fixed):
    """Best-response dynamics to a pure Nash equilibrium of each slot's offloading game."""

    name = "gto"
    uses_chain = False

    def __init__(self, max_rounds: int = 20) -> None:
        if max_rounds < 1:
            raise ValueError("max_rounds must be at least 1")
        self.max_rounds = int(max_rounds)

    def reset(self, env: Any, seed: int) -> None:
        super().reset(env, seed)
        lay, sc = self.layout, env.scenario
        self._ix.update(
            {
                "count": lay.batch_index("count"),
                "min_deadline": lay.batch_index("min_deadline"),
                "upload": lay.batch_index("upload"),
                "x": lay.own_index("x"),
                "y": lay.own_index("y"),
                "nb_dx": lay.nbr_index("dx"),
                "nb_dy": lay.nbr_index("dy"),
                "nb_f_alloc": lay.nbr_index("f_alloc"),
            }
        )
        self.kappa = sc.tasks.kappa
        self.p_tx_w = sc.comms.p_tx_max_w
        self.w_d, self.w_e = sc.reward.w_d, sc.reward.w_e
        self.t_ref, self.e_ref = sc.reward.delay_ref_s, sc.reward.energy_ref_j
        self.fail_factor = sc.reward.fail_delay_factor
        self.slots = 0
        self.games = 0
        self.cap_hits = 0
        self.rounds_total = 0

    def stats(self) -> dict[str, Any]:
        """How the slot games went: slots, games played (slots with ≥ 2 players), games that
        hit the round cap without an equilibrium, and the mean rounds per game."""
        return {
            "max_rounds": self.max_rounds,
            "slots": self.slots,
            "games": self.games,
            "cap_hits": self.cap_hits,
            "cap_hit_share": self.cap_hits / self.games if self.games else 0.0,
            "rounds_mean": self.rounds_total / self.games if self.games else 0.0,
        }

    # ------------------------------------------------------------------ the slot's game

    def _providers(self, obs: np.ndarray, mask: np.ndarray) -> np.ndarray:
        """(N, K+1) the aircraft behind each target (column 0: the row itself; −1: none)."""
        ix, s = self._ix, self.scales
        n = obs.shape[0]
        own = np.column_stack([obs[:, ix["x"]], obs[:, ix["y"]]]).astype(np.float64) * s.length_m
        base = own / s.range_m  # (N, 2) own position over the range, as the offsets use it
        nb = np.stack(
            [
                (obs[:, ix["nb_dx"]] + base[:, :1]) * s.range_m,
                (obs[:, ix["nb_dy"]] + base[:, 1:]) * s.range_m,
            ],
            axis=-1,
        )  # (N, K, 2)
        d = np.linalg.norm(nb[:, :, None, :] - own[None, None, :, :], axis=-1)  # (N, K, N)
        who = np.argmin(d, axis=2)
        ok = (np.take_along_axis(d, who[..., None], axis=2)[..., 0] <= MATCH_TOL_M) & (
            mask[:, 1:] == 1
        )
        prov = np.full((n, mask.shape[1]), -1, dtype=np.int64)
        prov[:, 0] = np.arange(n)
        prov[:, 1:] = np.where(ok, who, -1)
        return prov

    def game(self, obs: np.ndarray, mask: np.ndarray) -> SlotGame:
        """The slot's game as the observation prices it (see `SlotGame`)."""
        ix, s = self._ix, self.scales
        n = obs.shape[0]
        prov = self._providers(obs, mask)
        obs = obs.astype(np.float64)
        count = obs[:, ix["count"]] * s.count
        bits = obs[:, ix["bits"]] * s.bits
        cycles = obs[:, ix["cycles"]] * s.cycles
        deadline = obs[:, ix["min_deadline"]] * s.time_s
        upload = obs[:, ix["upload"]] * s.time_s
        own_backlog = np.maximum(obs[:, ix["backlog"]] * s.time_s, 0.0)
        own_cpu = obs[:, ix["cpu"]] * s.cpu_hz
        rate = obs[:, ix["nb_rate"]] * s.rate_bps
        nb_backlog = np.maximum(obs[:, ix["nb_backlog"]] * s.time_s, 0.0)
        nb_cpu = obs[:, ix["nb_cpu"]] * s.cpu_hz
        nb_f = obs[:, ix["nb_f_alloc"]] * s.cpu_hz
        nb_speed = np.where(nb_f > 0.0, nb_f, nb_cpu)  # the provider's CPU as it last ran
        per_task_bits = bits / np.maximum(count, 1.0)
        with np.errstate(divide="ignore", invalid="ignore"):
            tx = np.where(rate > 0.0, per_task_bits[:, None] / rate, np.inf)
        wait = np.column_stack([own_backlog, np.maximum(nb_backlog - tx, 0.0)])
        t_fixed = upload[:, None] + np.column_stack([np.zeros(n), tx]) + wait
        speed = np.column_stack([own_cpu, nb_speed])
        e_fixed = np.column_stack(
            [self.kappa * own_cpu**2 * cycles, self.p_tx_w * tx * np.maximum(count, 1.0)[:, None]]
        )
        usable = (prov >= 0) & (mask == 1) & np.isfinite(t_fixed) & (speed > 0.0)
        players = np.flatnonzero((count > 0.5) & (cycles > 0.0))
        return SlotGame(players, prov, cycles, t_fixed, e_fixed, speed, deadline, usable)

    def cost(self, g: SlotGame, i: int, load: np.ndarray) -> np.ndarray:
        """Player i's cost at each of its targets (K+1,) with `load` (N,) the cycles the
        others put on each CPU: the reward's w_D·T/T_ref + w_E·E/E_ref, a batch predicted to
        miss its tightest deadline priced as a failure (at least fail_delay_factor × T^max, so
        the cost still grows with load); inf where the target is not available."""
        p = g.provider[i]
        others = np.where(p >= 0, load[np.maximum(p, 0)], 0.0)
        with np.errstate(divide="ignore", invalid="ignore"):
            t = g.t_fixed_s[i] + (others + g.cycles[i]) / g.speed_hz[i]
        dl = g.deadline_s[i]
        t = np.where(t > dl, np.maximum(t, self.fail_factor * dl), t)
        c = self.w_d * t / self.t_ref + self.w_e * g.e_fixed_j[i] / self.e_ref
        return np.where(g.usable[i], c, np.inf)

    @staticmethod
    def load_of(g: SlotGame, choice: np.ndarray) -> np.ndarray:
        """(N,) cycles the players put on each aircraft's CPU under `choice`."""
        load = np.zeros(g.provider.shape[0])
        p = g.players
        np.add.at(load, g.provider[p, choice[p]], g.cycles[p])
        return load

    def act(self, obs, mask):
        self.slots += 1
        g = self.game(obs, mask)
        choice = np.zeros(obs.shape[0], dtype=np.int64)  # everyone starts at "compute locally"
        if g.players.size == 0:
            return choice, self._hover
        load = self.load_of(g, choice)
        rounds, stable = 0, False
        while rounds < self.max_rounds and not stable:
            rounds += 1
            stable = True
            for i in g.players:
                load[g.provider[i, choice[i]]] -= g.cycles[i]
                cost = self.cost(g, i, load)
                best = int(np.argmin(cost))
                if cost[best] < cost[choice[i]] - 1e-12 * abs(cost[choice[i]]):
                    choice[i] = best
                    stable = False
                load[g.provider[i, choice[i]]] += g.cycles[i]
        if g.players.size >= 2:
            self.games += 1
            self.rounds_total += rounds
            if not stable:
                self.cap_hits += 1
        return choice, self._hover
