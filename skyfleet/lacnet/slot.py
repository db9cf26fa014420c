"""The phases of one LACNet slot for E episodes at once, each a function of typed inputs to a
typed output: the one implementation that the single env (`LacnetEnv`, E = 1) and the batched
env (`VecLacnetEnv`, E > 1) both run.

This module owns the mechanics between two observations; the envs own the state that carries
over (queues, allocations, the fleet, the chain) and call the phases in order:

    decide → offload → flood → serve → settle → record → forge → fly → energy → reward
           → count (metrics) → chain_tick, then draw_links + arrive + neighbours for the next
           slot's observation.

Shapes: per aircraft (E, N, …) arrays, or their flat (E·N, …) rows (row = env·N + aircraft);
the slot's tasks (T,) flat over all envs, env-major, each env's in the single env's order, with
their env and row; per job (J,), the tasks that reach a CPU and then each env's DoS fakes. The
few sequential recursions run on the whole batch: the FIFO CPUs of all envs are one walk
(`schedule_fifo`'s, inside `loops.serve`) over E·(N+1) CPUs (envs share no CPU, so one walk
serves them all in each env's own order), the fleets one `KinematicFleet` step, the ratings one
`lacnet.ratings` walk. A phase's arithmetic over the flat arrays is a loop of `lacnet.loops`
where numpy would spend more on its calls than on the numbers.
The random draws come from `lacnet.draws.SlotDraws`: in exact mode each env's from its own
streams, so env e of a batch is the single env of the same seed, bit for bit.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from skyfleet.comms import channel
from skyfleet.config import (
    AdversaryConfig,
    CommsConfig,
    FlightConfig,
    RewardConfig,
    Scenario,
    TaskConfig,
)
from skyfleet.flight.guidance import velocity_command
from skyfleet.flight.kinematics import KinematicFleet
from skyfleet.flight.propulsion import propulsion_power_w
from skyfleet.lacnet import loops
from skyfleet.lacnet.adversaries import BYZANTINE, HONEST, SELFISH, Adversaries
from skyfleet.lacnet.chain import ChainModel, ChainTick, Offloads, Outcomes
from skyfleet.lacnet.draws import SlotDraws
from skyfleet.lacnet.metrics import BatchMetrics, SoFar
from skyfleet.lacnet.observe import (
    NeighbourTable,
    ObsLayout,
    Scales,
    batch_summary,
    fleet_table,
    nearest,
    observe,
)
from skyfleet.lacnet.offloading import (
    Schedule,
)
from skyfleet.lacnet.tasks import TaskBatch

DECLINE_NOTICE_S = 1.0e-3
"""Time for a provider's decline to reach the requester, s."""


# ---------------------------------------------------------------------- the batch's frame


class Frame:
    """Index arrays of E episodes of N aircraft, K slots and I identities each: the unordered
    aircraft pairs (P of them; column 0 of the (E, P+1) per-pair arrays is the diagonal) and
    the flat offsets that gather (E, N, …) arrays in one step."""

    def __init__(self, a2a: channel.A2AChannel, identity_owner: np.ndarray, n: int, k: int) -> None:
        self.e, self.n_id = e, n_id = identity_owner.shape
        self.n, self.k = n, k
        self.identity_owner = identity_owner
        """(E, I) the aircraft behind each identity."""
        self.iu, self.ju, pair = a2a.upper(n)
        self.pair = pair.copy()
        """(N, N) 1 + the index of the unordered pair (i, j); 0 on the diagonal."""
        pairs = 1 + self.iu.size
        self.rows = e * n
        self.row_ar = np.arange(e * n)
        self.row_env = self.row_ar // n
        """Each of the E·N (env, aircraft) rows' index and env."""
        self.off_id = np.arange(e)[:, None, None] * n_id
        self.off_n = np.arange(e)[:, None, None] * n
        self.off_pair = np.arange(e)[:, None, None] * pairs
        self.off_row = (np.arange(n) * n)[None, :, None]
        self.id_pair = (
            np.arange(e)[:, None, None] * pairs
            + self.pair[np.arange(n)[:, None], identity_owner[:, None, :]]
        )
        """(E, N, I) flat index into the (E, P+1) pair arrays of each (aircraft, identity)."""


class Roles(NamedTuple):
    """The adversaries of E episodes (`Adversaries` of each), stacked."""

    role: np.ndarray
    """(E, N)"""
    malicious: np.ndarray
    """(E, N) Byzantine or selfish."""
    byzantine: np.ndarray
    """(E, B) the Byzantine aircraft of each env (every env has B)."""
    admission: np.ndarray
    """(E·(N+1),) the CPUs that decline the offloads they cannot finish in time: the honest
    aircraft (the virtual CPU N of each env does not)."""
    first: Adversaries
    """The first env's (the attack schedule is every env's)."""


