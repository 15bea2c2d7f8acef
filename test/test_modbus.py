"""The Modbus path on the wire: simulator, driver node, the drive's own time-out, RTU, link faults.
(The register map, the command gate, the flow observer and the driver's state machine without
ROS: test/unit/test_modbus_core.py.)

Everything that talks Modbus talks to the real simulator (``python -m gluepump_plant.modbus_sim``)
in a subprocess on a free loopback port; the driver node runs in its own process with a params
file, as the bringup starts it; this process publishes the commands with rclpy (its own
context) and reads the simulator's registers over a second Modbus connection, so what is
checked is what a drive would see on the wire.
"""

from __future__ import annotations

import json
import math
import os
import selectors
import signal
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from diagnostic_msgs.msg import DiagnosticArray
from sensor_msgs.msg import JointState

from gluepump_common import messages as m
from gluepump_common.messages import SAMPLE_QOS, ns_to_stamp, source_id
from gluepump_plant.modbus_driver_node import ModbusLink
from gluepump_plant.modbus_link import ModbusLinkError, rtu_transaction_s
from gluepump_plant.modbus_map import (
    unpack_float32,
)
from gluepump_plant.modbus_pty import PtyLine

from support.modbus import GMD_F, GMD_K, MAP_FILE, CuttableProxy, mutated_map
from support.net import free_port
from support.ros import Intruder, SpinningNode, joint_state

pytestmark = pytest.mark.wallclock  # the drive's and the driver's time-outs run on the wall clock

NS = "/modbus_test"


# ---- helpers -------------------------------------------------------------------------------
def read_line(proc: subprocess.Popen, timeout: float) -> str:
    """One line of the process's stdout, or AssertionError after ``timeout``."""
    sel = selectors.DefaultSelector()
    sel.register(proc.stdout, selectors.EVENT_READ)
    try:
        if not sel.select(timeout):
            raise AssertionError(f"no output within {timeout} s")
        return proc.stdout.readline()
    finally:
        sel.close()


class Sim:
    """The simulator subprocess and a Modbus connection to look at its registers."""

    def __init__(self, tmp: Path, *args: str, port: int | None = None, serial: str | None = None) -> None:
        self.port = port or free_port()  # with ``serial``: the simulator's TCP monitoring port
        self.log = open(tmp / f"sim-{self.port}.err", "wb")  # closed in stop()
        rtu = ["--serial", serial] if serial else []
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "gluepump_plant.modbus_sim", "--port", str(self.port), *rtu, *args],
            stdout=subprocess.PIPE, stderr=self.log, text=True,
        )
        self.link = ModbusLink("127.0.0.1", self.port, timeout=1.0)
        try:
            line = read_line(self.proc, 30)
            assert "listening on" in line, line
            assert self.link.connect()
        except BaseException:  # never leave a simulator behind
            self.proc.kill()
            self.proc.wait()
            self.log.close()
            raise

    def regs(self, dev: int, table: str, addr: int, count: int) -> list[int]:
        return self.link.read(dev, table, addr, count)

    def output_hz(self) -> float:
        return self.regs(1, "holding", 0x2103, 1)[0] * 0.01

    def command(self) -> tuple[int, float]:
        """(control word, frequency command in Hz) as the driver last wrote them."""
        word, freq = self.regs(1, "holding", 0x2000, 2)
        return word, freq * 0.01

    def flow(self) -> float:
        hi, lo = self.regs(2, "input", 0, 2)
        return struct.unpack(">f", struct.pack(">HH", hi, lo))[0]

    def kill(self) -> None:
        self.link.close()
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait(timeout=10)

    def stop(self) -> int:
        self.link.close()
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self.log.close()
        return self.proc.returncode


def write_params(tmp: Path, port: int, **extra) -> Path:
    params = {
        "mode": "realtime", "sample_time": 0.01, "wait_for_line": False, "run_dir": str(tmp / "run"),
        "modbus.host": "127.0.0.1", "modbus.port": port, "modbus.map_file": str(MAP_FILE),
        "modbus.poll_period": 0.01, "modbus.timeout": 0.5, "modbus.link_timeout": 0.5,
        "modbus.trip_exit_after": 2.0, "modbus.connect_timeout": 20.0,
        "watchdog.timeout": 0.3, "plant.f": GMD_F, "plant.k": GMD_K,
        **extra,
    }
    path = tmp / f"driver-{port}.yaml"
    path.write_text(yaml.safe_dump({f"{NS}/plant": {"ros__parameters": params}}))
    return path


def start_driver(tmp: Path, params: Path) -> subprocess.Popen:
    log = open(tmp / f"{params.stem}.log", "wb")  # lives as long as the process
    return subprocess.Popen(
        [sys.executable, "-m", "gluepump_plant.modbus_driver_node", "--ros-args", "-r", f"__ns:={NS}",
         "--params-file", str(params)],
        stdout=log, stderr=subprocess.STDOUT, env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )


def stop_process(proc: subprocess.Popen, sig: int = signal.SIGINT, timeout: float = 15) -> int:
    if proc.poll() is None:
        proc.send_signal(sig)
        try:
            proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    return proc.returncode


def wait_for(cond, timeout: float, what: str, poll: float = 0.02):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = cond()
        if value:
            return value
        time.sleep(poll)
    raise AssertionError(f"{what}: not within {timeout} s")


