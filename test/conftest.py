"""Test-wide settings and the split of the suite by what a test needs.

- test/unit/: no ROS graph, no processes (no rclpy, no subprocess; test/unit/test_architecture.py
  checks each file's imports): ``make test-unit`` (``pytest -q test/unit``), under a minute;
- everything else under test/ needs ROS, processes, sockets or the network, and is marked
  ``integration`` here by its directory (``-m "not integration"`` selects the unit suite
  wherever pytest is pointed; ``make test`` runs both);
- test/support/: helpers shared by test files (no test file imports another).

An integration test is also marked ``wallclock`` when it runs on the wall clock or times
something (realtime mode, a SIGSTOP, a sleep, a clock read: support.suite's ``WALLCLOCK_SIGNS`` in its own
source or in a fixture it uses, or a ``pytestmark`` of its module). ``make test`` runs the
others two at a time (lockstep and headless runs give the same result however slowly they
run) and the ``wallclock`` ones alone, after them, so that no neighbour changes what they measure.

Every test run gets its own ROS domain (each pytest-xdist worker its own) and stays on
loopback, so runs on the same machine never see each other.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

from support.suite import own_domain, runs_on_the_wall_clock

os.environ["ROS_DOMAIN_ID"] = str(own_domain())
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.setdefault("AMENT_PREFIX_PATH", sys.prefix)

UNIT = Path(__file__).resolve().parent / "unit"


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Mark every test outside test/unit/ ``integration`` (by directory, so a new file cannot
    forget it), and ``wallclock`` where it runs on the wall clock (``runs_on_the_wall_clock``)."""
    for item in items:
        if not item.path.resolve().is_relative_to(UNIT):
            item.add_marker(pytest.mark.integration)
            if item.get_closest_marker("wallclock") is None and runs_on_the_wall_clock(item):
                item.add_marker(pytest.mark.wallclock)
