"""The phases of one LACNet slot, each a function of typed inputs to a typed output.

This module owns the mechanics between two observations; `LacnetEnv` owns the state that
carries over (queues, allocations, the fleet, the chain) and calls the phases in order:

    decide → offload → flood → serve → settle → record → fly → energy → reward
           → count (metrics) → chain_tick, then links + arrive for the next slot's observation.

Each output is a NamedTuple with unit-suffixed fields: per task (T,), per job (J,) or per
aircraft (N,). The phases keep the floating-point operations of the original inline step in
their original order, so the numbers are bit-identical to it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from skyfleet.comms import channel
from skyfleet.config import CommsConfig, FlightConfig, RewardConfig, Scenario, TaskConfig
from skyfleet.flight.guidance import velocity_command
from skyfleet.flight.kinematics import KinematicFleet
from skyfleet.flight.propulsion import propulsion_power_w
from skyfleet.lacnet.adversaries import BYZANTINE, Adversaries
from skyfleet.lacnet.chain import ChainModel, ChainTick, Offloads, Outcomes
from skyfleet.lacnet.metrics import EpisodeMetrics, SoFar
from skyfleet.lacnet.offloading import (
    Schedule,
    computation_energy_j,
    schedule_fifo,
    transmission_energy_j,
)
from skyfleet.lacnet.tasks import TaskBatch, TaskGenerators, draw_tasks

DECLINE_NOTICE_S = 1.0e-3
"""Time for a provider's decline to reach the requester, s."""


# ---------------------------------------------------------------------- start of a slot


class Links(NamedTuple):
    """The slot's A2A channel at the fleet's positions."""

    a2a: channel.A2ASample
    rate_pmax_bps: np.ndarray
    """(N, N) A2A rate at P_max."""


def draw_links(
    a2a: channel.A2AChannel, pos_enu_m: np.ndarray, p_max_w: np.ndarray, rng: np.random.Generator
) -> Links:
    sample = a2a.sample(pos_enu_m, rng)
    return Links(sample, a2a.rate_bps(sample, p_max_w))


class Arrivals(NamedTuple):
    """The tasks released at the start of the slot and the aircraft each sits on."""

    tasks: TaskBatch
    home: np.ndarray
    """(T,) aircraft the task's device attaches to."""
    upload_s: np.ndarray
    """(T,) upload time from the device at the slot's A2G rate."""


def arrive(
    gen: TaskGenerators,
    a2g: channel.A2GChannel,
    pos_enu_m: np.ndarray,
    dev_pos_enu_m: np.ndarray,
    comms: CommsConfig,
    noise_w: float,
    rng: np.random.Generator,
) -> Arrivals:
    """Tasks land on the aircraft with the best A2G link on average (Eq. 3 path loss: a device
    associates on its long-term link, as in cellular attach); the upload itself runs at the
    slot's instantaneous rate on that link. Only the links of devices that emitted a task this
    slot are drawn (from `rng`)."""
    batch = gen.emit()
    seen = np.bincount(batch.device, minlength=dev_pos_enu_m.shape[0]) > 0
    active = np.flatnonzero(seen)
    lut = np.cumsum(seen) - 1
    col = lut[batch.device]
    dev_a = np.take(dev_pos_enu_m, active, axis=0)  # (take: rows faster than fancy indexing)
    mean_g = a2g.mean_gain_lin(pos_enu_m, dev_a)  # (N, M_active)
    assoc = np.argmax(mean_g, axis=0)  # the aircraft each active device attaches to
    link = a2g.sample_pairs(np.take(pos_enu_m, assoc, axis=0), dev_a, rng)
    g = link.gain_lin[col]
    up_rate = channel.shannon_rate_bps(comms.bandwidth_hz, comms.p_device_w, g, noise_w)
    return Arrivals(batch, assoc[col], batch.data_bits / up_rate)


# ---------------------------------------------------------------------- the step