COMMANDER = r"""
import sys, time, rclpy
from rclpy.node import Node
from sensor_msgs.msg import JointState
from gluepump_common import messages as m
from gluepump_common.messages import SAMPLE_QOS, ns_to_stamp, source_id
rclpy.init()
node = Node("commander", namespace=sys.argv[1])
pub = node.create_publisher(JointState, "inverter/frequency_cmd", SAMPLE_QOS)
print("commanding", flush=True)
while True:
    msg = JointState(name=["u"], position=[float(sys.argv[2])])
    msg.header.stamp = ns_to_stamp(time.time_ns())
    msg.header.frame_id = source_id(sys.argv[1], "controller")  # stands in for the line's controller
    pub.publish(msg)
    time.sleep(0.02)
"""


class Probe(SpinningNode):
    """This process on the ROS graph: publishes commands, keeps state and diagnostics."""

    def __init__(self) -> None:
        super().__init__("modbus_probe", namespace=NS, spin_s=0.02)
        self.pub = self.node.create_publisher(JointState, "inverter/frequency_cmd", SAMPLE_QOS)
        self.lock = threading.Lock()
        self.states: list[tuple[float, list[float]]] = []
        self.diags: list[tuple[float, int, str, dict[str, str]]] = []
        self.node.create_subscription(JointState, "state", self._on_state, SAMPLE_QOS)
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, 100)
        self.start()

    def _on_state(self, msg) -> None:
        with self.lock:
            self.states.append((time.monotonic(), list(msg.position)))

    def _on_diag(self, msg) -> None:
        for s in msg.status:
            if s.name == f"{NS}/plant":
                level = s.level if isinstance(s.level, int) else int.from_bytes(s.level, "little")
                with self.lock:
                    self.diags.append((time.monotonic(), level, s.message, {kv.key: kv.value for kv in s.values}))

    def command(self, u: float) -> None:
        msg = JointState(name=["u"], position=[float(u)])  # built by hand: NaN/inf must get through
        msg.header.stamp = ns_to_stamp(time.time_ns())
        msg.header.frame_id = source_id(NS, "controller")  # the driver takes its line's controller only
        self.pub.publish(msg)

    def last_state(self) -> list[float] | None:
        with self.lock:
            return self.states[-1][1] if self.states else None

    def state_count(self) -> int:
        with self.lock:
            return len(self.states)

    def last_diag(self) -> tuple[float, int, str, dict[str, str]] | None:
        with self.lock:
            return self.diags[-1] if self.diags else None

    def diag_messages(self) -> list[tuple[int, str]]:
        with self.lock:
            return [(lvl, m) for _, lvl, m, _ in self.diags]

    def clear(self) -> None:
        with self.lock:
            self.states.clear()
            self.diags.clear()


@pytest.fixture(scope="module")
def probe():
    p = Probe()
    yield p
    p.close()


def stream(probe: Probe, u_of_t, seconds: float, rate: float = 50.0, stop: threading.Event | None = None) -> None:
    """Publish u_of_t(t) for ``seconds`` at ``rate`` Hz (or until ``stop`` is set)."""
    t0 = time.monotonic()
    while (t := time.monotonic() - t0) < seconds and not (stop is not None and stop.is_set()):
        probe.command(u_of_t(t))
        time.sleep(1.0 / rate)


class Background:
    """``stream`` on a thread, stopped and joined when the block ends (no stray commands
    reach the next test's driver)."""

    def __init__(self, probe: Probe, u_of_t, seconds: float) -> None:
        self.stop = threading.Event()
        self.thread = threading.Thread(target=stream, args=(probe, u_of_t, seconds), kwargs={"stop": self.stop},
                                       daemon=True)

    def __enter__(self) -> Background:
        self.thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop.set()
        self.thread.join(timeout=5)


# ---- the simulator ----------------------------------------------------------------------------
@pytest.mark.parametrize("word_order", ["high_first", "low_first"])
def test_sim_registers_scale_and_word_order(tmp_path, word_order):
    data = yaml.safe_load(MAP_FILE.read_text())
    data["flowmeter"]["flow"]["word_order"] = word_order
    map_file = tmp_path / f"map-{word_order}.yaml"
    map_file.write_text(yaml.safe_dump(data))
    plant = tmp_path / "plant.yaml"
    plant.write_text(yaml.safe_dump({"plant": {"f": GMD_F, "k": GMD_K, "x0": [12.3, 0.0, 0.0]},
                                     "flowmeter": {"noise_std": 0.0}, "actuator": {"ramp_rate": 10.0}}))
    sim = Sim(tmp_path, "--map", str(map_file), "--scenario-plant", str(plant))
    try:
        raw = sim.regs(2, "input", 0, 2)
        regs = raw if word_order == "high_first" else raw[::-1]  # -> [high word, low word]
        flow = struct.unpack(">f", struct.pack(">HH", *regs))[0]  # independent decode
        assert 11.8 < flow <= 12.3 + 1e-5  # (float32 rounds 12.3 up)
        wrong = struct.unpack(">f", struct.pack(">HH", *regs[::-1]))[0]
        assert abs(wrong - flow) > 1.0  # read in the other word order it is another number
        assert sim.command() == (0x0011, 0.0)  # starts stopped at 0 Hz
        assert sim.regs(1, "holding", 0x2101, 1) == [0]  # status: not running
        # 20.00 Hz = 2000 counts of 0.01 Hz, then RUN
        sim.link.write(1, 0x2001, [2000])
        sim.link.write(1, 0x2000, [0x0012])
        t0 = time.monotonic()
        time.sleep(1.0)
        out = sim.output_hz()
        elapsed = time.monotonic() - t0
        assert 0.5 * 10.0 * elapsed - 1.0 < out <= 10.0 * elapsed + 0.3  # the 10 Hz/s ramp, scaled 0.01 Hz
        assert sim.regs(1, "holding", 0x2101, 1) == [0x0003]  # running
        wait_for(lambda: sim.output_hz() >= 19.99, 4.0, "output reaches 20 Hz")
        sim.link.write(1, 0x2001, [6000])  # 60 Hz: the drive clamps to its 50 Hz limit
        time.sleep(3.5)
        assert sim.output_hz() == pytest.approx(50.0)
        sim.link.write(1, 0x2000, [0x0011])  # STOP: 0 Hz through the ramp
        time.sleep(0.5)
        assert 40.0 <= sim.output_hz() <= 47.0
        from gluepump_plant.modbus_sim import pymodbus_version

        if pymodbus_version() >= (3, 13):  # older servers answer any address of the block
            with pytest.raises(Exception, match="device answered"):
                sim.regs(1, "holding", 0x3000, 1)  # an address the map does not use
    finally:
        sim.stop()