def roles(advs: list[Adversaries]) -> Roles:
    role = np.stack([a.role for a in advs])
    e = role.shape[0]
    admission = np.concatenate([role == HONEST, np.zeros((e, 1), dtype=bool)], axis=1)
    byz = np.stack([np.flatnonzero(a.role == BYZANTINE) for a in advs])
    return Roles(role, role != HONEST, byz, admission.ravel(), advs[0])


# ---------------------------------------------------------------------- start of a slot


class Links(NamedTuple):
    """The slot's A2A channel of every env, per unordered pair."""

    pair_sq_m2: np.ndarray
    """(E, P) squared distances (the fleet's separation guard reads them)."""
    gain_pad: np.ndarray
    """(E, P+1) instantaneous power gain, column 0 the diagonal's zero."""
    mean_pad: np.ndarray
    """(E, P+1) mean power gain (Eq. 15's γ̄ prices the chain's messages)."""
    dist_pad: np.ndarray
    """(E, P+1) distances cut at the A2A range (inf beyond it), column 0 inf: gathered per
    identity, an aircraft's own identities and those out of range are no neighbours."""

    def sample(self, i: int, pair: np.ndarray) -> channel.A2ASample:
        """Env i's links as (N, N) matrices (`A2AChannel.sample`'s form)."""
        dist = np.concatenate([[0.0], np.sqrt(self.pair_sq_m2[i])])
        return channel.A2ASample(
            np.take(self.gain_pad[i], pair), np.take(self.mean_pad[i], pair), np.take(dist, pair)
        )


