"""The FIFO compute model and the energy formulas, against hand-computed values."""

import numpy as np
import pytest

from skyfleet.lacnet.offloading import computation_energy_j, schedule_fifo, transmission_energy_j


def test_single_job_latency_is_dc_over_f():
    # paper Eq. 9: 1 Mbit at 1000 cycles/bit on 2 GHz -> 0.5 s
    busy = np.zeros(1)
    s = schedule_fifo(
        np.array([0]), np.array([0.0]), np.array([1e9]), np.array([2e9]), np.array([10.0]), busy
    )
    assert s.finish_s[0] == pytest.approx(0.5) and s.on_time[0]
    assert s.cycles_done[0] == pytest.approx(1e9) and busy[0] == pytest.approx(0.5)


def test_fifo_order_wait_and_parallel_cpus():
    # CPU 0 gets jobs at t=0.2 (1 s of work) and t=0.1 (0.5 s); CPU 1 one job at t=0 (2 s).
    busy = np.array([0.0, 0.0])
    s = schedule_fifo(
        provider=np.array([0, 0, 1]),
        arrival_s=np.array([0.2, 0.1, 0.0]),
        cycles=np.array([1e9, 0.5e9, 2e9]),
        f_hz=np.array([1e9, 1e9, 1e9]),
        deadline_abs_s=np.array([5.0, 5.0, 5.0]),
        busy_until_s=busy,
    )
    # the t=0.1 job runs first (0.1 -> 0.6), then the t=0.2 job waits (0.6 -> 1.6)
    np.testing.assert_allclose(s.start_s, [0.6, 0.1, 0.0])
    np.testing.assert_allclose(s.finish_s, [1.6, 0.6, 2.0])
    np.testing.assert_allclose(busy, [1.6, 2.0])


def test_backlog_carries_over_and_idle_gap():
    busy = np.array([3.0])
    s = schedule_fifo(
        np.array([0, 0]),
        np.array([1.0, 10.0]),
        np.array([1e9, 1e9]),
        np.array([1e9, 1e9]),
        np.array([np.inf, np.inf]),
        busy,
    )
    np.testing.assert_allclose(s.start_s, [3.0, 10.0])  # waits for the backlog; then idle
    np.testing.assert_allclose(busy, [11.0])


def test_abandon_and_abort_at_deadline():
    busy = np.array([4.0])
    # job 0 cannot start before its deadline (3 s): abandoned, no CPU used.
    # job 1 starts at 4 s, needs 2 s, deadline 5 s: aborted at 5 s after 1 s of work.
    s = schedule_fifo(
        np.array([0, 0]),
        np.array([0.0, 0.5]),
        np.array([1e9, 2e9]),
        np.array([1e9, 1e9]),
        np.array([3.0, 5.0]),
        busy,
    )
    assert s.cycles_done[0] == 0.0 and not s.on_time[0] and np.isinf(s.finish_s[0])
    assert s.cycles_done[1] == pytest.approx(1e9) and not s.on_time[1]
    assert busy[0] == pytest.approx(5.0)


def test_energy_formulas():
    # Eq. 11: kappa f^2 D C = 1e-27 * (1.5e9)^2 * 1e6 * 1000 = 2.25 J
    assert computation_energy_j(1e-27, np.array([1.5e9]), np.array([1e9]))[0] == pytest.approx(2.25)
    # Eq. 12: 0.1 W for 5 ms = 0.5 mJ
    assert transmission_energy_j(np.array([0.1]), np.array([0.005]))[0] == pytest.approx(5e-4)


def test_many_jobs_match_a_sequential_reference():
    rng = np.random.default_rng(3)
    j, p = 300, 7
    prov = rng.integers(0, p, j)
    arr = rng.uniform(0, 20, j)
    cyc = rng.uniform(1e8, 3e9, j)
    f = rng.uniform(1e9, 2e9, j)
    dl = arr + rng.uniform(0.5, 6, j)
    busy0 = rng.uniform(0, 5, p)
    busy = busy0.copy()
    s = schedule_fifo(prov, arr, cyc, f, dl, busy)
    ref_busy = busy0.copy()
    for k in np.lexsort((arr, prov)):
        st = max(arr[k], ref_busy[prov[k]])
        assert s.start_s[k] == pytest.approx(st)
        if st < dl[k]:
            end = min(st + cyc[k] / f[k], dl[k])
            assert s.cycles_done[k] == pytest.approx((end - st) * f[k])
            ref_busy[prov[k]] = end
        else:
            assert s.cycles_done[k] == 0.0
    np.testing.assert_allclose(busy, ref_busy)


def test_admission_control_declines_what_cannot_finish_and_the_requester_falls_back():
    """Provider CPU 0 is busy until 3 s; a 1 s job (1e9 cycles at 1 GHz) arriving at 0.5 s with
    deadline 2 s would finish at 4 s: an honest provider (admission on) turns it down at once,
    and the job joins the requester's CPU 1 a notice of 0.1 s later at its 2 GHz: 0.6 → 1.1 s.
    Without admission control it waits and finishes late at 4 s."""
    kw = dict(
        provider=np.array([0]),
        arrival_s=np.array([0.5]),
        cycles=np.array([1e9]),
        f_hz=np.array([1e9]),
        deadline_abs_s=np.array([2.0]),
    )
    busy = np.array([3.0, 0.0])
    s = schedule_fifo(
        **kw,
        busy_until_s=busy,
        admission=np.array([True]),
        fallback_cpu=np.array([1]),
        fallback_f_hz=np.array([2e9]),
        fallback_delay_s=0.1,
    )
    assert s.declined[0] and s.cpu[0] == 1
    assert s.start_s[0] == pytest.approx(0.6) and s.finish_s[0] == pytest.approx(1.1)
    assert s.on_time[0] and busy.tolist() == pytest.approx([3.0, 1.1])
    busy = np.array([3.0, 0.0])
    late = schedule_fifo(**kw, busy_until_s=busy, admission=np.array([False]))
    assert not late.declined[0] and late.cpu[0] == 0 and not late.on_time[0]
