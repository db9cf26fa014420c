"""The offload protocol state machine against hand-computed times and energies: local FIFO,
an honest provider, admission control and fallback, tamper, drop, a late job — over a tiny
deterministic in-memory network with a fixed link delay."""

from __future__ import annotations

import heapq

import numpy as np
import pytest

from skyfleet.swarm.offload import (
    DECLINE_NOTICE_S,
    Behaviour,
    Commit,
    OffloadNode,
    Outcome,
    Record,
    Send,
    Spent,
    Task,
    Timer,
    result_hash,
)

LINK_S = 1e-3
KAPPA = 1e-27
F = 1e9  # every CPU here: f_max = f_alloc = 1 GHz


class Net:
    """Delivers Send outputs after LINK_S, fires timers, collects outcomes and records."""

    def __init__(self, nodes: dict[int, OffloadNode]) -> None:
        self.nodes, self.q, self.seq = nodes, [], 0
        self.outcomes: list[Outcome] = []
        self.records: list[Record] = []
        self.spent: dict[int, float] = {n: 0.0 for n in nodes}
        self.commits: list[Commit] = []

    def push(self, at, kind, node, item):
        self.seq += 1
        heapq.heappush(self.q, (at, self.seq, kind, node, item))

    def take(self, node: int, outs: list) -> None:
        for o in outs:
            if isinstance(o, Send):
                self.push(o.at_s + LINK_S, "msg", o.to, o.msg)
            elif isinstance(o, Timer):
                self.push(o.at_s, "timer", node, o.key)
            elif isinstance(o, Outcome):
                self.outcomes.append(o)
            elif isinstance(o, Record):
                self.records.append(o)
            elif isinstance(o, Spent):
                self.spent[node] += o.energy_j
            elif isinstance(o, Commit):
                self.commits.append(o)

    def run(self) -> None:
        while self.q:
            at, _, kind, node, item = heapq.heappop(self.q)
            n = self.nodes[node]
            self.take(node, n.on_message(item, at) if kind == "msg" else n.on_timer(item, at))


def node(i: int, **beh) -> OffloadNode:
    return OffloadNode(i, cpu_max_hz=F, kappa=KAPPA, f_alloc_hz=F, behaviour=Behaviour(**beh))


def task(i: int = 1, cycles: float = 5e8, deadline: float = 2.0) -> Task:
    return Task(i, requester=0, data_bits=1e6, cycles=cycles, slot_start_s=0.0, deadline_s=deadline)


def one(provider_beh: dict | None = None, **kw) -> Net:
    nodes = {0: node(0), 1: node(1, **(provider_beh or {}))}
    net = Net(nodes)
    t = task(**kw)
    net.take(0, nodes[0].submit(t, 1, now_s=0.1, tx_s=0.2, p_tx_w=0.1))
    net.run()
    return net


def test_local_fifo_by_hand() -> None:
    a = node(0)
    net = Net({0: a})
    net.take(0, a.submit(task(1), 0, now_s=0.1, tx_s=0.0, p_tx_w=0.1))
    net.take(0, a.submit(task(2), 0, now_s=0.1, tx_s=0.0, p_tx_w=0.1))
    net.run()
    o1, o2 = net.outcomes
    assert o1.ok and o1.delay_s == pytest.approx(0.6)  # 0.1 + 5e8 / 1e9
    assert o2.ok and o2.delay_s == pytest.approx(1.1)  # behind the first
    assert o1.energy_j == pytest.approx(KAPPA * F**2 * 5e8)  # κ f² C = 0.5 J
    assert net.records == []  # nothing was offloaded


def test_honest_provider_by_hand() -> None:
    net = one()
    (o,) = net.outcomes
    # data on air 0.1 → 0.3, request 0.301, compute 0.5 s → 0.801, result at 0.802
    assert o.ok and o.provider == 1
    assert o.delay_s == pytest.approx(0.3 + LINK_S + 0.5 + LINK_S)
    assert o.energy_j == pytest.approx(0.1 * 0.2)  # P_tx · tx_s: the requester's share
    assert net.spent[1] == pytest.approx(KAPPA * F**2 * 5e8)  # the provider computed it
    (r,) = net.records
    assert r.ok and r.deadline_met and r.hash_ok and r.provider == 1
    assert r.t_compute_s == pytest.approx(0.5)  # the service time the provider reported
    (c,) = net.commits
    assert c.provider == 1 and c.f_commit_hz == F and c.task.task == 1


def test_admission_control_declines_and_the_requester_computes() -> None:
    nodes = {0: node(0), 1: node(1)}
    nodes[1].busy_until_s = 5.0  # its queue cannot finish before the deadline
    net = Net(nodes)
    net.take(0, nodes[0].submit(task(), 1, now_s=0.1, tx_s=0.2, p_tx_w=0.1))
    net.run()
    (o,) = net.outcomes
    arrival = 0.3 + LINK_S
    back = arrival + DECLINE_NOTICE_S + LINK_S
    assert o.ok and o.provider == 0 and o.target == 1
    assert o.delay_s == pytest.approx(back + 0.5)
    assert net.records == []  # declined: nothing for the chain


