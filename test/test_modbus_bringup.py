"""`python -m gluepump_bringup.run --plant modbus`: the whole line closes the loop over real
Modbus TCP on loopback, against the hardware-in-the-loop simulator."""

from __future__ import annotations

import socket
import subprocess
import sys
import time

import numpy as np
import pytest

from gluepump_bringup.bagtrace import trace_from_bag

from support.net import free_port
from support.runs import finish, start_run

pytestmark = pytest.mark.wallclock  # the Modbus line runs in realtime


def test_the_line_runs_over_modbus_with_the_driver_in_place_of_the_plant(tmp_path):
    port = free_port()
    sim = subprocess.Popen([sys.executable, "-m", "gluepump_plant.modbus_sim", "--port", str(port)],
                           stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            with socket.socket() as s:
                if s.connect_ex(("127.0.0.1", port)) == 0:
                    break
            time.sleep(0.2)
        out = tmp_path / "run"
        _code, metrics, stderr = finish(start_run(out, "--scenario", "gmd-a-fast", "--mode", "realtime", "--plant",
                                                 "modbus", "--modbus-port", str(port), "--duration", "5"))
    finally:
        sim.terminate()
        sim.wait(timeout=20)
    assert metrics["status"] in ("ok", "messages_lost"), (metrics.get("failure"), stderr[-2000:])
    assert "/gluepump/plant/truth" not in metrics["messages_published"]  # a drive has no truth
    assert metrics["messages_published"]["/gluepump/inverter/frequency"] > 100  # the readback
    trace = trace_from_bag(out / "bag", "/gluepump", 0.001, hold_missing=True)
    applied = trace["u_applied"][np.isfinite(trace["u_applied"])]
    flow = trace["x1m"][np.isfinite(trace["x1m"])]
    assert applied.max() > 5.0 and applied.max() <= 50.0  # driven, within the drive's limits
    assert flow[-1] > flow[0]


def test_modbus_needs_realtime_and_a_good_map(tmp_path):
    lockstep = subprocess.run([sys.executable, "-m", "gluepump_bringup.run", "--plant", "modbus", "--out",
                               str(tmp_path / "a")], capture_output=True, text=True, timeout=60)
    assert lockstep.returncode == 2 and "realtime" in lockstep.stderr
    bad = tmp_path / "map.yaml"
    bad.write_text("inverter: {frequency_setpoint: {register: -5}}\n")
    result = subprocess.run([sys.executable, "-m", "gluepump_bringup.run", "--plant", "modbus", "--mode", "realtime",
                             "--modbus-map", str(bad), "--out", str(tmp_path / "b")],
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 2 and str(bad) in result.stderr, result.stderr
