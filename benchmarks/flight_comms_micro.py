"""Micro-benchmarks of the per-slot flight and channel calls (prints figures, asserts nothing).

    .venv/bin/python benchmarks/flight_comms_micro.py [--n 20] [--m 50]

Each figure is the best of 5 repeats of the mean over many calls, in µs per call.
"""

from __future__ import annotations

import argparse
import timeit

import numpy as np

from skyfleet.comms.channel import A2AChannel, A2GChannel, outage_probability, snr_threshold
from skyfleet.config import CommsConfig, FlightConfig
from skyfleet.flight.kinematics import KinematicFleet
from skyfleet.flight.separation import place_initial


def best_us(fn, number: int = 2000, repeat: int = 5) -> float:
    return min(timeit.repeat(fn, number=number, repeat=repeat)) / number * 1e6


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=20)
    ap.add_argument("--m", type=int, default=50)
    args = ap.parse_args()
    n, m = args.n, args.m
    fcfg, ccfg = FlightConfig(), CommsConfig()
    rng = np.random.default_rng(0)

    fleet = KinematicFleet(fcfg, n, 2.0)
    fleet.reset(place_initial(fcfg, n, rng))
    box = rng.uniform(-fcfg.v_max_mps, fcfg.v_max_mps, (4096, n, 2))
    k = [0]

    def step_box() -> None:
        fleet.step(box[k[0] & 4095])
        k[0] += 1

    target = np.array([fcfg.area_x_m / 2, fcfg.area_y_m / 2])

    def step_converge() -> None:
        fleet.step(10.0 * (target - fleet.pos_enu_m[:, :2]))

    a2g, a2a = A2GChannel(ccfg), A2AChannel(ccfg)
    uav = fleet.pos_enu_m.copy()
    dev = rng.uniform(0, fcfg.area_x_m, (m, 2))
    s_g = a2g.sample(uav, dev, rng)
    s_a = a2a.sample(uav, rng)
    p = np.full(n, ccfg.p_tx_max_w)
    th = snr_threshold(1e6, ccfg.bandwidth_hz)
    snr_node = a2a.mean_snr_lin(s_a, p)[np.arange(n), (np.arange(n) + 1) % n]

    rows = [
        (f"fleet.step, uniform box commands (N={n})", best_us(step_box)),
        ("a2g.sample (N×M)", best_us(lambda: a2g.sample(uav, dev, rng))),
        ("a2a.sample (N×N)", best_us(lambda: a2a.sample(uav, rng))),
        ("a2g.rate_bps", best_us(lambda: a2g.rate_bps(s_g))),
        ("a2a.rate_bps", best_us(lambda: a2a.rate_bps(s_a, p))),
        (
            "outage_probability, one link per node (N,)",
            best_us(lambda: outage_probability(a2a.k_lin, snr_node, th)),
        ),
        ("a2a.outage_probability (N×N)", best_us(lambda: a2a.outage_probability(s_a, p, 1e6), 500)),
        ("a2a.los_probability, ITU-R P.1410 (N×N)", best_us(lambda: a2a.los_probability(uav), 500)),
    ]
    # Last: it leaves the fleet jammed in the middle.
    for _ in range(200):
        step_converge()
    rows.append(
        (f"fleet.step, jammed swarm, all steered at one point (N={n})", best_us(step_converge, 500))
    )
    w = max(len(r[0]) for r in rows)
    for name, us in rows:
        print(f"{name:<{w}}  {us:8.1f} µs")
    print(f"{'per-slot channel total (a2g + a2a sample)':<{w}}  {rows[1][1] + rows[2][1]:8.1f} µs")


if __name__ == "__main__":
    main()
