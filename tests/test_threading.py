"""Threading: the layer and wait policy chosen at import, the thread tuner, flat memory."""

import json
import os
import subprocess
import sys

import numba
import psutil
import pytest
from test_engine import settling_silo

import siloflow as sf
from siloflow._threading import ENDLESS_SPIN, SPIN, available_cores, cgroup_cpu_limit, spin_from_environment
from siloflow.engine.tuning import (EXPLOIT_SECONDS, MAX_EXPLOIT_SECONDS, MIN_TRIAL_STEPS, PASSES, ThreadTuner,
                                    candidate_counts)


def drive(tuner, rate, n, wall_seconds, chunk=1000, start=0.0):
    """Step a simulated system whose speed with t threads at wall time s is rate(t, s) particle-
    steps/s, in calls of ``chunk`` steps, from wall time ``start`` to ``wall_seconds``; returns
    (steps by thread count, steps)."""
    clock, by_threads, steps = start, {}, 0
    while clock < wall_seconds:
        left = chunk
        while left:
            threads, segment = tuner.plan(n)
            done = min(segment, left)
            seconds = done * n / rate(threads, clock)
            tuner.record(done, done * n, seconds)
            clock += seconds
            by_threads[threads] = by_threads.get(threads, 0) + done
            steps += done
            left -= done
    return by_threads, steps


def test_candidate_counts():
    assert candidate_counts(1) == (1,)
    assert candidate_counts(2) == (1, 2)
    assert candidate_counts(6) == (1, 2, 4, 6)
    assert candidate_counts(16) == (1, 2, 4, 8, 16)


@pytest.mark.parametrize("faster", [1, 2])
def test_tuner_runs_on_the_faster_count_at_a_small_cost(faster):
    rates = {faster: 6e6, 3 - faster: 3.5e6}
    by_threads, steps = drive(ThreadTuner(2), lambda t, s: rates[t], 2000, 300.0)
    assert by_threads[faster] / steps > 0.97
    ideal = steps * 2000 / 6e6
    assert 300.0 / ideal < 1.03  # trials of the slower count cost < 3 %


def test_a_pathologically_slow_count_costs_little():
    """Two threads 70 times slower than one (a misbehaving layer): the run stays near one thread's speed."""
    rates = {1: 5.5e6, 2: 5.5e6 / 70}
    by_threads, steps = drive(ThreadTuner(2), lambda t, s: rates[t], 2000, 600.0)
    assert steps * 2000 / 5.5e6 > 0.9 * 600.0


def test_tuner_follows_a_change_of_conditions():
    """A competing process appears after 100 s (two threads become slower than one), leaves at 300 s."""
    def rate(t, s):
        crowded = 100.0 <= s < 300.0
        return {1: 4e6, 2: 2e6 if crowded else 7e6}[t]

    tuner = ThreadTuner(2)
    drive(tuner, rate, 20000, 100.0)
    assert tuner.best == 2
    switched = 100.0 + 2 * MAX_EXPLOIT_SECONDS + 10
    drive(tuner, rate, 20000, switched, start=100.0)
    assert tuner.best == 1
    drive(tuner, rate, 20000, 300.0 + 2 * MAX_EXPLOIT_SECONDS + 10, start=switched)
    assert tuner.best == 2


def _two_threads_faster_with_bursts(hit):
    """Rates of a 20,000-particle system (2 threads 7e6, 1 thread 4e6 particle-steps/s) in which
    the segments on 2 threads for which hit(k) is true (k: 0 for the first 2-thread segment, its
    warm-up, 1 for the next …) run 5 times slower (the hypervisor steals the core)."""
    planned = {"k": -1, "segment": None}

    def rate(threads, clock):
        return {1: 4e6, 2: 7e6 / 5 if threads == 2 and hit(planned["k"]) else 7e6}[threads]

    class Counting(ThreadTuner):  # numbers the segments on 2 threads as they start
        def plan(self, n):
            if self._segment is None:
                out = super().plan(n)
                if self._segment.threads == 2:
                    planned["k"] += 1
                return out
            return super().plan(n)

    return Counting(2), rate


