"""The FIFO CPUs compiled (`kernels.fifo_walk`, what `schedule_fifo` runs where numba is there)
and served in numpy rounds (`offloading._schedule_rounds`, what it runs on a batch of fleets
without numba) give the Python walk's schedule bit for bit."""

import os
import subprocess
import sys

import numpy as np
import pytest

from skyfleet.jit import JIT_ENV
from skyfleet.lacnet import kernels, offloading
from skyfleet.lacnet.offloading import ROUNDS_MIN_JOBS, _schedule_rounds, schedule_fifo


def _schedule_walk(**kw):
    """`schedule_fifo` as the walk in Python scalars, whatever the number of jobs."""
    saved, offloading.ROUNDS_MIN_JOBS = offloading.ROUNDS_MIN_JOBS, 1 << 62
    jit, kernels.fifo_walk = kernels.fifo_walk, None
    try:
        return schedule_fifo(**kw)
    finally:
        offloading.ROUNDS_MIN_JOBS = saved
        kernels.fifo_walk = jit


def _assert_same(walk, other, b_walk, b_other):
    for name in walk.__dataclass_fields__:
        a, b = getattr(walk, name), getattr(other, name)
        assert a.dtype == b.dtype, name
        np.testing.assert_array_equal(a, b, err_msg=name)
    np.testing.assert_array_equal(b_walk, b_other)


def _jobs(rng: np.random.Generator, j: int, cpus: int, ties: bool) -> dict:
    arrival = rng.uniform(0.0, 2.0, j)
    if ties:  # many equal arrivals, so the (arrival, CPU, index) tie rule decides the order
        arrival = np.round(arrival, 1)
    deadline = arrival + rng.uniform(0.05, 3.0, j)
    deadline[rng.random(j) < 0.1] = np.inf
    return {
        "provider": rng.integers(0, cpus, j),
        "arrival_s": arrival,
        "cycles": rng.uniform(0.1e9, 2e9, j),
        "f_hz": rng.uniform(0.5e9, 3e9, j),
        "deadline_abs_s": deadline,
        "busy_until_s": rng.uniform(0.0, 1.5, cpus),
        "admission": rng.random(j) < 0.7,
        "fallback_cpu": rng.integers(0, cpus, j),
        "fallback_f_hz": rng.uniform(0.5e9, 3e9, j),
        "fallback_delay_s": 1e-3,
    }


def _both(kw: dict):
    b_walk, b_rounds = kw["busy_until_s"].copy(), kw["busy_until_s"].copy()
    walk = _schedule_walk(**{**kw, "busy_until_s": b_walk})
    rounds = _schedule_rounds(**{**kw, "busy_until_s": b_rounds})
    return walk, rounds, b_walk, b_rounds


@pytest.mark.parametrize("seed", range(12))
def test_rounds_equal_the_walk_bit_for_bit(seed):
    rng = np.random.default_rng(seed)
    j, cpus = int(rng.integers(1, 400)), int(rng.integers(1, 40))
    kw = _jobs(rng, j, cpus, ties=seed % 2 == 0)
    _assert_same(*_both(kw))


needs_numba = pytest.mark.skipif(kernels.fifo_walk is None, reason="compiled loops are off")


@needs_numba
@pytest.mark.parametrize("seed", range(12))
def test_the_compiled_walk_equals_the_walk_bit_for_bit(seed):
    rng = np.random.default_rng(100 + seed)
    j, cpus = int(rng.integers(1, 400)), int(rng.integers(1, 40))
    kw = _jobs(rng, j, cpus, ties=seed % 2 == 0)
    if seed % 3 == 0:  # no admission control, no fallback arrays (their defaults)
        kw = {**kw, "admission": None, "fallback_cpu": None, "fallback_f_hz": None}
    b_walk, b_jit = kw["busy_until_s"].copy(), kw["busy_until_s"].copy()
    walk = _schedule_walk(**{**kw, "busy_until_s": b_walk})
    jit = schedule_fifo(**{**kw, "busy_until_s": b_jit})
    _assert_same(walk, jit, b_walk, b_jit)


def test_rounds_follow_a_chain_of_declines():
    # CPU 0 is busy until 10 s; job 0 (admission) is declined there and falls back to CPU 1,
    # where it delays job 1 (arriving 0.5 s later, admission), which no longer fits and falls
    # back to CPU 2, where it delays job 2 past its deadline (no admission: it is aborted).
    kw = {
        "provider": np.array([0, 1, 2]),
        "arrival_s": np.array([0.0, 0.5, 1.0]),
        "cycles": np.array([1e9, 1e9, 1e9]),
        "f_hz": np.array([1e9, 1e9, 1e9]),
        "deadline_abs_s": np.array([3.0, 2.0, 2.2]),
        "busy_until_s": np.array([10.0, 0.0, 0.0]),
        "admission": np.array([True, True, False]),
        "fallback_cpu": np.array([1, 2, 2]),
        "fallback_f_hz": np.array([1e9, 1e9, 1e9]),
        "fallback_delay_s": 1e-3,
    }
    walk, rounds, b_walk, b_rounds = _both(kw)
    # by hand: job 0 runs on CPU 1 from 0.001 to 1.001; job 1 would end at 2.001 > 2.0 on
    # CPU 1, so it falls back to CPU 2 at 0.501 and runs to 1.501; job 2 waits until 1.501
    # and is cut at its deadline 2.2 after 0.699 s of work
    np.testing.assert_array_equal(rounds.declined, [True, True, False])
    np.testing.assert_allclose(rounds.start_s, [0.001, 0.501, 1.501])
    np.testing.assert_allclose(rounds.cycles_done, [1e9, 1e9, 0.699e9])
    np.testing.assert_array_equal(rounds.cpu, [1, 2, 2])
    np.testing.assert_array_equal(rounds.on_time, [True, True, False])
    np.testing.assert_allclose(b_rounds, [10.0, 1.001, 2.2])
    _assert_same(walk, rounds, b_walk, b_rounds)
    if kernels.fifo_walk is not None:  # and compiled
        b_jit = kw["busy_until_s"].copy()
        _assert_same(walk, schedule_fifo(**{**kw, "busy_until_s": b_jit}), b_walk, b_jit)


def test_schedule_fifo_runs_rounds_on_a_batch(monkeypatch):
    rng = np.random.default_rng(7)
    kw = _jobs(rng, ROUNDS_MIN_JOBS + 5, 30, ties=False)
    monkeypatch.setattr(kernels, "fifo_walk", None)  # without numba
    calls = []
    real = offloading._schedule_rounds
    monkeypatch.setattr(offloading, "_schedule_rounds", lambda *a: calls.append(1) or real(*a))
    got = schedule_fifo(**{**kw, "busy_until_s": kw["busy_until_s"].copy()})
    walk = _schedule_walk(**{**kw, "busy_until_s": kw["busy_until_s"].copy()})
    assert calls == [1]
    np.testing.assert_array_equal(got.finish_s, walk.finish_s)


def test_skyfleet_jit_0_turns_the_compiled_loops_off():
    code = "from skyfleet.lacnet import kernels as k; print(k.fifo_walk is None, k.rate is None)"
    env = {**os.environ, JIT_ENV: "0"}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["True", "True"]