def draw_links(
    a2a: channel.A2AChannel, pos_enu_m: np.ndarray, range_m: float, draws: SlotDraws
) -> Links:
    """`A2AChannel.sample` of every env's pairs at the fleets' positions (E, N, 3)."""
    e, n = pos_enu_m.shape[:2]
    sq, (gain, mean, dist) = a2a.pair_links(pos_enu_m, *draws.a2a(e, n * (n - 1) // 2), range_m)
    return Links(sq, gain, mean, dist)


class Arrivals(NamedTuple):
    """The tasks released at the start of the slot (T,) and the aircraft each sits on."""

    tasks: TaskBatch
    """`device`: the ground device (of its env)."""
    env: np.ndarray
    home: np.ndarray
    """Aircraft (of its env) the task's device attaches to."""
    row: np.ndarray
    """env·N + home."""
    cycles: np.ndarray
    upload_s: np.ndarray
    """Upload time from the device at the slot's A2G rate."""
    per_env: np.ndarray
    """(E,) tasks per env."""


class Association:
    """The aircraft each ground device attaches to, (E, M), kept per env until its fleet
    moves (the argmax of the mean A2G gain is a function of the positions)."""

    def __init__(self, pos_enu_m: np.ndarray, m: int) -> None:
        e = pos_enu_m.shape[0]
        self.assoc = np.zeros((e, m), dtype=np.int64)
        self.ok = np.zeros((e, m), dtype=bool)
        self.pos = np.full_like(pos_enu_m, np.nan)  # never equal: the first slot computes

    def of(
        self, a2g: channel.A2GChannel, pos: np.ndarray, dev_flat: np.ndarray, active: np.ndarray
    ) -> np.ndarray:
        """The aircraft of each active device (env·M + device, (A,))."""
        m = self.assoc.shape[1]
        miss = loops.stale(pos, self.pos, self.ok, active)
        if miss.size:
            mean_g = a2g.mean_gain_fleets(
                np.take(pos, miss // m, axis=0), np.take(dev_flat, miss, axis=0)
            )
            self.assoc.ravel()[miss] = np.argmax(mean_g, axis=1)
            self.ok.ravel()[miss] = True
        return self.assoc.ravel()[active]


def arrive(
    assoc: Association,
    a2g: channel.A2GChannel,
    pos_enu_m: np.ndarray,
    dev_pos_enu_m: np.ndarray,
    dev_rate: np.ndarray,
    cfg: TaskConfig,
    comms: CommsConfig,
    noise_w: float,
    draws: SlotDraws,
) -> Arrivals:
    """Each device emits Poisson(λ_m) tasks (`tasks.TaskGenerators.emit`); tasks land on the
    aircraft with the best A2G link on average (Eq. 3 path loss: a device associates on its
    long-term link, as in cellular attach); the upload itself runs at the slot's instantaneous
    rate on that link. Only the links of devices that emitted a task this slot are drawn."""
    e, n = pos_enu_m.shape[:2]
    m = cfg.n_devices
    counts = draws.poisson(draws.task, dev_rate)
    device, t_env, col, active, act_env, per_env, act_per_env = loops.task_index(counts)
    bits, dens, dl = draws.tasks(draws.task, per_env, cfg)
    dev_flat = dev_pos_enu_m.reshape(e * m, 3)
    dev_a = dev_flat.take(active, axis=0)  # (take: rows faster than fancy indexing)
    home_a = assoc.of(a2g, pos_enu_m, dev_flat, active)
    uav_a = pos_enu_m.reshape(e * n, 3).take(act_env * n + home_a, axis=0)
    dist, elev = a2g.pair_geometry(uav_a, dev_a)
    link = a2g.sample_from_draws(dist, elev, *draws.a2g(act_per_env))
    home, row, gain = loops.task_links(col, home_a, link.gain_lin, t_env, n)
    up_rate = channel.shannon_rate_bps(comms.bandwidth_hz, comms.p_device_w, gain, noise_w)
    return Arrivals(
        TaskBatch(device, bits, dens, dl), t_env, home, row, bits * dens, bits / up_rate, per_env
    )


def neighbours(fr: Frame, links: Links, admits_sybils: bool) -> np.ndarray:
    """(E, N, K) identities in each aircraft's neighbour slots, nearest first (−1: empty): an
    identity is a neighbour when admitted (forged ones only where `admits_sybils`), not the
    observer's own and its aircraft within the A2A range; ties keep identity order."""
    dmat = links.dist_pad.ravel()[fr.id_pair]  # (E, N, I) distance to each identity's aircraft
    if not admits_sybils:
        dmat[:, :, fr.n :] = np.inf
    return nearest(dmat, fr.k)


class View(NamedTuple):
    """What the agents see at the start of a slot, and the draws it rests on."""

    links: Links
    arrivals: Arrivals
    nbr: np.ndarray
    """(E, N, K) identities in the neighbour slots (−1: empty)."""
    table: NeighbourTable
    """E·N rows."""
    obs: np.ndarray
    """(E·N, obs_dim) float32."""
    mask: np.ndarray
    """(E·N, K+1) int8."""


def look(
    fr: Frame,
    sc: Scenario,
    a2a: channel.A2AChannel,
    a2g: channel.A2GChannel,
    assoc: Association,
    layout: ObsLayout,
    scales: Scales,
    pos_enu_m: np.ndarray,
    vel_enu_mps: np.ndarray,
    dev_pos_enu_m: np.ndarray,
    dev_rate: np.ndarray,
    cpu_max_hz: np.ndarray,
    backlog_s: np.ndarray,
    f_alloc_hz: np.ndarray,
    reputation: np.ndarray | None,
    admits_sybils: bool,
    noise_w: float,
    draws: SlotDraws,
) -> View:
    """Draw the slot's channels and tasks at the fleets' positions (E, N, 3), choose the
    neighbours and observe (`observe.observe` of the fleets' `NeighbourTable`); per aircraft
    arrays (E, N, …) or their rows, `reputation` (E, I) (None: not observed)."""
    comms = sc.comms
    links = draw_links(a2a, pos_enu_m, comms.a2a_range_m, draws)
    arr = arrive(assoc, a2g, pos_enu_m, dev_pos_enu_m, dev_rate, sc.tasks, comms, noise_w, draws)
    nbr = neighbours(fr, links, admits_sybils)
    rate_pad = channel.shannon_rate_bps(
        comms.bandwidth_hz, comms.p_tx_max_w, links.gain_pad, noise_w
    )
    b = arr.tasks
    summary = batch_summary(
        arr.row, b.data_bits, arr.cycles, b.deadline_s, arr.upload_s, fr.rows,
        sc.tasks.deadline_max_s,
    )  # fmt: skip
    table = fleet_table(
        nbr, fr.identity_owner, fr.pair, pos_enu_m, vel_enu_mps, cpu_max_hz, backlog_s,
        f_alloc_hz, reputation, rate_pad, summary,
    )  # fmt: skip
    obs, mask = observe(layout, scales, table)
    return View(links, arr, nbr, table, obs, mask)


# ---------------------------------------------------------------------- the step


def control_bounds(
    sc: Scenario, cpu_min_hz: np.ndarray, cpu_max_hz: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The one definition of the continuous action's bounds, (…, N, 4) each (read-only):
    [v_x, v_y] within ±v_max (`flight.trajectory = "orbit"`: orbit speed within ±v_max,
    radius in [0, orbit_radius_max_m]), P_tx in [P_min, P_max], f_alloc in [f_min, f^max]
    per aircraft (`cpu_*_hz` (…, N))."""
    c, f = sc.comms, sc.flight
    v = f.v_max_mps
    y_lo, y_hi = (0.0, f.orbit_radius_max_m) if f.trajectory == "orbit" else (-v, v)
    one = np.ones_like(cpu_max_hz)
    low = np.stack([-v * one, y_lo * one, c.p_tx_min_w * one, cpu_min_hz], axis=-1)
    high = np.stack([v * one, y_hi * one, c.p_tx_max_w * one, cpu_max_hz], axis=-1)
    low.flags.writeable = high.flags.writeable = False
    return low, high


class Decision(NamedTuple):
    """The agents' hybrid actions, clipped to their bounds and decoded, per row (E·N,)."""

    v_xy_mps: np.ndarray
    """(E·N, 2) horizontal action: the velocity command, or an orbit's speed and radius
    (`flight.trajectory`; `fly` turns it into the command)."""
    p_tx_w: np.ndarray
    f_alloc_hz: np.ndarray
    provider_id: np.ndarray
    """Identity chosen for the aircraft's batch (its own for local computing)."""
    provider: np.ndarray
    """Aircraft (of its env) behind `provider_id`."""
    n_invalid: np.ndarray
    """(E,) targets that were masked or out of range (computed locally instead)."""
    target: np.ndarray
    """The slot that runs each batch, 0..K (0 for a masked or out-of-range target)."""


def decide(
    target: np.ndarray,
    control: np.ndarray,
    ctrl_low: np.ndarray,
    ctrl_high: np.ndarray,
    mask: np.ndarray,
    nbr: np.ndarray,
    identity_owner: np.ndarray,
    own_id: np.ndarray | None = None,
) -> Decision:
    """target: (E, N) slot 0..K (0 = local); control: (E, N, 4) [v_x, v_y, P_tx, f_alloc];
    mask (E, N, K+1), nbr (E, N, K), identity_owner (E, I) (one env: the leading axis may be
    left out). A non-finite control is 0 before clipping; a masked or out-of-range slot
    computes locally. `own_id`: each row's own identity (default: row i is identity i)."""
    owner = np.asarray(identity_owner)
    e = 1 if owner.ndim == 1 else owner.shape[0]
    owner = owner.reshape(e, -1)
    k = nbr.shape[-1]
    target = np.asarray(target, dtype=np.int64).reshape(e, -1)
    n = target.shape[1]
    control = np.asarray(control, dtype=np.float64).reshape(e, n, 4)
    own = np.arange(n)[None] if own_id is None else np.asarray(own_id).reshape(e, n)
    v_xy, p_tx, f_alloc = np.empty((e * n, 2)), np.empty(e * n), np.empty(e * n)
    slot_idx = np.empty(e * n, dtype=np.int64)
    chosen = np.empty(e * n, dtype=np.int64)
    provider = np.empty(e * n, dtype=np.int64)
    n_invalid = np.empty(e, dtype=np.int64)
    loops.decide(
        target, control, ctrl_low.reshape(-1, n, 4), ctrl_high.reshape(-1, n, 4), mask.ravel(),
        nbr.ravel(), k, owner.ravel(), owner.shape[1], own, v_xy, p_tx, f_alloc, slot_idx,
        chosen, provider, n_invalid,
    )  # fmt: skip
    return Decision(v_xy, p_tx, f_alloc, chosen, provider, n_invalid, slot_idx)


class Offload(NamedTuple):
    """Each task (T,) on its way to the provider its home aircraft chose."""

    provider_id: np.ndarray
    provider: np.ndarray
    """Aircraft of the task's env."""
    provider_row: np.ndarray
    """env·N + provider."""
    offloaded: np.ndarray
    """The provider is another aircraft."""
    tx_rate_bps: np.ndarray
    tx_s: np.ndarray
    e_tx_j: np.ndarray
    t_bc_s: np.ndarray
    """Chain overhead in time (closed form, per offloaded task)."""
    e_bc_j: np.ndarray
    dropped: np.ndarray
    tampered: np.ndarray
    cpu_fraction: np.ndarray
    """Share of the committed frequency the provider spends."""
    queued: np.ndarray
    """The task reaches a CPU (not dropped, not tampered)."""
    arrival_s: np.ndarray
    deadline_abs_s: np.ndarray
    """Release + T^max, less the chain overhead."""


def offload(
    fr: Frame,
    arr: Arrivals,
    dec: Decision,
    links: Links,
    t0_s: float,
    comms: CommsConfig,
    noise_w: float,
    chain: ChainModel,
    rl: Roles,
    acfg: AdversaryConfig,
    slot: int,
    draws: SlotDraws,
) -> Offload:
    """Send every task over the A2A link at its home's power; providers behave (Byzantine ones
    drop or tamper, selfish ones free-ride while attacking: `Adversaries.provider_behaviour`)."""
    te, home = arr.env, arr.home
    n_t = home.size
    p_tx, prov_id, prov, prow, off, pair, gain = loops.offload_links(
        te, home, arr.row, dec.p_tx_w, dec.provider_id, dec.provider, fr.pair, links.gain_pad,
        fr.n,
    )  # fmt: skip
    tx_rate = channel.shannon_rate_bps(comms.bandwidth_hz, p_tx, gain, noise_w)
    t_bc = np.zeros(n_t)
    e_bc = np.zeros(n_t)
    if chain.enabled and np.count_nonzero(off):
        p_off = p_tx[off]
        snr = p_off * links.mean_pad[te[off], pair[off]] / noise_w
        t_bc[off], e_bc[off] = chain.task_overhead(snr, p_off, tx_rate[off])
    u = draws.random(draws.beh, arr.per_env)
    tx_s, e_tx, dropped, tampered, cpu_frac, queued, arrival, deadline_abs = loops.offload_fate(
        off, rl.role.ravel()[prow], u, p_tx, tx_rate, arr.tasks.data_bits, arr.upload_s,
        arr.tasks.deadline_s, t_bc, rl.first.attacking(slot), BYZANTINE, SELFISH, acfg.p_drop,
        acfg.p_tamper, acfg.selfish_cpu_fraction, t0_s,
    )  # fmt: skip
    return Offload(
        provider_id=prov_id,
        provider=prov,
        provider_row=prow,
        offloaded=off,
        tx_rate_bps=tx_rate,
        tx_s=tx_s,
        e_tx_j=e_tx,
        t_bc_s=t_bc,
        e_bc_j=e_bc,
        dropped=dropped,
        tampered=tampered,
        cpu_fraction=cpu_frac,
        queued=queued,
        arrival_s=arrival,
        deadline_abs_s=deadline_abs,
    )


class Flood(NamedTuple):
    """DoS fake requests (F,): the env and aircraft each lands on, its work and T^max."""

    env: np.ndarray
    provider: np.ndarray
    cycles: np.ndarray
    deadline_s: np.ndarray


def flood(
    fr: Frame,
    rl: Roles,
    slot: int,
    acfg: AdversaryConfig,
    nbr: np.ndarray,
    rep: np.ndarray,
    cfg: TaskConfig,
    draws: SlotDraws,
) -> Flood:
    """Fake requests flooded by each attacking Byzantine aircraft (Poisson counts) at its
    highest-reputation neighbour (`rep` (E, I)); the fake tasks drawn as real ones."""
    e = fr.e
    byz = rl.byzantine
    nb = byz.shape[1]
    empty = Flood(*(np.zeros(0, dtype=np.int64),) * 2, *(np.zeros(0),) * 2)
    if not (rl.first.attacking(slot) and acfg.dos_tasks_per_slot > 0 and nb):
        return empty
    cnt = draws.poisson(draws.dos, np.full((e, nb), float(acfg.dos_tasks_per_slot)))
    f_env, f_prov, per_env = loops.flood_targets(cnt, byz, nbr, rep, fr.identity_owner)
    if not f_env.size:
        return empty
    bits, dens, dl = draws.tasks(draws.dos, per_env, cfg)
    return Flood(f_env, f_prov, bits * dens, dl)


class Served(NamedTuple):
    """What the FIFO CPUs made of the slot's jobs: each env's queued tasks, then its fakes."""

    schedule: Schedule
    """Over E·(N+1) CPUs (env·(N+1) + cpu; cpu N is the env's virtual CPU)."""
    queued_idx: np.ndarray
    """(Q,) task index of each queued task."""
    queued_job: np.ndarray
    """(Q,) its job index."""
    job_env: np.ndarray
    """(J,) the env of each job."""
    cpu_local: np.ndarray
    """(J,) the CPU of its env each job ran on (N: discarded on the virtual CPU)."""
    busy_until_s: np.ndarray
    """(E, N) when each CPU becomes free after this slot's jobs."""
    on_fleet: np.ndarray
    """(J,) the job ran on an aircraft (not discarded on the virtual CPU N)."""
    e_comp_job_j: np.ndarray
    """(J,) computation energy of each job."""
    e_comp_j: np.ndarray
    """(T,) computation energy of each task."""
    declined: np.ndarray
    latency_s: np.ndarray
    ok: np.ndarray
    """(T,) completed within its deadline."""
    accepted: np.ndarray
    """(T,) offloaded and not declined: a commitment and a record on the chain."""


def serve(
    fr: Frame,
    arr: Arrivals,
    off: Offload,
    fl: Flood,
    f_alloc_hz: np.ndarray,
    admission: np.ndarray,
    busy_until_s: np.ndarray,
    t0_s: float,
    kappa: float,
) -> Served:
    """Queue every job that reaches a CPU (`f_alloc_hz` (E·N,)). Honest providers
    (`admission` (E·(N+1),)) decline the offloaded jobs they cannot finish in time, which the
    requester then computes itself; DoS fake jobs a victim declines are discarded (virtual CPU
    N)."""
    b = arr.tasks
    j_env, q_idx, q_job, *sch, cpu_local, on_fleet, e_job, e_comp, declined, lat, ok, acc, free = (
        loops.serve(
            arr.env, arr.home, arr.row, arr.cycles, b.deadline_s, off.queued, off.offloaded,
            off.provider, off.provider_row, off.arrival_s, off.cpu_fraction, off.deadline_abs_s,
            off.t_bc_s, fl.env, fl.provider, fl.cycles, fl.deadline_s, f_alloc_hz, admission,
            busy_until_s, t0_s, kappa, fr.n, DECLINE_NOTICE_S,
        )
    )  # fmt: skip
    sched = Schedule(*sch)
    return Served(
        schedule=sched,
        queued_idx=q_idx,
        queued_job=q_job,
        job_env=j_env,
        cpu_local=cpu_local,
        busy_until_s=free,
        on_fleet=on_fleet,
        e_comp_job_j=e_job,
        e_comp_j=e_comp,
        declined=declined,
        latency_s=lat,
        ok=ok,
        accepted=acc,
    )


class Settled(NamedTuple):
    """Each task's end (T,) under the failure rule."""

    detect_s: np.ndarray
    """When the requester learns the outcome of a failed task, s after the slot's start."""
    delay_s: np.ndarray
    e_retry_j: np.ndarray


def settle(
    arr: Arrivals, off: Offload, sv: Served, cpu_max_hz: np.ndarray, t0_s: float, kappa: float
) -> Settled:
    """The failure rule: the requester learns of a failure at T^max (at once for a detected
    tamper) and recomputes the task itself at full speed — charged, not queued
    (`cpu_max_hz` (E·N,))."""
    return Settled(
        *loops.settle(
            arr.row, arr.cycles, arr.tasks.deadline_s, off.tampered, off.arrival_s, sv.ok,
            sv.latency_s, cpu_max_hz, t0_s, kappa,
        )
    )  # fmt: skip


def record(
    chain: ChainModel,
    slot: int,
    task_seq: int,
    arr: Arrivals,
    off: Offload,
    sv: Served,
    st: Settled,
    dec: Decision,
    t0_s: float,
) -> int:
    """The providers' commitments and the requesters' records of the accepted offloads, effective
    when the chain commits them. Returns the next task id."""
    accepted = sv.accepted
    if not np.count_nonzero(accepted):
        return task_seq
    sched = sv.schedule
    req, prov, cycles, f_commit, p_tx, env, time_s, ok, met, hash_ok, t_comp = loops.record(
        accepted, arr.env, arr.home, arr.cycles, off.provider_id, off.provider_row,
        dec.f_alloc_hz, dec.p_tx_w, sv.ok, off.tampered, sv.latency_s, st.detect_s,
        sv.queued_idx, sv.queued_job, sched.on_time, sched.start_s, sched.finish_s, t0_s,
    )  # fmt: skip
    m = req.size
    offl = Offloads(task_seq + np.arange(m), req, prov, cycles, cycles / 1e9, f_commit, p_tx, env)
    chain.commit(slot, offl)
    chain.submit(slot, offl, Outcomes(time_s, ok, met, hash_ok, t_comp))
    return task_seq + m


def forge(chain: ChainModel, rl: Roles, slot: int, sybil_identities: int) -> None:
    """Byzantine aircraft present their forged identities while attacking (with the chain;
    only the real engine acts on them, and it runs one env)."""
    if chain.enabled and sybil_identities and rl.first.attacking(slot):
        if rl.byzantine.size:
            chain.forge_identities(slot, rl.byzantine.ravel())


def fly(
    fleet: KinematicFleet,
    action_xy: np.ndarray,
    station_xy: np.ndarray,
    radius_limit_m: np.ndarray,
    cfg: FlightConfig,
    dt_s: float,
    pair_sq_m2: np.ndarray | None = None,
) -> np.ndarray:
    """Move the fleets one slot under the horizontal actions (rows (E·N, 2)), read as
    `cfg.trajectory` says (`flight.guidance`; stations and radius caps shaped as the fleet's
    positions, for orbits); (E, N) propulsion energy at the slot's mean speed, J.
    `pair_sq_m2` (E, P): the pairs' squared distances at the current positions, if known."""
    shape = fleet.pos_enu_m.shape[:-1]
    speed_before = fleet.speed_mps.copy()
    pos_xy = fleet.pos_enu_m[..., :2]
    fleet.step(
        velocity_command(
            cfg.trajectory,
            action_xy.reshape(*shape, 2),
            pos_xy,
            station_xy,
            cfg.v_max_mps,
            radius_limit_m,
            dt_s,
        ),
        pair_sq_m2,
    )
    speed = 0.5 * (speed_before + fleet.speed_mps)
    return (propulsion_power_w(speed, cfg) * dt_s).reshape(-1, fleet.n)


class Energy(NamedTuple):
    task_j: np.ndarray
    """(T,) transmission + computation + chain + retry energy of each task."""
    uav_j: np.ndarray
    """(E·N,) each aircraft's energy in the slot (the E_i of the reward)."""
    propulsion_j: np.ndarray
    """(E, N)"""


def energy(
    fr: Frame, e_prop_j: np.ndarray, arr: Arrivals, off: Offload, sv: Served, st: Settled
) -> Energy:
    """Per task and per aircraft; a job on the virtual CPU costs nothing."""
    task_e, e_uav = loops.energy(
        arr.row, off.e_tx_j, sv.e_comp_j, off.e_bc_j, st.e_retry_j, sv.job_env, sv.cpu_local,
        sv.e_comp_job_j, e_prop_j.ravel(), fr.n,
    )  # fmt: skip
    return Energy(task_e, e_uav, e_prop_j)


class Reward(NamedTuple):
    delay_cost_s: np.ndarray
    """(E·N,) Σ latency of completed + fail_delay_factor·T^max of failed tasks."""
    trust_term: np.ndarray
    """(E·N,) Σ R_j over the offloaded tasks (0 without the chain)."""
    reward: np.ndarray
    """(E·N,) −(w_D·T_i/T_ref + w_E·E_i/E_ref) + w_R·trust_term."""


def reward(
    fr: Frame,
    rw: RewardConfig,
    arr: Arrivals,
    off: Offload,
    sv: Served,
    e_uav_j: np.ndarray,
    rep: np.ndarray,
    chain_enabled: bool,
) -> Reward:
    """`rep` (E, I): the reputations at decision time."""
    o = off.offloaded
    r_prov = np.zeros(0)
    if chain_enabled and np.count_nonzero(o):
        r_prov = rep.ravel()[arr.env * fr.n_id + off.provider_id]
    return Reward(
        *loops.reward(
            arr.row, sv.ok, sv.latency_s, arr.tasks.deadline_s, r_prov, o, e_uav_j,
            rw.fail_delay_factor, rw.w_d, rw.delay_ref_s, rw.w_e, rw.energy_ref_j, rw.w_r,
        )
    )  # fmt: skip


def count(
    fr: Frame,
    metrics: BatchMetrics,
    arr: Arrivals,
    off: Offload,
    sv: Served,
    st: Settled,
    en: Energy,
    fl: Flood,
    rep: np.ndarray,
    rl: Roles,
    held: np.ndarray,
    capacity_cycles: np.ndarray,
) -> None:
    """Add the slot to the episode metrics (`held` (E, N), `capacity_cycles` (E,))."""
    loops.count(
        arr.env, arr.row, sv.ok, st.delay_s, en.task_j, off.offloaded, off.provider_row,
        off.provider_id, arr.cycles, rl.malicious.ravel(), rep.ravel(), fr.n_id, sv.job_env,
        sv.on_fleet, sv.schedule.cycles_done, fl.env, held.reshape(fr.e, fr.n),
        *metrics.task_totals,
    )  # fmt: skip
    metrics.add(en.uav_j.reshape(fr.e, fr.n), en.propulsion_j, capacity_cycles)


def chain_tick(
    chain: ChainModel,
    metrics: BatchMetrics,
    pos_enu_m: np.ndarray,
    speed_mps: np.ndarray,
    t_end_s: float,
    rw: RewardConfig,
    e_uav_j: np.ndarray,
    rewards: np.ndarray,
) -> tuple[np.ndarray, ChainTick]:
    """Advance the chain to the slot's end: the model engines rate the records due by then
    (in each block cut by then, with the closed form). The pbft engine measures each
    aircraft's chain energy in the slot's blocks (the closed form charges it per task, as
    e_bc): it is part of E_i, so of the reward, which is charged in place. Returns E_i and
    what the chain did."""
    tick = chain.advance(t_end_s, pos_enu_m, speed_mps)
    if tick.blocks:
        metrics.add_chain(tick)
        if np.count_nonzero(tick.e_bc_j):
            e_uav_j = e_uav_j + tick.e_bc_j
            rewards -= rw.w_e * tick.e_bc_j / rw.energy_ref_j
    return e_uav_j, tick


class Stepped(NamedTuple):
    """What `step` made of a slot (each phase's output)."""

    decision: Decision
    offload: Offload
    flood: Flood
    served: Served
    settled: Settled
    energy: Energy
    reward: Reward
    e_uav_j: np.ndarray
    """(E·N,) each aircraft's energy in the slot, the chain's blocks included."""
    task_seq: int
    """The next task id."""
    tick: ChainTick
    """What the chain did at the slot's end."""


def step(
    fr: Frame,
    sc: Scenario,
    rl: Roles,
    chain: ChainModel,
    fleet: KinematicFleet,
    metrics: BatchMetrics,
    draws: SlotDraws,
    view: View,
    ctrl_low: np.ndarray,
    ctrl_high: np.ndarray,
    busy_until_s: np.ndarray,
    cpu_max_hz: np.ndarray,
    station_xy: np.ndarray,
    radius_limit_m: np.ndarray,
    capacity_cycles: np.ndarray,
    noise_w: float,
    slot: int,
    task_seq: int,
    target: np.ndarray,
    control: np.ndarray,
) -> Stepped:
    """One slot of every env, from the agents' actions (target (E, N), control (E, N, 4)) on
    `view` to the chain's tick at its end: the phases in order. The fleets move in place and
    the metrics count the slot; `busy_until_s` (E, N) and `cpu_max_hz` (E·N,)."""
    t0 = slot * sc.sim.slot_s
    kappa = sc.tasks.kappa
    rep = chain.scores  # the reputations the agents saw (they change in `chain_tick`)
    links, arr = view.links, view.arrivals
    mask = view.mask
    dec = decide(target, control, ctrl_low, ctrl_high, mask, view.nbr, fr.identity_owner)
    metrics.invalid_actions += dec.n_invalid
    off = offload(fr, arr, dec, links, t0, sc.comms, noise_w, chain, rl, sc.adversary, slot, draws)
    fl = flood(fr, rl, slot, sc.adversary, view.nbr, rep, sc.tasks, draws)
    sv = serve(fr, arr, off, fl, dec.f_alloc_hz, rl.admission, busy_until_s, t0, kappa)
    st = settle(arr, off, sv, cpu_max_hz, t0, kappa)
    task_seq = record(chain, slot, task_seq, arr, off, sv, st, dec, t0)
    forge(chain, rl, slot, sc.adversary.sybil_identities)
    e_prop = fly(
        fleet, dec.v_xy_mps, station_xy, radius_limit_m, sc.flight, sc.sim.slot_s,
        links.pair_sq_m2,
    )  # fmt: skip
    en = energy(fr, e_prop, arr, off, sv, st)
    rw = reward(fr, sc.reward, arr, off, sv, en.uav_j, rep, chain.enabled)
    count(fr, metrics, arr, off, sv, st, en, fl, rep, rl, fleet.held, capacity_cycles)
    e_uav, tick = chain_tick(
        chain, metrics, fleet.pos_enu_m, fleet.speed_mps, t0 + sc.sim.slot_s, sc.reward,
        en.uav_j, rw.reward,
    )  # fmt: skip
    return Stepped(dec, off, fl, sv, st, en, rw, e_uav, task_seq, tick)


# ---------------------------------------------------------------------- the slot's record


@dataclass
class SlotView:
    """What a recorder reads of a finished slot (the fast path's and the SIL swarm's)."""

    time_s: float
    pos_enu_m: np.ndarray
    backlog_s: np.ndarray
    reputation: np.ndarray
    offload_from: np.ndarray
    offload_to: np.ndarray
    offload_ok: np.ndarray
    chain: ChainTick
    """What the chain did in the slot (blocks, view changes, the last interval's shards)."""
    so_far: SoFar
    """The episode's task metrics up to the slot's end."""


@dataclass
class SlotRecord(SlotView):
    """What happened in the last slot — for recorders, tests and the CLI."""

    slot: int
    offload_identity: np.ndarray
    """Identity chosen for each offloaded task (a Sybil identity when admitted)."""
    n_tasks: int
    n_ok: int
    delay_cost_s: np.ndarray
    """Per agent: Σ latency of completed + fail_delay_factor·T^max of failed tasks, s (N,)."""
    energy_j: np.ndarray
    """Per agent: its energy in the slot (the E_i of the reward), J (N,)."""
    trust_term: np.ndarray
    """Per agent: Σ R_j over its offloaded tasks (0 without the chain) (N,)."""


def slot_record(
    slot: int,
    t_end_s: float,
    pos_enu_m: np.ndarray,
    busy_until_s: np.ndarray,
    reputation: np.ndarray,
    arr: Arrivals,
    off: Offload,
    sv: Served,
    rw: Reward,
    e_uav_j: np.ndarray,
    tick: ChainTick,
    so_far: SoFar,
) -> SlotRecord:
    """The record of a finished slot (positions and reputations copied)."""
    o = off.offloaded
    return SlotRecord(
        slot=slot,
        time_s=t_end_s,
        pos_enu_m=pos_enu_m.copy(),
        backlog_s=np.maximum(busy_until_s - t_end_s, 0.0),
        reputation=reputation.copy(),
        offload_from=arr.home[o],
        offload_to=off.provider[o],
        offload_ok=sv.ok[o],
        chain=tick,
        so_far=so_far,
        offload_identity=off.provider_id[o],
        n_tasks=len(arr.tasks),
        n_ok=int(np.count_nonzero(sv.ok)),
        delay_cost_s=rw.delay_cost_s,
        energy_j=e_uav_j,
        trust_term=rw.trust_term,
    )