def test_a_steal_burst_during_one_trial_does_not_decide():
    """The first counted trial on 2 threads (segment 1, after its warm-up) is slowed 5 times: the
    fastest of the round's three trials decides, so the tuner stays on 2 threads."""
    tuner, rate = _two_threads_faster_with_bursts(lambda k: k == 1)
    by_threads, steps = drive(tuner, rate, 20000, 2.0, chunk=1)
    assert tuner.best == 2 and not tuner._round  # the first round is over and kept 2
    by_threads, steps = drive(tuner, rate, 20000, 60.0, chunk=100, start=2.0)
    assert tuner.best == 2 and by_threads[2] / steps > 0.95


def test_an_unlucky_round_is_not_final():
    """Every 2-thread trial of the first round is slowed 5 times: the tuner moves to 1 thread, and
    the next round, EXPLOIT_SECONDS later, moves it back."""
    tuner, rate = _two_threads_faster_with_bursts(lambda k: k <= PASSES)
    drive(tuner, rate, 20000, 2.0, chunk=1)
    assert tuner.best == 1
    by_threads, steps = drive(tuner, rate, 20000, 60.0, chunk=100, start=2.0)
    assert tuner.best == 2 and by_threads[2] / steps > 0.9


def test_tuner_keeps_all_cores_when_there_is_no_clear_winner():
    tuner = ThreadTuner(2)
    by_threads, steps = drive(tuner, lambda t, s: 5e6 if t == 2 else 5.1e6, 2000, 200.0)
    assert tuner.best == 2 and by_threads[2] / steps > 0.9


def test_one_core_means_no_trials():
    """One core leaves nothing to compare: no warm-up, no trials, only exploitation segments, each
    (after the first, before any rate is known) EXPLOIT_SECONDS long."""
    segments = []

    class Recording(ThreadTuner):  # keeps every segment as it starts
        def plan(self, n):
            starts = self._segment is None
            out = super().plan(n)
            if starts:
                segments.append(self._segment)
            return out

    rate, n = 5e6, 2000
    by_threads, steps = drive(Recording(1), lambda t, s: rate, n, 20.0)
    assert list(by_threads) == [1]
    assert [s.trial for s in segments] == [False] * len(segments)
    assert segments[0].steps == MIN_TRIAL_STEPS
    assert [s.steps for s in segments[1:]] == [int(EXPLOIT_SECONDS * rate / n)] * (len(segments) - 1)
    assert steps > 0.99 * 20.0 * rate / n


def test_resident_memory_stays_flat_on_all_threads(rng):
    """20,000 steps on every core: after the first 1,000 the resident size grows by < 5 MiB (Numba's
    TBB layer grew ~30 KB per step on some hosts)."""
    engine = settling_silo(rng, n=300, threads=available_cores())
    process = psutil.Process()
    engine.step(1000)
    before = process.memory_info().rss
    for _ in range(19):
        engine.step(1000)
    grown = (process.memory_info().rss - before) / 2**20
    assert engine.steps == 20000 and engine.n == 300
    assert grown < 5.0, f"resident memory grew by {grown:.1f} MiB"


def _info_in_fresh_process(**env):
    clean = {k: v for k, v in os.environ.items()
             if k not in ("NUMBA_THREADING_LAYER", "NUMBA_THREADING_LAYER_PRIORITY", "OMP_WAIT_POLICY",
                          "GOMP_SPINCOUNT")}
    code = ("import json, os, siloflow; "
            "print(json.dumps(dict(siloflow.threading_info(), env=os.environ.get('OMP_WAIT_POLICY'), "
            "spin_env=os.environ.get('GOMP_SPINCOUNT'))))")
    out = subprocess.run([sys.executable, "-c", code], env={**clean, **env}, capture_output=True, text=True,
                         timeout=120, check=True)
    return json.loads(out.stdout.splitlines()[-1])


