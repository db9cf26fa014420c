"""SS-PBFT against flat PBFT (the same code run as one shard), n = 5…100.

    .venv/bin/python benchmarks/consensus_scaling.py --json [--rounds 3] [--seed 0]

Aircraft are placed uniformly in the paper's 2000 m × 2000 m area at 50-100 m; links come
from the A2A channel (`comms.channel.A2AChannel`: Shannon rate at 0.1 W, Eq. 15 outage against
R_min, ITU-R P.1410 LoS). Each round every aircraft submits one offload (a commitment and a
record), then one block interval of consensus runs. Figures are measured from what the
protocol sent: messages (one per destination, retransmissions counted separately), bytes of
every attempt, commit latency (round start → quorum commit at the last honest member of a
shard, mean over blocks) and radio + validation energy. A printout, never an assert.
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from skyfleet.config import TrustConfig
from skyfleet.trust.audit import CommittedParams
from skyfleet.trust.chain import TrustLayer

P = CommittedParams(1.5e9, 0.1)


def run(n: int, flat: bool, rounds: int, seed: int) -> dict:
    rng = np.random.default_rng([seed, n])
    layer = TrustLayer(n, TrustConfig(), seed=seed, flat=flat)
    blocks = msgs = nbytes = txs = 0
    energy = 0.0
    lat: list[float] = []
    shards = []
    task = 0
    for r in range(rounds):
        pos = np.c_[rng.uniform(0, 2000, (n, 2)), rng.uniform(50, 100, n)]
        for req in range(n):
            task += 1
            prov = (req + 1) % n
            layer.commit_offload(r, req, prov, task, 1.0, P, bytes(16))
            layer.record_offload(
                r,
                req,
                prov,
                task,
                1.0,
                result_hash=bytes(32),
                success=True,
                deadline_met=True,
                hash_ok=True,
                params=P,
                salt=bytes(16),
                cycles=1.5e9,
                t_compute_s=1.0,
            )
        rep = layer.step(2.0 * r, pos)
        blocks += len(rep.blocks)
        msgs += rep.msgs
        nbytes += rep.bytes
        txs += rep.txs_committed
        energy += float(rep.e_bc_j.sum())
        lat += rep.commit_latency_s
        shards.append(len(rep.shards))
    b = max(blocks, 1)
    return {
        "shards": float(np.mean(shards)),
        "msgs_per_block": msgs / b,
        "bytes_per_block": nbytes / b,
        "commit_latency_s": float(np.mean(lat)) if lat else float("nan"),
        "energy_j": energy / b,
        "msgs_per_tx": msgs / max(txs, 1),
        "blocks": blocks,
        "txs": txs,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="print one JSON list of rows")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--n", type=int, nargs="*", default=list(range(5, 101, 5)))
    args = ap.parse_args(argv)
    rows = []
    for n in args.n:
        s = run(n, False, args.rounds, args.seed)
        f = run(n, True, args.rounds, args.seed)
        rows.append(
            {
                "n": n,
                "shards": s["shards"],
                "msgs_per_block": round(s["msgs_per_block"], 1),
                "flat_msgs_per_block": round(f["msgs_per_block"], 1),
                "bytes_per_block": round(s["bytes_per_block"]),
                "commit_latency_s": s["commit_latency_s"],
                "energy_j": s["energy_j"],
                "msgs_per_tx": round(s["msgs_per_tx"], 2),
                "flat_msgs_per_tx": round(f["msgs_per_tx"], 2),
                "flat_bytes_per_block": round(f["bytes_per_block"]),
                "flat_commit_latency_s": f["commit_latency_s"],
                "flat_energy_j": f["energy_j"],
            }
        )
        if not args.json:
            r = rows[-1]
            print(
                f"n={n:3d} shards={r['shards']:.1f} msgs/block {r['msgs_per_block']:8.1f} "
                f"flat {r['flat_msgs_per_block']:9.1f}  ratio "
                f"{r['flat_msgs_per_block'] / max(r['msgs_per_block'], 1):5.1f}x  "
                f"latency {r['commit_latency_s'] * 1e3:.2f} ms",
                flush=True,
            )
    if args.json:
        json.dump(rows, sys.stdout, indent=1)
        print()
    return 0


if __name__ == "__main__":
    sys.exit(main())
