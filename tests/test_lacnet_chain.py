"""The env with the real chain (trust.engine = pbft) and with its closed-form model."""

import json
import subprocess
import sys

import numpy as np
import pytest

from skyfleet.brain.schemes import make_scheme
from skyfleet.config import CommsConfig, TrustConfig, load_scenario
from skyfleet.lacnet.chain import ClosedFormChain, Offloads, Outcomes
from skyfleet.lacnet.env import LacnetEnv


def _run(name, engine, slots, scheme="greedy", seed=0, extra=()):
    sc = load_scenario(name, [f'trust.engine="{engine}"', f"sim.slots={slots}", *extra])
    env = LacnetEnv(sc, seed=seed)
    env.reset_arrays(seed)
    s = make_scheme(scheme)
    s.reset(env, seed)
    for _ in range(slots):
        env.step_arrays(*s.act(env.observations, env.action_mask))
    return env


def test_reputation_changes_only_through_committed_blocks():
    sc = load_scenario("baseline", ['trust.engine="pbft"', "sim.slots=10"])
    env = LacnetEnv(sc, seed=1)
    env.reset_arrays(1)
    s = make_scheme("greedy")
    s.reset(env, 1)
    r0 = env.chain.score.copy()
    env.step_arrays(*s.act(env.observations, env.action_mask))  # t = 2.5 s: one block at 2 s
    # the first block carries only commitments (records wait for them): nothing rated yet
    np.testing.assert_array_equal(env.chain.score, r0)
    assert env.chain.layer.totals["blocks"] >= 1
    for _ in range(4):
        env.step_arrays(*s.act(env.observations, env.action_mask))
    assert not np.array_equal(env.chain.score, r0)
    out = env.summary()
    assert out["engine"] == "pbft" and out["txs"] > 0 and out["consensus_msgs"] > out["txs"]
    assert out["energy_bc_j"] > 0.0
    # forged Sybil records are rejected by membership, one per Byzantine node and slot
    assert out["sybil_attempts"] == 2 * 5 and out["rejected"] >= out["sybil_attempts"]
    assert env.chain.layer.verify().ok


@pytest.mark.parametrize("name", ["baseline", "high_threat"])
def test_greedy_isolates_every_malicious_node_closed_form(name):
    env = _run(name, "closed_form", 300)
    rep = env.chain.score[: env.n]
    mal = env.adv.malicious
    assert rep[mal].max() < rep[~mal].min(), (rep[mal], rep[~mal].min())


def test_greedy_isolates_every_malicious_node_pbft():
    env = _run("baseline", "pbft", 160)
    rep = env.chain.score[: env.n]
    mal = env.adv.malicious
    assert rep[mal].max() < rep[~mal].min(), (rep[mal], rep[~mal].min())


@pytest.mark.slow
def test_greedy_isolates_every_malicious_node_pbft_high_threat():
    env = _run("high_threat", "pbft", 300)
    rep = env.chain.score[: env.n]
    mal = env.adv.malicious
    assert rep[mal].max() < rep[~mal].min(), (rep[mal], rep[~mal].min())


@pytest.mark.parametrize("engine", ["pbft", "closed_form"])
def test_free_riders_are_caught_by_the_commitment_audit(engine):
    # selfish nodes commit to their allocated CPU and then run at 10 % of it; both engines run
    # the same contract and audit
    env = _run(
        "baseline",
        engine,
        80,
        extra=["adversary.byzantine_fraction=0.0", "adversary.selfish_fraction=0.1"],
    )
    rep = env.chain.score[: env.n]
    selfish = env.adv.malicious
    assert selfish.sum() == 2
    assert env.summary()["audit_lies"] > 0
    assert rep[selfish].max() < rep[~selfish].min()


def _offloads(task_ids, req, prov):
    k = len(task_ids)
    return Offloads(
        task_id=np.array(task_ids),
        requester=np.full(k, req),
        provider=np.full(k, prov),
        cycles=np.full(k, 1.5e9),
        price=np.full(k, 1.5),
        f_commit_hz=np.full(k, 1.5e9),
        p_tx_w=np.full(k, 0.1),
    )