def test_default_layer_is_openmp_with_a_bounded_spin_and_leaves_the_environment_alone():
    try:
        from numba.np.ufunc import omppool  # noqa: F401
    except ImportError:
        expected = "workqueue"
    else:
        expected = "omp"
    info = _info_in_fresh_process()
    assert info["layer"] == expected
    if expected == "omp":
        assert info["wait_policy"] == f"passive after {SPIN} polls"
    assert info["barrier_spin"] == SPIN
    assert info["env"] is None and info["spin_env"] is None  # children of the process do not inherit them
    assert info["cores"] == available_cores()


def test_the_users_layer_and_wait_policy_win():
    info = _info_in_fresh_process(NUMBA_THREADING_LAYER="workqueue")
    assert info["layer"] == "workqueue"
    info = _info_in_fresh_process(OMP_WAIT_POLICY="active")
    assert info["barrier_spin"] == ENDLESS_SPIN
    if info["layer"] == "omp":
        assert info["wait_policy"] == "OMP_WAIT_POLICY=active" and info["env"] == "active"
    info = _info_in_fresh_process(GOMP_SPINCOUNT="10k")
    assert info["barrier_spin"] == 10_000 and info["spin_env"] == "10k"


def test_barrier_spin_follows_the_users_wait():
    assert spin_from_environment({}) == SPIN
    assert spin_from_environment({"OMP_WAIT_POLICY": "passive"}) == 0
    assert spin_from_environment({"OMP_WAIT_POLICY": "ACTIVE"}) == ENDLESS_SPIN
    assert spin_from_environment({"OMP_WAIT_POLICY": "passive", "GOMP_SPINCOUNT": "300"}) == 300
    assert spin_from_environment({"GOMP_SPINCOUNT": "2M"}) == 2_000_000
    assert spin_from_environment({"GOMP_SPINCOUNT": "infinite"}) == ENDLESS_SPIN


def test_cgroup_cpu_quota(tmp_path):
    assert cgroup_cpu_limit(tmp_path) is None
    (tmp_path / "cpu.max").write_text("max 100000\n")
    assert cgroup_cpu_limit(tmp_path) is None
    (tmp_path / "cpu.max").write_text("150000 100000\n")
    assert cgroup_cpu_limit(tmp_path) == 1.5
    (tmp_path / "cpu.max").unlink()
    (tmp_path / "cpu").mkdir()
    (tmp_path / "cpu" / "cpu.cfs_quota_us").write_text("-1\n")
    (tmp_path / "cpu" / "cpu.cfs_period_us").write_text("100000\n")
    assert cgroup_cpu_limit(tmp_path) is None
    (tmp_path / "cpu" / "cpu.cfs_quota_us").write_text("200000\n")
    assert cgroup_cpu_limit(tmp_path) == 2.0


def test_fixed_threads_are_checked(rng):
    with pytest.raises(ValueError, match="threads = 0"):
        settling_silo(rng, n=20, threads=0)
    with pytest.raises(ValueError, match=f"threads = {numba.config.NUMBA_NUM_THREADS + 1}"):
        settling_silo(rng, n=20, threads=numba.config.NUMBA_NUM_THREADS + 1)
    engine = settling_silo(rng, n=20, threads=1)
    engine.step(5)
    assert engine.threads_used == 1 and engine.thread_steps == {1: 5}


def test_machine_info_names_the_layer():
    out = subprocess.run([sys.executable, "-m", "siloflow.cli", "info"], capture_output=True, text=True,
                         timeout=120, check=True).stdout
    assert f"threading  {sf.threading_info()['layer']} layer" in out
    assert f"CPU        {available_cores()} cores" in out
