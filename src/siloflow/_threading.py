"""Numba's threading layer, its wait policy and the cores the CPU kernels may use, fixed at import.

Measured on 2-core x86_64 VMs (docs/performance.md, ``benchmarks/threading_layers.py``):

* **Layer: OpenMP, else workqueue; TBB only when nothing else loads.** On some hosts Numba's TBB
  layer ran every parallel kernel up to 70 times slower than one thread, its resident memory
  grew by ~30 KB per time step and processes spun for minutes in its finalisation; OpenMP did
  none of this on either host measured. workqueue, always built into Numba, is the fallback where libgomp is missing.
* **Wait: a bounded spin, then sleep.** A thread that waits (at a barrier between the phases of
  a step, :mod:`siloflow.engine.barrier`, or for libgomp's next parallel region) polls
  :data:`BARRIER_SPIN` times (tens of microseconds), then sleeps on a futex. Spinning without
  a bound collapses next to another CPU-bound process (two spinning threads kept 27–29 % of their
  speed alone: the scheduler time-slices a spinner like any busy process, so every barrier
  waits for a descheduled partner); sleeping at once costs a wake-up (~10 µs, up to a
  scheduler's time slice on a VM) at every barrier. libgomp gets the same bound
  (``OMP_WAIT_POLICY=passive`` with ``GOMP_SPINCOUNT``).
* The thread count of an engine is chosen while it runs (:mod:`siloflow.engine.tuning`).

What the user sets wins: ``NUMBA_THREADING_LAYER``, ``NUMBA_THREADING_LAYER_PRIORITY``,
``OMP_WAIT_POLICY``, ``GOMP_SPINCOUNT`` and ``NUMBA_NUM_THREADS`` are left alone, and the
barrier follows the user's wait (``GOMP_SPINCOUNT``'s count; no spin for ``passive``, no
sleep for ``active``). The CPU kernels run a thread's share of a step between barriers, so they
need every thread of a region at once: under TBB, whose tasks need not all run at once, they use
one thread. The threads
are launched here, before anything else can launch them with other settings, and the
environment is restored afterwards (child processes do not inherit the wait policy).
"""

from __future__ import annotations

import functools
import math
import os
from pathlib import Path

import numba
from numba.np.ufunc import parallel as _parallel

PRIORITY = ["omp", "workqueue", "tbb"]
WAIT_POLICY = "passive"
SPIN = 2000  # polls before a waiting thread sleeps (~30 µs here; docs/performance.md)
ENDLESS_SPIN = 2**62
_SUFFIX = {"k": 10**3, "m": 10**6, "g": 10**9, "t": 10**12}
_USER_LAYER = ("NUMBA_THREADING_LAYER", "NUMBA_THREADING_LAYER_PRIORITY")
_USER_WAIT = ("OMP_WAIT_POLICY", "GOMP_SPINCOUNT")


def _libgomp_loaded() -> bool:
    try:
        return "libgomp" in Path("/proc/self/maps").read_text()
    except OSError:
        return False


def cgroup_cpu_limit(root: str | Path = "/sys/fs/cgroup") -> float | None:
    """The CPU quota of this process's cgroup in cores (a container started with ``--cpus 2``
    gives 2.0), or None when there is none or it cannot be read (cgroup v2 ``cpu.max``, v1
    ``cpu.cfs_quota_us`` / ``cpu.cfs_period_us``)."""
    root = Path(root)
    try:
        quota, period = (root / "cpu.max").read_text().split()[:2]
        return None if quota == "max" else int(quota) / int(period)
    except (OSError, ValueError):
        pass
    try:
        quota = int((root / "cpu" / "cpu.cfs_quota_us").read_text())
        period = int((root / "cpu" / "cpu.cfs_period_us").read_text())
        return quota / period if quota > 0 and period > 0 else None
    except (OSError, ValueError):
        return None


@functools.cache
def available_cores() -> int:
    """Threads worth running: Numba's thread count (the CPUs this process may run on, or
    ``NUMBA_NUM_THREADS``), capped by the cgroup's CPU quota (read once per process); 1 under
    TBB (see the module's docstring)."""
    if numba.threading_layer() == "tbb":
        return 1
    cores = numba.config.NUMBA_NUM_THREADS
    limit = cgroup_cpu_limit()
    if limit is not None:
        cores = min(cores, max(1, math.ceil(limit)))
    return cores


def spin_from_environment(environ) -> int:
    """The barrier's polls before sleeping: the user's ``GOMP_SPINCOUNT`` (a count, with libgomp's
    suffixes k, M, G, T, or "infinite"), else none for ``OMP_WAIT_POLICY=passive`` and no end for
    ``active``, else :data:`SPIN`."""
    count = environ.get("GOMP_SPINCOUNT", "").strip().lower()
    if count in ("infinite", "infinity"):
        return ENDLESS_SPIN
    if count:
        try:
            return min(int(float(count[:-1]) * _SUFFIX[count[-1]]) if count[-1] in _SUFFIX else int(count),
                       ENDLESS_SPIN)
        except ValueError:
            pass
    policy = environ.get("OMP_WAIT_POLICY", "").strip().lower()
    return {"passive": 0, "active": ENDLESS_SPIN}.get(policy, SPIN)


def _configure() -> str:
    """Launch Numba's threads with siloflow's layer and wait policy; returns the wait policy."""
    if _parallel._is_initialized:
        return "unknown (threads launched before siloflow was imported)"
    if not any(name in os.environ for name in _USER_LAYER):
        numba.config.THREADING_LAYER_PRIORITY = PRIORITY
    user_wait = [f"{name}={os.environ[name]}" for name in _USER_WAIT if name in os.environ]
    if user_wait:
        wait = ", ".join(user_wait)
    else:
        wait = f"{WAIT_POLICY} after {SPIN} polls"
        if _libgomp_loaded():  # by another library: if Numba shares that copy, it keeps its own policy
            wait += " (asked for after a libgomp was loaded; if Numba uses that one, libgomp's default)"
        os.environ["OMP_WAIT_POLICY"] = WAIT_POLICY  # libgomp reads them when it loads, just below
        os.environ["GOMP_SPINCOUNT"] = str(SPIN)
    try:
        _parallel._launch_threads()
    except ValueError as error:  # only a layer the user named can fail to load
        asked = ", ".join(f"{name}={os.environ[name]}" for name in _USER_LAYER if name in os.environ)
        hint = " ".join(str(error).split())
        raise RuntimeError(f"siloflow: Numba's threading layer could not be loaded with {asked}: {hint}") from None
    finally:
        if not user_wait:
            del os.environ["OMP_WAIT_POLICY"], os.environ["GOMP_SPINCOUNT"]
    numba.set_num_threads(available_cores())
    return wait


_WAIT = _configure()
BARRIER_SPIN = spin_from_environment(os.environ)


def threading_info() -> dict:
    """The threading layer in use, its wait policy between parallel regions (meaningful for
    "omp"), the polls of the barrier inside them before a thread sleeps, the cores the kernels
    may use and Numba's thread pool size."""
    layer = numba.threading_layer()
    wait = {"omp": _WAIT, "workqueue": "passive (workqueue's threads sleep)"}.get(layer, f"{layer}'s own")
    return {"layer": layer, "wait_policy": wait, "barrier_spin": BARRIER_SPIN,
            "cores": available_cores(), "numba_threads": numba.config.NUMBA_NUM_THREADS}