def test_sim_refuses_a_bad_map_naming_the_field(tmp_path):
    bad = mutated_map(tmp_path, lambda d: d["inverter"]["frequency_command"].update(type="float64"))
    proc = subprocess.run([sys.executable, "-m", "gluepump_plant.modbus_sim", "--map", str(bad),
                           "--port", str(free_port())], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert str(bad) in proc.stderr and "inverter.frequency_command.type" in proc.stderr


# ---- the driver node against the simulator ----------------------------------------------------
def test_driver_refuses_lockstep_and_bad_map(tmp_path):
    def refused_log(params) -> str:
        """The driver exits 2 (refused at start); its log."""
        proc = start_driver(tmp_path, params)
        try:
            assert proc.wait(timeout=60) == 2
        finally:
            stop_process(proc, signal.SIGKILL)
        return (tmp_path / f"{params.stem}.log").read_text()

    assert "realtime mode only" in refused_log(write_params(tmp_path, free_port(), mode="lockstep"))
    bad = mutated_map(tmp_path, lambda d: d["inverter"].update(ramp_hz_per_s=0))
    log = refused_log(write_params(tmp_path, free_port() + 1, **{"modbus.map_file": str(bad)}))
    assert str(bad) in log and "inverter.ramp_hz_per_s" in log


@pytest.fixture(scope="class")
def line(tmp_path_factory, probe):
    """Simulator + driver for the closed-loop and bad-command tests."""
    tmp = tmp_path_factory.mktemp("modbus_line")
    probe.clear()
    sim = Sim(tmp)
    driver = start_driver(tmp, write_params(tmp, sim.port, **{"watchdog.timeout": 1.0}))
    try:
        wait_for(lambda: probe.state_count() > 5, 60, "driver publishes state")
        yield sim, driver, tmp
    finally:
        stop_process(driver)
        sim.stop()


class TestDriverInTheLoop:
    """Simulator + one driver for both tests (stopped after the class)."""

    def test_closed_loop_over_modbus_tracks_the_setpoint(self, line, probe):
        sim, driver, _tmp = line
        assert sim.command() == (0x0011, 0.0)  # held stopped until the first command
        yd, kp, kd = 4.0, 4.0, 6.0  # flow setpoint, L/min; PD on (flow, observer's x2) + feedforward
        outs: list[tuple[float, float, float]] = []
        t0 = time.monotonic()
        flows = []
        while (t := time.monotonic() - t0) < 12.0:
            x = probe.last_state()
            u = yd / 0.414 + kp * (yd - x[0]) - kd * x[1]
            probe.command(min(max(u, 0.0), 50.0))
            if len(outs) == 0 or t - outs[-1][0] > 0.1:
                before = time.monotonic() - t0
                f_cmd = sim.command()[1]  # what the driver wrote (the drive's output has its own ramp)
                outs.append((before, time.monotonic() - t0, f_cmd))  # the reading lies in between
                flows.append((t, x[0]))
            time.sleep(0.01)
        # the slowest slope the readings allow (the widest interval): above the ramp is a violation
        # for certain, whatever the scheduling delays of this process
        worst = max((f2 - f1) / (b2 - a1) for (a1, _, f1), (_, b2, f2) in zip(outs, outs[3:], strict=False))
        assert worst <= 10.0 * 1.05, f"the written frequency rose at {worst:.1f} Hz/s, above the 10 Hz/s ramp"
        assert outs[0][2] < 5.0 and max(f for _, _, f in outs) > 9.0  # it did ramp up from 0
        assert max(f for _, _, f in outs) <= 50.0 and sim.output_hz() <= 50.0
        late = np.array([f for t, f in flows if t > 10.0])
        assert abs(late.mean() - yd) < 0.12 * yd, f"flow {late.mean():.2f} L/min, setpoint {yd}"
        assert driver.poll() is None
        word, _ = sim.command()
        assert word == 0x0012  # running
        diag = probe.last_diag()
        assert diag[3]["link"] == "up" and diag[3]["driver_state"] == "running"
        assert "observer" in diag[3]["state_source"]


    def test_bad_commands_are_refused_and_reported(self, line, probe):
        """NaN, inf, below and above the limits: refused, counted, never on the wire. (A
        realtime subscription keeps only the newest command, so each bad one is sent alone
        for a while, shorter than the watchdog.)"""
        sim, driver, _tmp = line
        stream(probe, lambda t: 20.0, 2.0)  # a good command first
        before = int(probe.last_diag()[3]["refused_commands"])
        trips_before = probe.last_diag()[3]["watchdog_trips"]  # (the gap after the last test may trip it)
        seen: list[float] = []
        reasons = set()
        for bad, words in ((math.nan, "non-finite"), (math.inf, "non-finite"), (-5.0, "outside"),
                           (80.0, "outside"), (1e12, "outside")):
            t0 = time.monotonic()
            while time.monotonic() - t0 < 0.2:  # watchdog.timeout is 1 s here
                probe.command(bad)
                seen.append(sim.command()[1])
                time.sleep(0.02)
            try:
                wait_for(lambda w=words: w in probe.last_diag()[3].get("last_refused", ""), 2.0, "reason")
                reasons.add(words)
            except AssertionError:
                reasons.add(probe.last_diag()[3].get("last_refused", ""))
            stream(probe, lambda t: 20.0, 0.3)
            seen.append(sim.command()[1])
        assert max(seen) <= 20.0 + 1e-9 and all(math.isfinite(f) for f in seen)
        assert reasons == {"non-finite", "outside"}, reasons
        diag = wait_for(lambda: (d := probe.last_diag()) and int(d[3]["refused_commands"]) >= before + 5 and d,
                        5.0, "refusals counted on /diagnostics")
        assert diag[3]["watchdog_trips"] == trips_before  # the good commands in between kept it fed
        assert any(lvl == 1 and m.startswith("refused") for lvl, m in probe.diag_messages())
        assert driver.poll() is None and sim.command() == (0x0012, 20.0)
        # only bad commands: the watchdog stops the pump (refused commands do not feed it)
        stream(probe, lambda t: math.nan, 1.0 + 20.0 / 10.0 + 2.0)
        assert sim.command() == (0x0011, 0.0)
        wait_for(lambda: sim.output_hz() == 0.0, 3.0, "drive output at 0 Hz")


def test_watchdog_stops_the_pump_when_the_commander_dies(tmp_path, probe):
    probe.clear()
    sim = Sim(tmp_path)
    timeout = 0.3
    driver = start_driver(tmp_path, write_params(tmp_path, sim.port, **{"watchdog.timeout": timeout}))
    commander = subprocess.Popen([sys.executable, "-c", COMMANDER, NS, "15.0"], stdout=subprocess.PIPE, text=True)
    try:
        assert "commanding" in read_line(commander, 60)
        wait_for(lambda: sim.output_hz() >= 14.99, 60, "drive running at 15 Hz")
        assert sim.command() == (0x0012, 15.0)
        commander.kill()
        commander.wait()
        killed = time.monotonic()
        first_down = wait_for(lambda: sim.command()[1] < 15.0 and time.monotonic(), 5.0, "watchdog ramps down",
                              poll=0.01)
        assert first_down - killed < timeout + 1.5  # margins: a loaded CI machine
        stopped = wait_for(lambda: sim.command() == (0x0011, 0.0) and time.monotonic(), 8.0, "stop word written")
        # 15 Hz at 10 Hz/s: 1.5 s of ramp after the time-out
        assert stopped - killed < timeout + 1.5 + 2.5
        wait_for(lambda: sim.output_hz() == 0.0, 3.0, "drive output at 0 Hz")
        msgs = [m for _, m in probe.diag_messages()]
        assert any(m.startswith("watchdog") for m in msgs), msgs[-5:]
        assert driver.poll() is None  # the driver stays up, the pump stopped
    finally:
        if commander.poll() is None:
            commander.kill()
        assert stop_process(driver) == 0
        sim.stop()
    report = json.loads((tmp_path / "run" / "nodes" / "plant.json").read_text())
    assert report["watchdog_trips"] >= 1 and report["stop_written"] is True


def test_dropped_connection_is_reported_and_ends_in_a_safe_state(tmp_path, probe):
    probe.clear()
    sim = Sim(tmp_path)
    driver = start_driver(tmp_path, write_params(tmp_path, sim.port))
    try:
        wait_for(lambda: probe.state_count() > 5, 60, "driver publishes state")
        stream(probe, lambda t: 10.0, 1.5)
        assert sim.command()[0] == 0x0012
        probe.clear()
        sim.kill()  # the link drops (and the drive is gone)
        killed = time.monotonic()
        with Background(probe, lambda t: 10.0, 8.0):
            wait_for(lambda: any("Modbus error" in m for _, m in probe.diag_messages()), 5.0, "error on /diagnostics")
            tripped = wait_for(lambda: any(lvl == 2 and "safe stop" in m for lvl, m in probe.diag_messages())
                               and time.monotonic(), 5.0, "safe stop on /diagnostics")
            assert tripped - killed < 0.5 + 2.5  # link_timeout + margin
            n = probe.state_count()
            time.sleep(0.5)
            assert probe.state_count() == n, "samples published after the safe stop"
            code = driver.wait(timeout=10)  # trip_exit_after = 2 s
        assert code != 0
        assert time.monotonic() - killed < 0.5 + 2.0 + 6.0
    finally:
        stop_process(driver)
        sim.stop()
    report = json.loads((tmp_path / "run" / "nodes" / "plant.json").read_text())
    assert report["exit_code"] != 0 and report["modbus_errors"] >= 1


PROXY = r"""
import signal, socket, sys, threading
sys.path.insert(0, sys.argv[2])
from support.modbus import CuttableProxy
proxy = CuttableProxy(int(sys.argv[1]))
def cut(*_):
    proxy.cut()
    print("cut", flush=True)
signal.signal(signal.SIGUSR1, cut)
print(proxy.port, flush=True)
threading.Event().wait()
"""


class ProxyProcess:
    """CuttableProxy in its own process (not slowed down by this process's rclpy threads);
    ``cut()`` returns once the link is cut."""

    def __init__(self, target_port: int) -> None:
        self.proc = subprocess.Popen([sys.executable, "-c", PROXY, str(target_port), str(Path(__file__).parent)],
                                     stdout=subprocess.PIPE, text=True)
        try:
            self.port = int(read_line(self.proc, 30))
        except BaseException:  # never leave a proxy behind
            stop_process(self.proc, signal.SIGKILL)
            raise

    def cut(self) -> None:
        self.proc.send_signal(signal.SIGUSR1)
        assert read_line(self.proc, 10).strip() == "cut"

    def close(self) -> None:
        stop_process(self.proc, signal.SIGKILL)


def test_link_restored_after_a_safe_stop_leaves_the_drive_stopped(tmp_path, probe):
    """The link drops while the drive runs (the drive itself stays up), comes back: the driver
    writes stop and exits with an error; it never resumes by itself."""
    probe.clear()
    sim = Sim(tmp_path)
    proxy = CuttableProxy(sim.port)
    driver = start_driver(tmp_path, write_params(tmp_path, proxy.port, **{"modbus.trip_exit_after": 10.0}))
    try:
        wait_for(lambda: probe.state_count() > 5, 60, "driver publishes state")
        stream(probe, lambda t: 12.0, 2.0)
        assert sim.command()[0] == 0x0012 and sim.output_hz() > 5.0
        probe.clear()
        proxy.cut()
        with Background(probe, lambda t: 12.0, 20.0):
            wait_for(lambda: any(lvl == 2 and "safe stop" in m for lvl, m in probe.diag_messages()), 5.0,
                     "safe stop on /diagnostics")
            assert sim.command()[0] == 0x0012  # no link: the driver could not stop it (the drive's own
            # communication time-out, Pr.09-03 on a VFD-B, is what stops a real pump here)
            proxy.restore()
            code = driver.wait(timeout=15)  # the commands keep coming: it must not resume
        assert code != 0
        assert sim.command() == (0x0011, 0.0)  # written on reconnect
        wait_for(lambda: sim.output_hz() == 0.0, 3.0, "drive output at 0 Hz")
    finally:
        proxy.cut()
        stop_process(driver)
        sim.stop()
    log = (tmp_path / f"driver-{proxy.port}.log").read_text()
    assert "inverter was stopped" in log


# ---- the drive's own communication time-out (issue 16) ----------------------------------------
DRIVE_TIMEOUT = 0.8  # s, Pr.09-03 as the tests set it: the driver's rule for 0.01 s polls and 0.3 s
# transaction time-outs is 2 * 0.01 + 2 * 0.3 = 0.62 s; shorter ones trip the drive on a loaded machine
DECEL = 10.0  # Hz/s, the map's deceleration_hz_per_s
RUN_HZ = 15.0


def drive_parameters(sim: Sim) -> tuple[int, int]:
    """(Pr.09-02, Pr.09-03 counts) as the simulated drive holds them."""
    treatment, timeout = sim.regs(1, "holding", 0x0902, 2)
    return treatment, timeout


def running_line(tmp_path: Path, port: int, **extra) -> tuple[subprocess.Popen, subprocess.Popen]:
    """A driver (drive time-out DRIVE_TIMEOUT unless ``extra`` says otherwise) and a commander at 15 Hz."""
    params = {"drive_timeout.seconds": DRIVE_TIMEOUT, "watchdog.timeout": 1.0, "modbus.timeout": 0.3,
              "modbus.link_timeout": 1.0, **extra}
    params = {k: v for k, v in params.items() if v is not None}  # None: the driver's default
    driver = start_driver(tmp_path, write_params(tmp_path, port, **params))
    commander = subprocess.Popen([sys.executable, "-c", COMMANDER, NS, str(RUN_HZ)], stdout=subprocess.PIPE, text=True)
    return driver, commander


def stop_all(*procs: subprocess.Popen) -> None:
    for proc in procs:
        if proc.poll() is None:
            proc.send_signal(signal.SIGCONT)
            proc.kill()
        proc.wait(timeout=10)


@pytest.mark.parametrize("how", ["sigkill", "sigstop", "tcp_cut"])
def test_the_drive_stops_the_pump_when_the_driver_is_gone(tmp_path, how):
    """The driver set Pr.09-03 = 0.8 s, Pr.09-02 = 1 (ramp to stop); then it dies, hangs, or its
    link is cut: nothing it does can run, and the drive's own time-out stops the pump within
    time-out + deceleration (15 Hz at 10 Hz/s: 1.5 s)."""
    sim = Sim(tmp_path)
    proxy = ProxyProcess(sim.port) if how == "tcp_cut" else None
    driver, commander = running_line(tmp_path, proxy.port if proxy else sim.port)
    try:
        assert "commanding" in read_line(commander, 60)
        wait_for(lambda: sim.output_hz() >= RUN_HZ - 0.01, 60, "drive running at 15 Hz")
        assert drive_parameters(sim) == (1, round(DRIVE_TIMEOUT / 0.1))  # written and verified by the driver
        assert sim.regs(1, "holding", 0x2100, 1) == [0]
        if how == "sigkill":
            gone = time.monotonic()
            driver.kill()
        elif how == "sigstop":
            gone = time.monotonic()
            driver.send_signal(signal.SIGSTOP)
        else:
            proxy.cut()
            gone = time.monotonic()  # the proxy has cut the link
        first_down = wait_for(lambda: sim.output_hz() < RUN_HZ - 0.05 and time.monotonic(), 5.0, "drive ramps down",
                              poll=0.005)
        stopped = wait_for(lambda: sim.output_hz() == 0.0 and time.monotonic(), 5.0, "drive at 0 Hz", poll=0.005)
        bound = DRIVE_TIMEOUT + RUN_HZ / DECEL
        print(f"\n{how}: ramp starts {first_down - gone:.3f} s, 0 Hz at {stopped - gone:.3f} s "
              f"(bound {bound:.2f} s)")
        assert first_down - gone > DRIVE_TIMEOUT - 0.05  # it is the drive's time-out, not anything earlier
        assert stopped - gone <= bound + 0.2  # the margin: this process polls the output over Modbus
        assert sim.regs(1, "holding", 0x2100, 1) == [54]  # cE10 in the fault register
        assert sim.regs(1, "holding", 0x2101, 1) == [0]  # status: stopped
    finally:
        if proxy is not None:
            proxy.close()
        stop_all(commander, driver)
        sim.stop()
    assert "comm-loss trip" in (tmp_path / f"sim-{sim.port}.err").read_text()


def test_with_the_factory_values_the_drive_keeps_pumping_after_the_driver_dies(tmp_path):
    """drive_timeout.verify: false (a drive configured by hand, here: not at all): the driver only
    reads and reports Pr.09-03 = 0.0 (disabled), Pr.09-02 = 3; killed, the pump keeps running."""
    sim = Sim(tmp_path)
    driver, commander = running_line(tmp_path, sim.port, **{"drive_timeout.verify": False})
    try:
        assert "commanding" in read_line(commander, 60)
        wait_for(lambda: sim.output_hz() >= RUN_HZ - 0.01, 60, "drive running at 15 Hz")
        assert drive_parameters(sim) == (3, 0)  # the factory values, untouched
        driver.kill()
        time.sleep(DRIVE_TIMEOUT + RUN_HZ / DECEL + 1.0)
        assert sim.output_hz() == pytest.approx(RUN_HZ)  # nobody stops it: the reason for the configuration
        assert sim.regs(1, "holding", 0x2100, 1) == [0]
    finally:
        stop_all(commander, driver)
        sim.stop()
    log = (tmp_path / f"driver-{sim.port}.log").read_text()
    assert "NOT set by the driver" in log and "Pr.09-03 time-out detection = 0 s" in log, log[-2000:]
    assert "will NOT stop by itself" in log


@pytest.mark.parametrize(("edit", "parameter"), [
    (lambda d: d["inverter"]["comm_loss"]["treatment"].update(values={0: "keep", 2: "coast_stop", 3: "keep"},
                                                               safe=2), "Pr.09-02"),
    (lambda d: d["inverter"]["comm_loss"]["timeout"].update(max_s=0.3), "Pr.09-03"),
], ids=["treatment_refused", "timeout_refused"])
def test_the_driver_refuses_to_run_when_the_time_out_cannot_be_set(tmp_path, edit, parameter):
    """A drive that refuses the value (exception 03, as for an out-of-range parameter): the
    driver exits non-zero naming the parameter, and the pump was never started."""
    sim = Sim(tmp_path, "--map", str(mutated_map(tmp_path, edit)))
    driver, commander = running_line(tmp_path, sim.port)
    try:
        code = driver.wait(timeout=60)
        assert code != 0
        assert sim.command() == (0x0011, 0.0) and sim.output_hz() == 0.0
    finally:
        stop_all(commander, driver)
        sim.stop()
    log = (tmp_path / f"driver-{sim.port}.log").read_text()
    assert "drive configuration refused" in log and parameter in log and "the pump is not run" in log, log[-2000:]


def test_a_map_without_the_time_out_is_refused_unless_configured_by_hand(tmp_path):
    bare = mutated_map(tmp_path, lambda d: d["inverter"].pop("comm_loss"))
    proc = start_driver(tmp_path, write_params(tmp_path, free_port(), **{"modbus.map_file": str(bare)}))
    try:
        assert proc.wait(timeout=60) == 2
    finally:
        stop_process(proc, signal.SIGKILL)
    log = next(tmp_path.glob("driver-*.log")).read_text()
    assert "no inverter.comm_loss section" in log and "drive_timeout.verify: false" in log


# ---- Modbus RTU over a pseudo-terminal pair (19200 baud, 8E1 byte time) ------------------------
class RelayProcess:
    """``python -m gluepump_plant.modbus_pty`` in its own process (the paced cable between two
    pseudo-terminals): not slowed down by this process's rclpy threads."""

    def __init__(self, baud: int = 19200) -> None:
        self.proc = subprocess.Popen([sys.executable, "-m", "gluepump_plant.modbus_pty", "--baud", str(baud)],
                                     stdout=subprocess.PIPE, text=True)
        try:
            self.master_side = read_line(self.proc, 30).split(":", 1)[1].strip()
            self.drive_side = self.proc.stdout.readline().split(":", 1)[1].strip()  # (buffered with the first)
        except BaseException:  # never leave a relay behind
            stop_process(self.proc, signal.SIGKILL)
            raise

    def cut(self) -> None:
        """Returns once the relay has cut the cable."""
        self.proc.send_signal(signal.SIGUSR1)
        assert read_line(self.proc, 10).strip() == "cut"

    def restore(self) -> None:
        self.proc.send_signal(signal.SIGUSR2)
        assert read_line(self.proc, 10).strip() == "restored"

    def __enter__(self) -> RelayProcess:
        return self

    def __exit__(self, *exc) -> None:
        stop_process(self.proc, signal.SIGTERM, timeout=5)

def test_rtu_transactions_take_their_wire_time(tmp_path):
    """Through the paced pty line a read of two registers takes at least its wire time (8 + 9
    characters + two 3.5-character silences, 11 bits each at 19200 baud: 13.75 ms); with the
    line cut the master hears nothing and says so."""
    with RelayProcess(19200) as cable:
        sim = Sim(tmp_path, serial=cable.drive_side)
        link = ModbusLink(serial=cable.master_side, baud=19200, timeout=0.3)
        try:
            assert link.connect()
            for _ in range(30):
                flow = unpack_float32(link.read(2, "input", 0, 2))
                assert math.isfinite(flow)
            rt = sorted(link.round_trips)
            wire = rtu_transaction_s(8, 9, 19200)
            print(f"\nRTU read of 2 registers: median {rt[15] * 1e3:.1f} ms, max {rt[-1] * 1e3:.1f} ms, "
                  f"wire {wire * 1e3:.2f} ms")
            assert rt[0] >= 0.9 * wire  # the relay gives the bytes their time (the 3.5-char gaps are partly
            assert rt[15] < wire + 0.03  # in pymodbus's own timing), and not much more
            link.write(1, 0x0903, [5])
            assert link.read(1, "holding", 0x0903, 1) == [5]
            cable.cut()
            with pytest.raises(ModbusLinkError):
                link.read(2, "input", 0, 2)
            cable.restore()
            assert link.read(1, "holding", 0x0902, 1) == [3]  # the line is back
        finally:
            link.close()
            sim.stop()


def test_driver_over_rtu_closes_the_loop_and_the_drive_stops_when_the_line_is_cut(tmp_path):
    """The driver on the RTU line at the 10 Hz line rate: it configures the drive, drives it,
    reports its round trip; the serial line is cut and the drive's own time-out stops the pump.
    The time-out here is the driver's default rule for this link (2 * 0.1 s poll + 2 * 0.3 s
    transaction time-out = 0.8 s): an occasional lost reply must not trip the drive."""
    timeout = 0.8
    with RelayProcess(19200) as cable:
        sim = Sim(tmp_path, serial=cable.drive_side)
        driver, commander = running_line(tmp_path, sim.port, **{
            "modbus.serial": cable.master_side, "modbus.baud": 19200, "modbus.poll_period": 0.1,
            "sample_time": 0.1, "modbus.timeout": 0.3, "modbus.link_timeout": 2.0,
            "drive_timeout.seconds": None})
        try:
            assert "commanding" in read_line(commander, 60)
            wait_for(lambda: sim.output_hz() >= RUN_HZ - 0.01, 60, "drive running at 15 Hz over RTU")
            assert drive_parameters(sim) == (1, round(timeout / 0.1))
            assert sim.regs(1, "holding", 0x2100, 1) == [0]  # no nuisance trip while the link was up
            cable.cut()
            gone = time.monotonic()  # the relay has cut the cable
            stopped = wait_for(lambda: sim.output_hz() == 0.0 and time.monotonic(), 5.0, "drive at 0 Hz", poll=0.005)
            print(f"\nRTU line cut: 0 Hz after {stopped - gone:.3f} s (bound {timeout + RUN_HZ / DECEL:.2f} s)")
            assert timeout < stopped - gone <= timeout + RUN_HZ / DECEL + 0.2
            assert sim.regs(1, "holding", 0x2100, 1) == [54]
        finally:
            stop_all(commander, driver)
            sim.stop()
    log = (tmp_path / f"driver-{sim.port}.log").read_text()
    assert "set and verified on" in log and "19200 baud 8E1, RTU" in log


def test_driver_refuses_a_sample_time_the_rtu_link_cannot_serve(tmp_path):
    """100 Hz over 19200 baud: a poll is three transactions of ~14 ms each; refused, saying so."""
    with RelayProcess(19200) as cable:
        sim = Sim(tmp_path, serial=cable.drive_side)
        proc = start_driver(tmp_path, write_params(tmp_path, sim.port, **{
            "modbus.serial": cable.master_side, "modbus.poll_period": 0.01, "drive_timeout.seconds": 0.5}))
        try:
            assert proc.wait(timeout=60) != 0
            assert sim.command() == (0x0011, 0.0)
        finally:
            stop_process(proc, signal.SIGKILL)
            sim.stop()
    log = (tmp_path / f"driver-{sim.port}.log").read_text()
    assert "cannot serve the sample time" in log and "modbus.poll_period >=" in log, log[-1500:]


@pytest.mark.parametrize(("spec", "expect"), [
    ("exception=1.0:6", "answered exception 6"),
    ("drop=1.0", "No response"),
    ("delay=0.5", "No response"),  # later than the 0.3 s transaction time-out
    ("stall=0:5", "No response"),
])
def test_sim_injects_link_faults_from_the_command_line(tmp_path, spec, expect):
    sim = Sim(tmp_path, "--faults", spec)
    try:
        link = ModbusLink("127.0.0.1", sim.port, timeout=0.3)
        assert link.connect()
        with pytest.raises(ModbusLinkError, match=expect):
            link.read(1, "holding", 0x2103, 1)
        link.close()
    finally:
        sim.link.close()
        sim.kill()
        sim.log.close()


def test_sim_corrupts_rtu_frames_and_the_master_sees_a_bad_crc(tmp_path):
    with PtyLine(19200) as cable:
        sim = Sim(tmp_path, "--faults", "corrupt=1.0", serial=cable.drive_side)
        link = ModbusLink(serial=cable.master_side, baud=19200, timeout=0.3)
        try:
            assert link.connect()
            for _ in range(3):  # every reply fails its CRC; the serial line stays usable
                with pytest.raises(ModbusLinkError):
                    link.read(1, "holding", 0x2103, 1)
            assert link.connected
        finally:
            link.close()
            sim.stop()


# ---- a malformed command is a missing one (issue 13; moved from test_inputs.py) ------------------------------------
def test_the_driver_treats_malformed_and_foreign_commands_as_missing(tmp_path, probe):
    """The issue's worst case: ``name: [u], position: []`` crashed the driver, which left the
    drive in RUN. Now it is refused like a stranger's valid command, and so are bytes that are
    no JointState (counted "malformed"): the drive follows only the line's controller, and when
    only bad commands come the watchdog stops the pump."""
    probe.clear()
    sim = Sim(tmp_path)
    driver = start_driver(tmp_path, write_params(tmp_path, sim.port, **{"watchdog.timeout": 0.3}))
    intruder = Intruder(NS)
    try:
        deadline = time.monotonic() + 60
        while sim.output_hz() < 14.99:
            assert time.monotonic() < deadline, "drive never ran at 15 Hz"
            probe.command(15.0)
            time.sleep(0.02)
        legit = m.source_id(NS, "controller")
        intruder.wait_matched({m.COMMAND: 1})
        written = set()
        for _ in range(50):  # the controller keeps commanding 15 Hz; the stranger sends junk and 40 Hz
            probe.command(15.0)
            intruder.send(m.COMMAND, joint_state(["u"], [], time.time_ns(), legit), "length")
            intruder.send(m.COMMAND, joint_state(["u"], [40.0], time.time_ns(), ""), "source")
            intruder.send(m.COMMAND, m.CDR_LE + b"\x07" * 9, "malformed")  # bytes that are no JointState
            written.add(sim.command()[1])
            time.sleep(0.02)
        assert driver.poll() is None, "the driver died of a malformed command"
        assert max(written) <= 15.0, f"a stranger's command reached the drive: {sorted(written)}"
        # the line's 15 Hz is what the drive is given (a CI run once caught it at 11.3 Hz, ramping
        # back after a watchdog trip between two of the controller's commands: timing, not a leak)
        deadline = time.monotonic() + 10
        while sim.command() != (0x0012, 15.0):
            assert time.monotonic() < deadline, f"the drive does not follow the line's 15 Hz: {sim.command()}"
            probe.command(15.0)
            time.sleep(0.02)
        t_bad = time.monotonic()
        while time.monotonic() - t_bad < 3.0:  # now only malformed commands: as if none came
            intruder.send(m.COMMAND, joint_state(["u"], [], time.time_ns(), legit), "length")
            time.sleep(0.02)
        wait_for(lambda: sim.command() == (0x0011, 0.0), 5.0, "the watchdog's stop word")
        wait_for(lambda: sim.output_hz() == 0.0, 3.0, "drive output at 0 Hz")
        intruder.flush()
        assert driver.poll() is None
    finally:
        intruder.close()
        code = stop_process(driver)
        sim.stop()
    assert code == 0
    report = json.loads((tmp_path / "run" / "nodes" / "plant.json").read_text())
    assert report["refused"][m.COMMAND] == {"length": intruder.defects[(m.COMMAND, "length")],
                                            "malformed": intruder.defects[(m.COMMAND, "malformed")],
                                            "source": intruder.defects[(m.COMMAND, "source")]}
    assert report["watchdog_trips"] >= 1 and report["stop_written"] is True
    # the stranger is named (a CI run had rclpy's _NODE_NAME_UNKNOWN_ at every one of the
    # driver's looks, then 1 s apart; now it looks again after 0.1 s until the name is known)
    assert "/intruder" in report["foreign_publishers"][m.COMMAND], report["foreign_publishers"]