def test_closed_form_runs_the_contract_at_block_boundaries_by_hand():
    """Two tasks of requester 0 on provider 1, decided in slot 0: a success released at 1.0 s,
    a tampered result at 1.5 s. The commitments execute in the block at 2 s, the records (after
    their commitments' block) in the block at 4 s, in release order. The tamper is an ordinary
    failure (F = 0) weighted by the requester's credibility w = R_0 / max R, as on chain."""
    cfg = TrustConfig()
    ch = ClosedFormChain(3, 3, cfg, CommsConfig())
    off = _offloads([10, 11], 0, 1)
    ch.commit(0, off)
    outcomes = Outcomes(
        time_s=np.array([1.0, 1.5]),
        ok=np.array([True, False]),
        deadline_met=np.array([True, True]),
        hash_ok=np.array([True, False]),
        t_compute_s=np.array([1.0, 1.0]),
    )
    ch.submit(0, off, outcomes)
    ch.advance(2.5, None, None)  # block at 2 s: commitments only
    assert ch.score[1] == pytest.approx(0.5, abs=1e-15)
    ch.advance(5.0, None, None)  # block at 4 s: both records
    s, l = 0.7 * 0.5 + 0.3, 0.95 * 0.5 + 0.05  # the success: 0.65, 0.525
    w = 0.5 / (0.4 * s + 0.6 * l)  # requester 0 at R_init against provider 1's 0.575
    s, l = (1 - 0.3 * w) * s, (1 - 0.05 * w) * l
    assert ch.score[1] == pytest.approx(0.4 * s + 0.6 * l, abs=1e-12)
    assert ch.stats()["audit_lies"] == 0 and ch.stats()["blocks"] == 2


def test_run_ledger_file_verifies(tmp_path, cli):
    db = tmp_path / "run.db"
    r = cli("run", "--slots", "12", "--ledger", str(db), "--json")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert {"blocks", "txs", "consensus_msgs", "view_changes"} <= set(out)
    v = cli("ledger", "verify", str(db))
    assert v.returncode == 0, v.stdout + v.stderr
    assert f"{out['blocks']} blocks" in v.stdout
    again = cli("run", "--slots", "2", "--ledger", str(db))
    assert again.returncode == 2 and "file exists" in again.stderr


def test_closed_form_and_pbft_agree_on_the_order_of_overhead():
    a = _run("baseline", "closed_form", 20).summary()
    b = _run("baseline", "pbft", 20).summary()
    # both charge about a millisecond of T_BC and well under a joule per task: at the A2A
    # rates of the scenario (≥ 94 Mbit/s within range at 0.1 W, 20 MHz) a 4-7 node block of
    # a few kB serialises in 0.1-10 ms (the empty-block case is derived in test_trust_layer)
    assert b["t_bc_s_last"] is not None and 1e-4 < b["t_bc_s_last"] < 1e-2
    assert abs(a["tcr"] - b["tcr"]) < 0.1
    assert b["energy_bc_j"] / b["tasks"] < 1.0