def control_bounds(
    sc: Scenario, cpu_min_hz: np.ndarray, cpu_max_hz: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The one definition of the continuous action's bounds, (N, 4) each (read-only):
    [v_x, v_y] within ±v_max (`flight.trajectory = "orbit"`: orbit speed within ±v_max,
    radius in [0, orbit_radius_max_m]), P_tx in [P_min, P_max], f_alloc in [f_min, f^max]
    per aircraft."""
    c, f = sc.comms, sc.flight
    v = f.v_max_mps
    y_lo, y_hi = (0.0, f.orbit_radius_max_m) if f.trajectory == "orbit" else (-v, v)
    n = cpu_max_hz.shape[0]
    low = np.column_stack([np.full(n, -v), np.full(n, y_lo), np.full(n, c.p_tx_min_w), cpu_min_hz])
    high = np.column_stack([np.full(n, v), np.full(n, y_hi), np.full(n, c.p_tx_max_w), cpu_max_hz])
    low.flags.writeable = high.flags.writeable = False
    return low, high


class Decision(NamedTuple):
    """The agents' hybrid actions, clipped to their bounds and decoded (N,)."""

    v_xy_mps: np.ndarray
    """(N, 2) horizontal action: the velocity command, or an orbit's speed and radius
    (`flight.trajectory`; `fly` turns it into the command)."""
    p_tx_w: np.ndarray
    f_alloc_hz: np.ndarray
    provider_id: np.ndarray
    """Identity chosen for the aircraft's batch (its own for local computing)."""
    provider: np.ndarray
    """Aircraft behind `provider_id`."""
    n_invalid: int
    """Targets that were masked or out of range (computed locally instead)."""
    target: np.ndarray
    """(N,) the slot that runs each batch, 0..K (0 for a masked or out-of-range target)."""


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
    """target: (N,) slot 0..K (0 = local); control: (N, 4) [v_x, v_y, P_tx, f_alloc]. A
    non-finite control is 0 before clipping; a masked or out-of-range slot computes locally.
    `own_id`: each row's own identity (default: row i is identity i, as in the env)."""
    n, k = nbr.shape
    target = np.asarray(target, dtype=np.int64)
    control = np.asarray(control, dtype=np.float64)
    if not np.all(np.isfinite(control)):
        control = np.where(np.isfinite(control), control, 0.0)
    ctrl = np.minimum(np.maximum(control, ctrl_low), ctrl_high)
    t_ok = (target >= 0) & (target <= k)
    slot_idx = np.minimum(np.maximum(target, 0), k)
    valid = t_ok & (mask[np.arange(n), slot_idx] == 1)
    n_invalid = int(np.count_nonzero(~valid))
    slot_idx = np.where(valid, slot_idx, 0)
    nb = np.where(slot_idx > 0, nbr[np.arange(n), np.maximum(slot_idx - 1, 0)], -1)
    chosen_id = np.where(slot_idx > 0, nb, np.arange(n) if own_id is None else own_id)
    return Decision(
        ctrl[:, :2],
        ctrl[:, 2],
        ctrl[:, 3],
        chosen_id,
        identity_owner[chosen_id],
        n_invalid,
        slot_idx,
    )


class Offload(NamedTuple):
    """Each task (T,) on its way to the provider its home aircraft chose."""

    provider_id: np.ndarray
    provider: np.ndarray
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
    arr: Arrivals,
    dec: Decision,
    links: Links,
    t0_s: float,
    comms: CommsConfig,
    noise_w: float,
    chain: ChainModel,
    adv: Adversaries,
    slot: int,
    rng: np.random.Generator,
) -> Offload:
    """Send every task over the A2A link at its home's power; providers behave (from `rng`)."""
    b, home = arr.tasks, arr.home
    n_t = len(b)
    p_tx = dec.p_tx_w
    prov_id = dec.provider_id[home]
    prov = dec.provider[home]
    off = prov != home
    release = t0_s + arr.upload_s
    tx_rate = channel.shannon_rate_bps(
        comms.bandwidth_hz, p_tx[home], links.a2a.gain_lin[home, prov], noise_w
    )
    tx_s = np.where(off, b.data_bits / np.maximum(tx_rate, 1.0), 0.0)
    e_tx = transmission_energy_j(p_tx[home], tx_s)
    t_bc = np.zeros(n_t)
    e_bc = np.zeros(n_t)
    if chain.enabled and off.any():
        snr = p_tx[home[off]] * links.a2a.mean_gain_lin[home[off], prov[off]] / noise_w
        t_bc[off], e_bc[off] = chain.task_overhead(snr, p_tx[home[off]], tx_rate[off])
    beh = adv.provider_behaviour(prov, slot, rng)
    dropped = off & beh.dropped
    tampered = off & beh.tampered
    return Offload(
        provider_id=prov_id,
        provider=prov,
        offloaded=off,
        tx_rate_bps=tx_rate,
        tx_s=tx_s,
        e_tx_j=e_tx,
        t_bc_s=t_bc,
        e_bc_j=e_bc,
        dropped=dropped,
        tampered=tampered,
        cpu_fraction=np.where(off, beh.cpu_fraction, 1.0),
        queued=~(dropped | tampered),
        arrival_s=release + tx_s,
        deadline_abs_s=t0_s + b.deadline_s - t_bc,
    )


