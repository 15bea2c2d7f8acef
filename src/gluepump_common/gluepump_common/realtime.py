"""The time base of a line (ROS-free): the stamp of sample k and the sample of a stamp (lockstep
and realtime), when sample k is due in realtime, how late the process was, and what the OS
gives a realtime process.

Sample k of a realtime run is taken at the wall-clock instant ``t0 + k * dt`` and stamped
with it (system clock, ns), however late a process runs: a sample that comes due while the
plant is busy or stalled is stepped when the plant runs again (with the command it holds),
and counted as an overrun; the clock is never slowed to absorb it. ``t0`` lies on the start
grid (a multiple of ``start_grid_ns(dt)``), so every node derives the same ``t0`` from any
early stamp (``run_start_ns``) and stamps its own samples on the same instants.
"""

from __future__ import annotations

import ctypes
import math
import os
import time
from typing import Any

import numpy as np

#: the first stamp a node receives must be within this many samples of the start (at 1 kHz
#: 100 ms, at 10 Hz capped to 1 s = 10 samples) for ``run_start_ns`` to find the same t0
START_GRID_SAMPLES = 100
START_GRID_MAX_NS = 1_000_000_000


def dt_ns(dt: float) -> int:
    return round(dt * 1e9)


def sample_stamp_ns(k: int, dt: float) -> int:
    """The stamp of sample k, in integer nanoseconds (exact for any dt that is a whole ns)."""
    return k * dt_ns(dt)


def sample_index(stamp_ns: int, dt: float) -> int:
    """Inverse of ``sample_stamp_ns``: which sample a lockstep stamp belongs to."""
    return round(stamp_ns / dt_ns(dt))


def missed_samples(delta_ns: int, dt: float, most: int = 100) -> int:
    """How many samples lie strictly between two stamps ``delta_ns`` apart (0 when they are
    consecutive), at most ``most``: a realtime node that sees sample k and then k + n steps its
    filters through the n - 1 it never saw, so their time keeps to the plant's."""
    return max(0, min(most, sample_index(delta_ns, dt) - 1))