def test_no_torch_or_rerun_in_a_pbft_run():
    code = (
        "import sys; from skyfleet.commands.run import main; import argparse\n"
        "from skyfleet.cli import build_parser\n"
        "a = build_parser('run').parse_args(['run', '--slots', '2', '--json'])\n"
        "import io, contextlib\n"
        "with contextlib.redirect_stdout(io.StringIO()): main(a)\n"
        "print(sorted(m for m in sys.modules if m.split('.')[0] in ('torch', 'rerun')))"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip().splitlines()[-1] == "[]"


def test_a_partitioned_swarm_keeps_a_valid_ledger(tmp_path):
    """A short A2A range splits the swarm: sides run their own consensus and merge on heal."""
    db = tmp_path / "p.db"
    sc = load_scenario(
        "baseline", ['trust.engine="pbft"', "sim.slots=40", "comms.a2a_range_m=700.0", "n_uav=12"]
    )
    env = LacnetEnv(sc, seed=2, ledger_path=str(db))
    env.reset_arrays(2)
    s = make_scheme("random")
    s.reset(env, 2)
    for _ in range(40):
        env.step_arrays(*s.act(env.observations, env.action_mask))
    out = env.summary()
    assert out["partitions"] > 0
    assert env.chain.layer.verify().ok


def test_closed_form_t_bc_and_e_bc_are_eqs_15_and_16_by_hand():
    """N_s = 3f+1 = 4 messages of S_msg = 128 B at P = 0.1 W over R = 50 Mbit/s, with the outage
    of Eq. 15 (Rician K = 20 dB: P_out is the non-central χ² CDF of 2(K+1)γ_th/γ̄ with 2 degrees
    of freedom and non-centrality 2K), plus E_validation = 2 mJ; T_BC = 8·S_tx / R / (1 − P_out)."""
    from scipy.stats import ncx2

    cfg, comms = TrustConfig(), CommsConfig()
    ch = ClosedFormChain(3, 3, cfg, comms)
    snr = np.array([0.03, 0.04, 1.0])
    rate = np.full(3, 50e6)
    t_bc, e_bc = ch.task_overhead(snr, np.full(3, 0.1), rate)
    k = 10 ** (comms.k_a2a_db / 10)
    g_th = 2 ** (cfg.r_min_bps / comms.bandwidth_hz) - 1
    p_out = ncx2.cdf(2 * (k + 1) * g_th / snr, 2, 2 * k)
    assert comms.k_a2a_db == 20.0 and cfg.msg_size_bytes == 128 and cfg.tx_size_bytes == 256
    e_hand = 0.002 + 4 * 0.1 * (8 * 128 / 50e6) / (1 - p_out)
    t_hand = 8 * 256 / 50e6 / (1 - p_out)
    np.testing.assert_allclose(e_bc, e_hand, rtol=1e-9)
    np.testing.assert_allclose(t_bc, t_hand, rtol=1e-9)
    assert p_out[0] > 0.8 and 0.1 < p_out[1] < 0.3 and p_out[2] < 1e-20  # across the curve


@pytest.mark.parametrize("compiled", [True, False], ids=["compiled", "python"])
def test_model_feed_rates_as_the_contract_does_on_the_same_records(compiled, monkeypatch):
    """The model engines apply the contract's rating rule to each record's fields without
    building transactions: fed the same commitments and records (successes, failures, tampers
    and free-riders whose observed speed is far below their commitment), the contract and the
    no-chain feed end with the same reputations, bit for bit, and the same lie count — with
    the ratings compiled (where numba is there) and run in Python."""
    from skyfleet.lacnet import kernels
    from skyfleet.lacnet.chain import NoChain, commitment_tx, offload_record
    from skyfleet.trust.contract import ReputationContract

    if compiled and kernels.rate is None:
        pytest.skip("compiled loops are off")
    if not compiled:
        monkeypatch.setattr(kernels, "rate", None)

    cfg = TrustConfig()
    n = 6
    rng = np.random.default_rng(5)
    feed = NoChain(n, n, cfg)
    contract = ReputationContract(n, cfg)
    seq = 0
    for slot in range(40):
        k = 8
        req = rng.integers(0, n, k)
        prov = (req + rng.integers(1, n, k)) % n  # never the requester itself
        off = Offloads(
            task_id=seq + np.arange(k),
            requester=req,
            provider=prov,
            cycles=np.full(k, 1.5e9),
            price=np.full(k, 1.5),
            f_commit_hz=np.full(k, 1.5e9),
            p_tx_w=np.full(k, 0.1),
        )
        seq += k
        tampered = rng.random(k) < 0.2
        ok = ~tampered & (rng.random(k) < 0.7)
        slow = rng.random(k) < 0.3  # a free-rider: the result came 5× slower than committed
        out = Outcomes(
            time_s=slot * 2.5 + rng.random(k),
            ok=ok,
            deadline_met=ok | tampered,
            hash_ok=~tampered,
            t_compute_s=np.where(ok, np.where(slow, 5.0, 1.0), 0.0),
        )
        feed.commit(slot, off)
        feed.submit(slot, off, out)
        feed.advance((slot + 1) * 2.5, None, None)
        txs = [commitment_tx(slot, off, j, bytes(16)) for j in range(k)]
        order = np.argsort(out.time_s, kind="stable")
        for j in order.tolist():
            result = bytes(32) if out.hash_ok[j] else b"\xff" * 32
            txs.append(offload_record(slot, off, out, j, result, bytes(16)))
        contract.execute(txs)
    assert contract.totals.lies > 0
    np.testing.assert_array_equal(feed.score, contract.score)
    assert feed.stats()["audit_lies"] == contract.totals.lies