class Flood(NamedTuple):
    """DoS fake requests: the aircraft each lands on (F,) and the fake tasks (None: none)."""

    provider: np.ndarray
    tasks: TaskBatch | None


def flood(
    adv: Adversaries,
    slot: int,
    nbr: np.ndarray,
    rep: np.ndarray,
    cfg: TaskConfig,
    rng: np.random.Generator,
) -> Flood:
    """Fake requests flooded at each attacker's highest-reputation neighbour (from `rng`)."""
    dos = adv.dos_counts(slot, rng)
    if not dos.any():
        return Flood(np.zeros(0, dtype=np.int64), None)
    nbr_ok = nbr >= 0
    nb_rep = np.where(nbr_ok, rep[np.maximum(nbr, 0)], -np.inf)
    best = nbr[np.arange(nbr.shape[0]), np.argmax(nb_rep, axis=1)]
    attackers = np.flatnonzero((dos > 0) & nbr_ok.any(axis=1))
    if not attackers.size:
        return Flood(np.zeros(0, dtype=np.int64), None)
    dos_prov = np.repeat(adv.identity_owner[best[attackers]], dos[attackers])
    return Flood(dos_prov, draw_tasks(cfg, int(dos_prov.size), rng))


class Served(NamedTuple):
    """What the FIFO CPUs made of the slot's jobs: the queued tasks first, then the fakes."""

    schedule: Schedule
    queued_idx: np.ndarray
    """(Q,) task index of each of the first Q jobs."""
    busy_until_s: np.ndarray
    """(N,) when each CPU becomes free after this slot's jobs."""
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


def _jobs(
    arr: Arrivals,
    off: Offload,
    fl: Flood,
    f_alloc_hz: np.ndarray,
    admission: np.ndarray,
    t0_s: float,
) -> tuple[np.ndarray, ...]:
    """Every job that reaches a CPU, as the arguments of `schedule_fifo` (after busy_until):
    the queued tasks (index `q_idx`), then the fake ones (fallback: the virtual CPU N)."""
    q_idx = np.flatnonzero(off.queued)
    j_prov = off.provider[q_idx]
    j_arr = off.arrival_s[q_idx]
    j_cyc = arr.tasks.cycles[q_idx]
    j_f = f_alloc_hz[j_prov] * off.cpu_fraction[q_idx]
    j_dl = off.deadline_abs_s[q_idx]
    j_adm = off.offloaded[q_idx] & admission[j_prov]
    j_fb = arr.home[q_idx]
    j_fb_f = f_alloc_hz[j_fb]
    fake, dos_prov = fl.tasks, fl.provider
    if fake is not None:
        n = f_alloc_hz.shape[0]
        j_prov = np.concatenate([j_prov, dos_prov])
        j_arr = np.concatenate([j_arr, np.full(dos_prov.size, t0_s)])
        j_cyc = np.concatenate([j_cyc, fake.cycles])
        j_f = np.concatenate([j_f, f_alloc_hz[dos_prov]])
        j_dl = np.concatenate([j_dl, t0_s + fake.deadline_s])
        j_adm = np.concatenate([j_adm, admission[dos_prov]])
        j_fb = np.concatenate([j_fb, np.full(dos_prov.size, n)])
        j_fb_f = np.concatenate([j_fb_f, np.full(dos_prov.size, 1e30)])
    return q_idx, j_prov, j_arr, j_cyc, j_f, j_dl, j_adm, j_fb, j_fb_f


