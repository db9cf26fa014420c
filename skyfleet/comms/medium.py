"""The radio between aircraft, as a model: who hears whom, how late, for the true positions.

`Medium` holds one draw of the A2A channel (`channel.A2AChannel`: Rician fading on the
free-space + η_LoS mean loss) for the aircraft's current positions and answers, for a frame
of S bytes from i to j at time t, when it arrives — or that it does not:

* beyond `a2a_range_m` there is no link (``range``); aircraft that drift apart partition the
  swarm where the geometry says;
* each attempt occupies the sender's radio for 8·S / R_ij seconds (Shannon rate at the
  sender's P_tx) and fails with the Eq. 15 outage probability against R_min; a failed attempt
  is retried after `rto_s`, at most `max_attempts` times (then ``outage``);
* a delivered frame arrives after the airtime of its attempts and the propagation delay d/c.

This is the same link model the fast path's in-memory consensus network uses
(`skyfleet.trust.chain.channel_link_fn`), so a consensus message costs the same in both.
The fading is redrawn whenever `update` brings new positions (the router does it from the
vehicles' telemetry). All randomness comes from the generator passed in; no clock is read.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from skyfleet.comms.channel import A2AChannel
from skyfleet.config import CommsConfig

SPEED_OF_LIGHT_MPS = 299_792_458.0


@dataclass
class MediumStats:
    frames: int = 0
    """Frames offered (one per destination)."""
    delivered: int = 0
    attempts: int = 0
    bytes: int = 0
    lost: dict[str, int] = field(default_factory=lambda: {"range": 0, "outage": 0})
    energy_j: dict[int, float] = field(default_factory=dict)
    """Transmit energy per sender, P_tx · airtime summed over attempts, J."""


class Medium:
    """Delivery times over the A2A channel (see the module docstring)."""

    def __init__(
        self,
        comms: CommsConfig,
        r_min_bps: float,
        rng: np.random.Generator,
        *,
        p_tx_w: float | None = None,
        rto_s: float = 2e-3,
        max_attempts: int = 8,
    ) -> None:
        self.chan = A2AChannel(comms)
        self.range_m = comms.a2a_range_m
        self.r_min_bps = r_min_bps
        self.p_tx_w = comms.p_tx_max_w if p_tx_w is None else p_tx_w
        self.rto_s, self.max_attempts = rto_s, max_attempts
        self.rng = rng
        self.stats = MediumStats()
        self.pos_enu_m = np.zeros((0, 3))
        self._rate = self._p_out = self._delay = self._dist = np.zeros((0, 0))
        self._busy: dict[int, float] = {}

    @property
    def n(self) -> int:
        return self.pos_enu_m.shape[0]

    def update(self, pos_enu_m: np.ndarray) -> None:
        """New positions (N, 3) ENU m: redraw the fading of every pair."""
        pos = np.asarray(pos_enu_m, float)
        s = self.chan.sample(pos, self.rng)
        self.pos_enu_m = pos
        self._rate = self.chan.rate_bps(s, self.p_tx_w)
        self._p_out = np.minimum(
            self.chan.outage_probability(s, self.p_tx_w, self.r_min_bps), 0.999
        )
        self._dist = s.dist_m
        self._delay = s.dist_m / SPEED_OF_LIGHT_MPS

    def reachable(self, src: int, dst: int) -> bool:
        return src != dst and bool(self._dist[src, dst] <= self.range_m)

    def transmit(self, src: int, dst: int, size_bytes: int, now_s: float) -> float | None:
        """Arrival time of a frame from `src` to `dst` sent at `now_s`, or None if lost."""
        st = self.stats
        st.frames += 1
        if not self.reachable(src, dst):
            st.lost["range"] += 1
            return None
        rate = float(self._rate[src, dst])
        p_out = float(self._p_out[src, dst])
        airtime = 8.0 * size_bytes / rate if rate > 0 else math.inf
        t = max(now_s, self._busy.get(src, -math.inf))
        delivered = False
        for _ in range(self.max_attempts):
            st.attempts += 1
            st.bytes += size_bytes
            st.energy_j[src] = st.energy_j.get(src, 0.0) + self.p_tx_w * airtime
            t += airtime
            if p_out <= 0.0 or self.rng.random() >= p_out:
                delivered = True
                break
            t += self.rto_s
        self._busy[src] = t
        if not delivered:
            st.lost["outage"] += 1
            return None
        st.delivered += 1
        return t + float(self._delay[src, dst])


__all__ = ["Medium", "MediumStats", "SPEED_OF_LIGHT_MPS"]
