"""How the suite is split and kept apart (ROS-free, no process): a ROS domain for each test
run and each pytest-xdist worker, and which integration tests run on the wall clock
(test/conftest.py marks those ``wallclock``; ``make test`` runs them alone)."""

from __future__ import annotations

import inspect
import os


def own_domain() -> int:
    """A domain of our own (0..101 keep Fast DDS's ports valid): ``GLUEPUMP_TEST_DOMAIN`` if
    set, else 1..100 by the process id; under pytest-xdist, by the session's process id, plus
    the worker's number, so that the workers of one session never share a domain."""
    worker = os.environ.get("PYTEST_XDIST_WORKER", "")
    index = int(worker[2:]) if worker.startswith("gw") else 0
    pinned = os.environ.get("GLUEPUMP_TEST_DOMAIN")
    if pinned:
        return int(pinned) + index
    return 1 + ((os.getppid() if worker else os.getpid()) + index) % 100


#: what in a test's source (or its fixtures') says it runs on the wall clock or times something
WALLCLOCK_SIGNS = ("realtime", "SIGSTOP", "time.monotonic", "time.sleep", "time.time", "perf_counter")


def runs_on_the_wall_clock(item) -> bool:
    """Whether ``item`` shows a ``WALLCLOCK_SIGNS`` in its function or in a fixture it uses
    (a source that cannot be read counts as one: when in doubt, run alone)."""
    funcs = [getattr(item, "function", None)]
    fixture_info = getattr(item, "_fixtureinfo", None)  # pytest's own: the fixtures' definitions
    if fixture_info is None:
        return True
    funcs += [d.func for defs in fixture_info.name2fixturedefs.values() for d in defs]
    for func in funcs:
        if func is None or getattr(func, "__module__", "").startswith(("_pytest", "pytest", "xdist")):
            continue  # pytest's own fixtures (tmp_path, monkeypatch, ...)
        try:
            source = inspect.getsource(func)
        except (OSError, TypeError):
            return True
        if any(sign in source for sign in WALLCLOCK_SIGNS):
            return True
    return False