def serve(
    arr: Arrivals,
    off: Offload,
    fl: Flood,
    f_alloc_hz: np.ndarray,
    admission: np.ndarray,
    busy_until_s: np.ndarray,
    t0_s: float,
    kappa: float,
) -> Served:
    """Queue every job that reaches a CPU. Honest providers (`admission` (N+1,)) decline the
    offloaded jobs they cannot finish in time, which the requester then computes itself; DoS
    fake jobs a victim declines are discarded (virtual CPU N)."""
    n = busy_until_s.shape[0]
    b = arr.tasks
    n_t = len(b)
    q_idx, j_prov, j_arr, j_cyc, j_f, j_dl, j_adm, j_fb, j_fb_f = _jobs(
        arr, off, fl, f_alloc_hz, admission, t0_s
    )
    busy = np.append(busy_until_s, t0_s)
    sched = schedule_fifo(
        j_prov, j_arr, j_cyc, j_f, j_dl, busy, j_adm, j_fb, j_fb_f, DECLINE_NOTICE_S
    )
    on_fleet = sched.cpu < n
    e_comp_jobs = np.where(
        on_fleet, computation_energy_j(kappa, sched.f_hz, sched.cycles_done), 0.0
    )
    q = q_idx.size
    e_comp = np.zeros(n_t)
    e_comp[q_idx] = e_comp_jobs[:q]
    finish = np.full(n_t, np.inf)
    finish[q_idx] = sched.finish_s[:q]
    declined = np.zeros(n_t, dtype=bool)
    declined[q_idx] = sched.declined[:q]
    latency = finish - t0_s + np.where(declined, 0.0, off.t_bc_s)
    ok = off.queued & (latency <= b.deadline_s + 1e-9)
    return Served(
        schedule=sched,
        queued_idx=q_idx,
        busy_until_s=busy[:n],
        on_fleet=on_fleet,
        e_comp_job_j=e_comp_jobs,
        e_comp_j=e_comp,
        declined=declined,
        latency_s=latency,
        ok=ok,
        accepted=off.offloaded & ~declined,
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
    tamper) and recomputes the task itself at full speed — charged, not queued."""
    b, home = arr.tasks, arr.home
    cycles = b.cycles
    detect = np.where(off.tampered, off.arrival_s - t0_s, b.deadline_s)
    retry_s = cycles / cpu_max_hz[home]
    e_retry = np.where(sv.ok, 0.0, computation_energy_j(kappa, cpu_max_hz[home], cycles))
    return Settled(detect, np.where(sv.ok, sv.latency_s, detect + retry_s), e_retry)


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
    if not accepted.any():
        return task_seq
    b, home, prov, ok, tampered = arr.tasks, arr.home, off.provider, sv.ok, off.tampered
    cycles = b.cycles
    n_t, q_idx, sched = len(b), sv.queued_idx, sv.schedule
    n_off = int(np.count_nonzero(accepted))
    offl = Offloads(
        task_id=task_seq + np.arange(n_off),
        requester=home[accepted],
        provider=off.provider_id[accepted],
        cycles=cycles[accepted],
        price=cycles[accepted] / 1e9,
        f_commit_hz=dec.f_alloc_hz[prov[accepted]],
        p_tx_w=dec.p_tx_w[prov[accepted]],
    )
    chain.commit(slot, offl)
    returned = np.zeros(n_t, dtype=bool)
    returned[q_idx] = sched.on_time[: q_idx.size]
    t_service = np.zeros(n_t)
    t_service[q_idx] = sched.finish_s[: q_idx.size] - sched.start_s[: q_idx.size]
    chain.submit(
        slot,
        offl,
        Outcomes(
            time_s=np.where(ok, t0_s + sv.latency_s, t0_s + st.detect_s)[accepted],
            ok=ok[accepted],
            deadline_met=(ok | tampered)[accepted],
            hash_ok=~tampered[accepted],
            t_compute_s=np.where(returned, t_service, 0.0)[accepted],
        ),
    )
    return task_seq + n_off


def forge(chain: ChainModel, adv: Adversaries, slot: int, sybil_identities: int) -> None:
    """Byzantine aircraft present their forged identities while attacking (with the chain)."""
    byz_on = adv.role == BYZANTINE
    if chain.enabled and sybil_identities and adv.attacking(slot):
        if byz_on.any():
            chain.forge_identities(slot, np.flatnonzero(byz_on))


def fly(
    fleet: KinematicFleet,
    action_xy: np.ndarray,
    station_xy: np.ndarray,
    radius_limit_m: np.ndarray,
    cfg: FlightConfig,
    dt_s: float,
) -> np.ndarray:
    """Move the fleet one slot under the horizontal actions (N, 2), read as `cfg.trajectory`
    says (`flight.guidance`; stations (N, 2) and radius caps (N,) for orbits); (N,)
    propulsion energy at the slot's mean speed, J."""
    speed_before = fleet.speed_mps.copy()
    pos_xy = fleet.pos_enu_m[:, :2]
    fleet.step(
        velocity_command(
            cfg.trajectory, action_xy, pos_xy, station_xy, cfg.v_max_mps, radius_limit_m, dt_s
        )
    )
    speed = 0.5 * (speed_before + fleet.speed_mps)
    return propulsion_power_w(speed, cfg) * dt_s