def test_tamper_fails_on_arrival_and_is_recomputed() -> None:
    net = one({"p_tamper": 1.0})
    (o,) = net.outcomes
    seen = 0.3 + LINK_S + LINK_S  # the wrong result comes back at once
    assert not o.ok and o.delay_s == pytest.approx(seen + 5e8 / F)
    assert o.energy_j == pytest.approx(0.1 * 0.2 + KAPPA * F**2 * 5e8)
    (r,) = net.records
    assert not r.ok and not r.hash_ok and r.deadline_met


def test_drop_fails_at_the_deadline() -> None:
    net = one({"p_drop": 1.0})
    (o,) = net.outcomes
    assert not o.ok and o.delay_s == pytest.approx(2.0 + 5e8 / F)
    (r,) = net.records
    assert not r.ok and r.hash_ok and not r.deadline_met


def test_a_selfish_provider_without_admission_misses_and_burns_cycles() -> None:
    """cpu_fraction 0.2 and no admission control: the 0.5 s job needs 2.5 s, past the 2 s
    deadline; the provider works until the deadline, the requester fails there."""
    net = one({"cpu_fraction": 0.2, "admission": False})
    (o,) = net.outcomes
    assert not o.ok and o.delay_s == pytest.approx(2.0 + 0.5)
    f = 0.2 * F
    assert net.spent[1] == pytest.approx(KAPPA * f**2 * (2.0 - 0.301) * f)
    (r,) = net.records
    assert not r.ok and not r.deadline_met


def test_result_hash_is_per_task_and_requester() -> None:
    assert result_hash(0, 1) != result_hash(0, 2) != result_hash(1, 1)
    assert len(result_hash(0, 1)) == 32


def test_adversaries_act_only_while_attacking_and_per_task() -> None:
    """An on-off dropper is honest while not attacking; p_drop = 0.5 drops about half."""
    quiet = one({"p_drop": 1.0, "attacking": lambda t: False})
    assert quiet.outcomes[0].ok
    nodes = {0: node(0), 1: node(1, p_drop=0.5, admission=False)}
    nodes[1].f_alloc_hz = 1e12  # serves instantly, so only the drops fail
    net = Net(nodes)
    for i in range(400):
        t = Task(i, 0, 1e6, 5e8, 0.0, 1e6)
        net.take(0, nodes[0].submit(t, 1, now_s=0.0, tx_s=0.0, p_tx_w=0.1))
    net.run()
    failed = sum(not o.ok for o in net.outcomes)
    assert 400 * 0.5 - 4 * 10 < failed < 400 * 0.5 + 4 * 10  # ± 4 σ (σ = 10)


def _with_chain(t_bc: float, e_bc: float, **kw) -> tuple[Net, list]:
    """One honest offload whose recording costs (t_bc, e_bc); returns the net and the
    (P_tx, rate) the chain was asked about."""
    asked: list = []

    def overhead(p_tx_w: float, rate_bps: float) -> tuple[float, float]:
        asked.append((p_tx_w, rate_bps))
        return t_bc, e_bc

    nodes = {0: node(0), 1: node(1)}
    nodes[0].chain_overhead = overhead
    net = Net(nodes)
    net.take(0, nodes[0].submit(task(**kw), 1, now_s=0.1, tx_s=0.2, p_tx_w=0.1))
    net.run()
    return net, asked


def test_the_chain_charges_each_offload_t_bc_and_e_bc_as_the_fast_path() -> None:
    net, asked = _with_chain(0.5, 2.0)
    (o,) = net.outcomes
    assert asked == [(0.1, pytest.approx(1e6 / 0.2))]  # the link's rate: bits over tx time
    # the honest provider's result at 0.802 (see above), plus T_BC; energy P_tx·tx_s + E_BC
    assert o.ok and o.delay_s == pytest.approx(0.802 + 0.5)
    assert o.energy_j == pytest.approx(0.1 * 0.2 + 2.0)
    # the same result with T_BC past the deadline (0.802 + 1.5 > 2.0): failed, recomputed
    late, _ = _with_chain(1.5, 0.0)
    (o,) = late.outcomes
    assert not o.ok and o.delay_s == pytest.approx(0.802 + 5e8 / F + 1.5)


def test_a_task_s_energy_counts_its_computation_wherever_it_ran() -> None:
    """As the fast path's energy per task: P_tx·tx_s at the requester plus κ f² C at the
    provider (0.02 J + 0.5 J), while each aircraft's own energy keeps only what it spent."""
    from skyfleet.config import load_scenario
    from skyfleet.swarm.tally import Tally

    sc = load_scenario("baseline", ["n_uav=4", "trust.enabled=false"])
    net = Net({0: node(0), 1: node(1)})
    tally = Tally(sc, np.zeros(4, dtype=bool), np.full(4, F))
    net.take = _also_into(net.take, tally)  # type: ignore[method-assign]
    net.take(0, net.nodes[0].submit(task(), 1, now_s=0.1, tx_s=0.2, p_tx_w=0.1))
    net.run()
    (o,) = net.outcomes
    tally.outcome(o)
    out = tally.metrics(1).summary(sc.sim.slot_s)
    assert out["energy_task_j"] == pytest.approx(0.1 * 0.2 + KAPPA * F**2 * 5e8)
    assert tally.spent_j[1] == pytest.approx(KAPPA * F**2 * 5e8)


def _also_into(take, tally):
    def both(node_id: int, outs: list) -> None:
        for o in outs:
            if isinstance(o, Spent):
                tally.spent(node_id, o.energy_j, o.cycles, o.task)
        take(node_id, outs)

    return both