def start_grid_ns(dt: float) -> int:
    """The grid t0 lies on: ``START_GRID_SAMPLES`` samples, at most 1 s, a whole number of dt."""
    step = dt_ns(dt)
    return max(step, min(START_GRID_SAMPLES * step, START_GRID_MAX_NS) // step * step)


def run_start_ns(stamp_ns: int, dt: float) -> int:
    """t0 from a stamp of one of the run's first samples (fewer than a grid's worth after t0)."""
    grid = start_grid_ns(dt)
    return stamp_ns // grid * grid


class WallSchedule:
    """Sample k is due at ``mono0 + k * dt`` (CLOCK_MONOTONIC, s) and stamped ``t0 + k * dt``
    (system clock, ns); ``start`` puts t0 on the next point of the start grid."""

    def __init__(self, dt: float) -> None:
        self.dt = dt
        self.step_ns = dt_ns(dt)
        self.t0_ns = 0
        self.mono0 = 0.0
        self.overruns = 0

    def start(self, wall_ns: int | None = None, mono: float | None = None) -> int:
        wall_ns = time.time_ns() if wall_ns is None else wall_ns
        mono = time.monotonic() if mono is None else mono
        grid = start_grid_ns(self.dt)
        self.t0_ns = -(-wall_ns // grid) * grid  # the next grid point: sample 0 is not in the past
        self.mono0 = mono + (self.t0_ns - wall_ns) * 1e-9
        return self.t0_ns

    def follow(self, t0_ns: int, wall_ns: int | None = None, mono: float | None = None) -> None:
        """Keep the schedule of a run that started at ``t0_ns`` (another node's start)."""
        wall_ns = time.time_ns() if wall_ns is None else wall_ns
        mono = time.monotonic() if mono is None else mono
        self.t0_ns = t0_ns
        self.mono0 = mono + (t0_ns - wall_ns) * 1e-9

    def due_time(self, k: int) -> float:
        return self.mono0 + k * self.dt

    def due_index(self, mono: float) -> int:
        """The newest sample whose time has come at ``mono`` (-1 before sample 0)."""
        return math.floor((mono - self.mono0) / self.dt + 1e-9)

    def stamp_ns(self, k: int) -> int:
        return self.t0_ns + k * self.step_ns

    def count_if_late(self, k: int, mono: float) -> bool:
        """A sample stepped a whole period or more after its time is an overrun."""
        late = mono - self.due_time(k) >= self.dt
        self.overruns += late
        return late


def awaited_window(stamp_ns: int, dt: float, lead: float, after: float, wall_ns: int | None = None,
                   mono: float | None = None) -> tuple[float, float]:
    """The monotonic window (s) around the instant of the sample after the one stamped
    ``stamp_ns`` (system clock, ns): from ``lead`` before that instant to ``after`` after it."""
    wall_ns = time.time_ns() if wall_ns is None else wall_ns
    mono = time.monotonic() if mono is None else mono
    instant = mono + (stamp_ns - wall_ns) * 1e-9 + dt
    return instant - lead, instant + after


def clock_drift_s(sample_times_s: Any, wall_times_s: Any) -> float | None:
    """Last sample's time minus the wall time elapsed since the first (s): 0 for a clock that
    holds, -T for a run whose samples fell T seconds behind the wall. ``sample_times_s``: the
    samples' times t_k; ``wall_times_s``: when each was taken (any clock's seconds)."""
    t = np.asarray(sample_times_s, dtype=float)
    w = np.asarray(wall_times_s, dtype=float)
    if len(t) != len(w):
        raise ValueError(f"{len(t)} sample times for {len(w)} wall times")
    if len(t) < 2:
        return None
    return float((t[-1] - t[0]) - (w[-1] - w[0]))


# ---- what a realtime process asks of the OS -------------------------------------------------
MCL_CURRENT, MCL_FUTURE = 1, 2
CAP_IPC_LOCK = 14


def _can_lock_all() -> str | None:
    """Why mlockall would be unsafe here (None if it is safe): with a finite RLIMIT_MEMLOCK and
    no CAP_IPC_LOCK, MCL_FUTURE would make later allocations fail."""
    import resource

    soft, _hard = resource.getrlimit(resource.RLIMIT_MEMLOCK)
    if soft == resource.RLIM_INFINITY:
        return None
    try:
        for line in open("/proc/self/status"):
            if line.startswith("CapEff:") and int(line.split()[1], 16) >> CAP_IPC_LOCK & 1:
                return None
    except OSError:
        pass
    return f"RLIMIT_MEMLOCK is {soft} bytes and no CAP_IPC_LOCK"


def request_realtime(priority: int, cpus: set[int] | None, lock_memory: bool) -> dict[str, str]:
    """SCHED_FIFO at ``priority`` (0: leave the policy), CPU affinity ``cpus`` (None: leave it),
    mlockall (current and future pages). Each is optional; a refusal is reported, not raised.
    Returns what was granted or why not, by item."""
    out: dict[str, str] = {}
    if priority > 0:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
            out["scheduler"] = f"SCHED_FIFO {priority}"
        except (OSError, AttributeError) as exc:
            out["scheduler"] = f"refused: {exc}"
    else:
        out["scheduler"] = "not asked (SCHED_OTHER)"
    if cpus:
        try:
            os.sched_setaffinity(0, cpus)
            out["affinity"] = ",".join(str(c) for c in sorted(os.sched_getaffinity(0)))
        except (OSError, ValueError) as exc:
            out["affinity"] = f"refused: {exc}"
    else:
        out["affinity"] = "not asked"
    if lock_memory:
        why = _can_lock_all()
        if why is not None:
            out["memory_lock"] = f"refused: {why}"
        else:
            libc = ctypes.CDLL("libc.so.6", use_errno=True)
            if libc.mlockall(MCL_CURRENT | MCL_FUTURE) == 0:
                out["memory_lock"] = "mlockall(MCL_CURRENT | MCL_FUTURE)"
            else:
                out["memory_lock"] = f"refused: {os.strerror(ctypes.get_errno())}"
    else:
        out["memory_lock"] = "not asked"
    return out


def realtime_request_from_env(env: dict[str, str] | None = None) -> tuple[int, set[int] | None, bool]:
    """GLUEPUMP_RT_PRIORITY (SCHED_FIFO priority; default 0 = SCHED_OTHER), GLUEPUMP_RT_CPUS
    (comma-separated CPU list, default: no pinning), GLUEPUMP_RT_LOCK (1 = mlockall, default 1).

    SCHED_FIFO is opt-in. With Fast DDS's shared-memory transport, whose interprocess locks wait
    by yielding, two nodes under SCHED_FIFO on both CPUs of this 2-core machine spun at 92 % of a
    core each (the kernel's RT throttling limit) before the line had started, and starved every
    other process (a SCHED_FIFO thread that yields never lets a SCHED_OTHER lock holder run when
    every CPU has such a thread). The bringup's nodes no longer use that transport on one host
    (gluepump_bringup/config/fastdds.xml), and a 60 s line-rate run with SCHED_FIFO 20 on both
    CPUs then ran at 2-4 % CPU per node (2026-12-18); it stays opt-in until it has run a shift.
    Where another profile brings shared memory back, give a CPU list that leaves a core to
    SCHED_OTHER (GLUEPUMP_RT_CPUS)."""
    env = os.environ if env is None else env
    try:
        priority = int(env.get("GLUEPUMP_RT_PRIORITY", "0"))
    except ValueError as exc:
        raise ValueError(f"GLUEPUMP_RT_PRIORITY must be an integer 0..99, got {env['GLUEPUMP_RT_PRIORITY']!r}") from exc
    if not 0 <= priority <= 99:
        raise ValueError(f"GLUEPUMP_RT_PRIORITY must be in 0..99, got {priority}")
    cpus_text = env.get("GLUEPUMP_RT_CPUS", "").strip()
    try:
        cpus = {int(c) for c in cpus_text.split(",")} if cpus_text else None
    except ValueError as exc:
        raise ValueError(f"GLUEPUMP_RT_CPUS must be a comma-separated CPU list, got {cpus_text!r}") from exc
    lock = env.get("GLUEPUMP_RT_LOCK", "1") not in ("0", "", "no", "off")
    return priority, cpus, lock