class Energy(NamedTuple):
    task_j: np.ndarray
    """(T,) transmission + computation + chain + retry energy of each task."""
    uav_j: np.ndarray
    """(N,) each aircraft's energy in the slot (the E_i of the reward)."""
    propulsion_j: np.ndarray


def energy(e_prop_j: np.ndarray, home: np.ndarray, off: Offload, sv: Served, st: Settled) -> Energy:
    """Per task and per aircraft; a job on the virtual CPU costs nothing."""
    n = e_prop_j.shape[0]
    task_e = off.e_tx_j + sv.e_comp_j + off.e_bc_j + st.e_retry_j
    e_uav = (
        e_prop_j
        + np.bincount(home, off.e_tx_j + off.e_bc_j + st.e_retry_j, n)
        + np.bincount(np.minimum(sv.schedule.cpu, n - 1), sv.e_comp_job_j, n)
    )
    return Energy(task_e, e_uav, e_prop_j)


class Reward(NamedTuple):
    delay_cost_s: np.ndarray
    """(N,) Σ latency of completed + fail_delay_factor·T^max of failed tasks."""
    trust_term: np.ndarray
    """(N,) Σ R_j over the offloaded tasks (0 without the chain)."""
    reward: np.ndarray
    """(N,) −(w_D·T_i/T_ref + w_E·E_i/E_ref) + w_R·trust_term."""


def reward(
    rw: RewardConfig,
    arr: Arrivals,
    off: Offload,
    sv: Served,
    e_uav_j: np.ndarray,
    rep: np.ndarray,
    chain_enabled: bool,
) -> Reward:
    n = e_uav_j.shape[0]
    home, o = arr.home, off.offloaded
    d_cost = np.bincount(
        home, np.where(sv.ok, sv.latency_s, rw.fail_delay_factor * arr.tasks.deadline_s), n
    )
    trust_term = np.zeros(n)
    if chain_enabled and o.any():
        trust_term = np.bincount(home[o], rep[off.provider_id[o]], n).astype(np.float64)
    rewards = -(rw.w_d * d_cost / rw.delay_ref_s + rw.w_e * e_uav_j / rw.energy_ref_j)
    rewards += rw.w_r * trust_term
    return Reward(d_cost, trust_term, rewards)


def count(
    metrics: EpisodeMetrics,
    arr: Arrivals,
    off: Offload,
    sv: Served,
    st: Settled,
    en: Energy,
    fl: Flood,
    rep: np.ndarray,
    malicious: np.ndarray,
    held: int,
    capacity_cycles: float,
) -> None:
    """Add the slot to the episode metrics."""
    o = off.offloaded
    metrics.add_slot(
        ok=sv.ok,
        delay_s=st.delay_s,
        task_energy_j=en.task_j,
        offloaded=o,
        to_malicious=o & malicious[off.provider],
        trust=rep[off.provider_id[o]],
        uav_energy_j=en.uav_j,
        propulsion_j=en.propulsion_j,
        held=held,
        fake_jobs=int(fl.provider.size),
        cycles_done=float(sv.schedule.cycles_done[sv.on_fleet].sum()),
        capacity_cycles=capacity_cycles,
        offered_cycles=float(arr.tasks.cycles.sum()),
        requester=arr.home,
    )


def chain_tick(
    chain: ChainModel,
    metrics: EpisodeMetrics,
    fleet: KinematicFleet,
    t_end_s: float,
    rw: RewardConfig,
    e_uav_j: np.ndarray,
    rewards: np.ndarray,
) -> tuple[np.ndarray, ChainTick]:
    """Advance the chain to the slot's end. The pbft engine measures each aircraft's chain
    energy in the slot's blocks (the closed form charges it per task, as e_bc): it is part of
    E_i, so of the reward, which is charged in place. Returns E_i (N,) and what the chain did."""
    tick = chain.advance(t_end_s, fleet.pos_enu_m, fleet.speed_mps)
    if tick.blocks:
        metrics.add_chain(tick)
        if tick.e_bc_j.any():
            e_uav_j = e_uav_j + tick.e_bc_j
            rewards -= rw.w_e * tick.e_bc_j / rw.energy_ref_j
    return e_uav_j, tick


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
    metrics: EpisodeMetrics,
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
        so_far=metrics.so_far(),
        offload_identity=off.provider_id[o],
        n_tasks=len(arr.tasks),
        n_ok=int(np.count_nonzero(sv.ok)),
        delay_cost_s=rw.delay_cost_s,
        energy_j=e_uav_j,
        trust_term=rw.trust_term,
    )
