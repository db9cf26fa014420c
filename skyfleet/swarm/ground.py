"""The ground devices of the SIL swarm: each slot they release tasks and upload them to aircraft.

The same model as the fast path's slot (`skyfleet.lacnet.env`): device m emits Poisson(λ_m)
tasks per slot (`lacnet.tasks.TaskGenerators`); a device attaches to the aircraft with the
best mean A2G gain (Eq. 3 path loss: a long-term association, as in cellular attach), and the
upload takes D_k / R at the slot's instantaneous A2G rate on that link (Eqs. 2–8, device power
P_m). `GroundDevices.slot` gives every task of a slot with its home aircraft and the time its
upload completes; the swarm's gateway sends it then, as a signed SKY_TASK over the medium.
Positions are the aircraft's true positions (from telemetry). Sans-IO: no socket, no clock.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from skyfleet.comms import channel
from skyfleet.config import Scenario
from skyfleet.lacnet.tasks import TaskGenerators
from skyfleet.swarm.offload import Task

GROUND_NODE = 253
"""Node id of the ground gateway (MAVLink system 254)."""


@dataclass(frozen=True)
class Upload:
    task: Task
    device: int
    arrive_s: float
    """When the upload is complete at the home aircraft (task.requester), s."""


class GroundDevices:
    """The scenario's ground devices (positions, rates) and their per-slot uploads."""

    def __init__(
        self,
        scenario: Scenario,
        dev_pos_enu_m: np.ndarray,
        dev_rate: np.ndarray,
        rng_task: np.random.Generator,
        rng_chan: np.random.Generator,
    ) -> None:
        self.sc = scenario
        self.dev_pos = np.asarray(dev_pos_enu_m, float)
        self.gen = TaskGenerators(scenario.tasks, dev_rate, rng_task)
        self.a2g = channel.A2GChannel(scenario.comms)
        self.noise_w = channel.noise_power_w(
            scenario.comms.noise_dbm_per_hz, scenario.comms.bandwidth_hz
        )
        self.rng_chan = rng_chan
        self._next_id: dict[int, int] = {}

    def slot(self, k: int, pos_enu_m: np.ndarray) -> list[Upload]:
        """Slot k's tasks, uploaded to the aircraft at `pos_enu_m` (N, 3) ENU m."""
        sc = self.sc
        t0 = k * sc.sim.slot_s
        batch = self.gen.emit()
        if len(batch) == 0:
            return []
        seen = np.bincount(batch.device, minlength=sc.tasks.n_devices) > 0
        active = np.flatnonzero(seen)
        col = (np.cumsum(seen) - 1)[batch.device]
        pos = np.asarray(pos_enu_m, float)
        assoc = np.argmax(self.a2g.mean_gain_lin(pos, self.dev_pos[active]), axis=0)
        link = self.a2g.sample_pairs(pos[assoc], self.dev_pos[active], self.rng_chan)
        up_rate = channel.shannon_rate_bps(
            sc.comms.bandwidth_hz, sc.comms.p_device_w, link.gain_lin[col], self.noise_w
        )
        home = assoc[col]
        upload_s = batch.data_bits / up_rate
        out = []
        for j in range(len(batch)):
            h = int(home[j])
            tid = self._next_id.get(h, 0)
            self._next_id[h] = tid + 1
            task = Task(
                task=tid,
                requester=h,
                data_bits=float(batch.data_bits[j]),
                cycles=float(batch.cycles[j]),
                slot_start_s=t0,
                deadline_s=t0 + float(batch.deadline_s[j]),
            )
            out.append(Upload(task, int(batch.device[j]), t0 + float(upload_s[j])))
        return out


__all__ = ["GROUND_NODE", "GroundDevices", "Upload"]
