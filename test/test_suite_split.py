"""The suite's split (test/conftest.py): which integration tests ``make test`` runs two at a
time and which alone (``wallclock``), and a ROS domain of its own for each pytest-xdist worker."""

from __future__ import annotations

import subprocess
import sys

from support.suite import own_domain

ROOT_FILES = ("test/test_graph.py", "test/test_faults.py", "test/test_realtime.py")


def collected(marker: str) -> set[str]:
    out = subprocess.run([sys.executable, "-m", "pytest", "--collect-only", "-q", "-p", "no:cacheprovider",
                          "-m", f"integration and {marker}", *ROOT_FILES],
                         capture_output=True, text=True, timeout=120, check=True).stdout
    return {line.split("[")[0] for line in out.splitlines() if "::" in line}


def test_tests_on_the_wall_clock_run_alone_and_lockstep_ones_two_at_a_time():
    alone, shared = collected("wallclock"), collected("not wallclock")
    assert alone and shared and not alone & shared
    # by its own source (realtime mode), by a fixture it uses (the controller harness runs a
    # realtime controller in this process), by its module's pytestmark
    assert "test/test_graph.py::test_realtime_mode_runs_on_wall_clock_and_reports_timing" in alone
    assert "test/test_faults.py::test_stale_inputs_give_the_safe_command_and_fresh_inputs_resume" in alone
    assert not any(name.startswith("test/test_realtime.py::") for name in shared)
    assert "test/test_graph.py::test_lockstep_trajectory_equals_headless" in shared
    assert "test/test_faults.py::test_an_unwritable_run_directory_is_refused_before_anything_starts" in shared


def test_each_xdist_worker_of_a_session_has_its_own_ros_domain(monkeypatch):
    monkeypatch.delenv("GLUEPUMP_TEST_DOMAIN", raising=False)
    domains = []
    for worker in ("gw0", "gw1", "gw2"):
        monkeypatch.setenv("PYTEST_XDIST_WORKER", worker)
        domains.append(own_domain())
    assert len(set(domains)) == 3 and all(1 <= d <= 100 for d in domains)
    monkeypatch.setenv("GLUEPUMP_TEST_DOMAIN", "40")
    assert own_domain() == 42  # pinned: the worker's number on top
