"""Whatever arrives on a topic or the command line, the line keeps running (issue 13).

Unit tests of the conversions and the input gate (no ROS graph); then the graph with real
processes: a stranger (``Intruder``, an rclpy node of its own in this process) publishes bad
messages on the line's input topics, a second publisher sends good-looking ones, the command
line gets values the scenario schema refuses. (The Modbus driver under malformed commands:
test/test_modbus.py; the schema's ranges: test/unit/test_input_ranges.py.)
"""

from __future__ import annotations

import math
import random
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from gluepump_bringup.scenario import Scenario
from gluepump_bringup.simulate import run_headless
from gluepump_common import messages as m

from support.checks import assert_same_metrics
from support.ros import (
    INPUT_NAMES,
    REALTIME_UNSEEN,
    Intruder,
    assert_every_message_refused_by_every_reader,
    joint_state,
    refused_by,
    reports,
)
from support.runs import decode_bag, finish, line_params, slow_realtime_scenario, start_run, wait_running

DT_NS = 1_000_000


# ---- the conversions, without ROS --------------------------------------------------------
@pytest.mark.parametrize(("names", "values", "reason"), [
    (["foo"], [1.0], "names"),
    (["yd", "yd_dot", "yd_ddot"], [1.0, 0.0, 0.0], "names"),
    (["yd", "yd", "yd_dot", "yd_ddot", "yd_dddot"], [1.0] * 5, "names"),
    (list(m.SETPOINT_NAMES), [5.0], "length"),
    (list(m.SETPOINT_NAMES), [], "length"),
    (list(m.SETPOINT_NAMES), [1.0] * 6, "length"),
    (list(m.SETPOINT_NAMES), [1.0] * 4, "length"),  # a setpoint from before the segment fields
    (list(m.SETPOINT_NAMES), [math.nan, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0], "nonfinite"),
    (list(m.SETPOINT_NAMES), [1.0, math.inf, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0], "nonfinite"),
    (list(m.SETPOINT_NAMES), [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, math.nan, 0.0, 0.0], "nonfinite"),
])
def test_a_malformed_message_is_a_typed_refusal_never_an_index_error(names, values, reason):
    with pytest.raises(m.MessageRefused) as refused:
        m.setpoint_from_msg(joint_state(names, values))
    assert refused.value.reason == reason
    assert isinstance(refused.value, ValueError)  # callers that caught ValueError still do


def test_the_conversion_takes_names_in_any_order_and_extra_names():
    names = ["extra", "yd_dddot", "yd", "yd_ddot", "yd_dot", "segment_side", "segment_nu", "segment_rho0",
             "segment_t0", "segment"]
    msg = joint_state(names, [9.0, 4.0, 1.0, 3.0, 2.0, 9.0, 8.0, 7.0, 6.0, 5.0], 7 * DT_NS)
    stamp, ref = m.setpoint_from_msg(msg)
    assert stamp == 7 * DT_NS and list(ref) == [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0]


def test_the_command_conversion_refuses_the_issues_empty_command():
    with pytest.raises(m.MessageRefused, match="length"):
        m.command_from_msg(joint_state(["u"], []))


def test_lockstep_stamps_must_be_the_next_sample():
    gate = m.StampGate(1e-3, "lockstep")
    gate.check(0, 0)
    gate.check(DT_NS, 0)
    for stamp, reason in ((DT_NS, "backwards"), (0, "backwards"), (3 * DT_NS, "future"),
                          (2 * DT_NS + 1, "clock"), (-DT_NS, "clock")):
        with pytest.raises(m.MessageRefused) as refused:
            gate.check(stamp, 0)
        assert refused.value.reason == reason, stamp
    gate.check(2 * DT_NS, 0)  # a refusal leaves the stream where it was


def test_realtime_stamps_must_be_on_the_wall_clock_and_not_go_back():
    now = 1_800_000_000 * 10**9
    gate = m.StampGate(1e-3, "realtime")
    gate.check(now - 5 * DT_NS, now)
    gate.check(now - 5 * DT_NS, now)  # the same stamp again: a controller holding its safe command
    cases = ((now - 6 * DT_NS, "backwards"), (now + int(1e9), "future"), (5 * 10**9, "clock"),
             (now + int(3600e9), "clock"), (now - int(120e9), "clock"))
    for stamp, reason in cases:
        with pytest.raises(m.MessageRefused) as refused:
            gate.check(stamp, now)
        assert refused.value.reason == reason, stamp
    gate.check(now + int(m.FUTURE_TOLERANCE_S * 0.5e9), now)  # a small clock offset between hosts


def test_the_source_id_is_read_from_serialized_bytes_as_from_the_message():
    from rclpy.serialization import serialize_message

    for frame in ("", "/gluepump/plant@r1a2b3c4d", "/x" * 40):
        msg = joint_state(m.STATE_NAMES, [1.0, 2.0, 3.0], 123 * DT_NS, frame)
        assert m.frame_id_of(serialize_message(msg)) == frame.encode()


def test_the_input_gate_takes_its_source_only():
    source = m.source_id("/gluepump", "setpoint", "abcd1234")
    assert source == "/gluepump/setpoint@abcd1234"
    gate = m.InputGate(source, m.setpoint_from_msg, 1e-3, "lockstep")
    good = [10.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    for frame in ("", "/gluepump/setpoint", "/gluepump/setpoint@ffffffff", "/line_b/setpoint@abcd1234"):
        with pytest.raises(m.MessageRefused, match="source"):
            gate.take(joint_state(m.SETPOINT_NAMES, good, 0, frame), 0)
    stamp, ref = gate.take(joint_state(m.SETPOINT_NAMES, good, 0, source), 0)
    assert stamp == 0 and ref[0] == 10.0


def test_a_strangers_placeholder_name_is_replaced_once_discovery_brings_its_name():
    """Before discovery has brought a node's name, rclpy's graph gives a placeholder: it is
    listed only until the next look, which comes after 0.1 s instead of 1 s."""
    from gluepump_common.node_base import UNNAMED_NODE, GluepumpNode

    unnamed = f"/_NODE_NAMESPACE_UNKNOWN_/{UNNAMED_NODE}"
    looks = iter([[unnamed], [unnamed, "/other"], ["/intruder", "/other"], []])

    class Stub:
        def __init__(self):
            self.foreign_publishers, self.diag_values, self._graph_period = {}, {}, {}

        def _strangers(self, topic):
            return next(looks)

    stub = Stub()
    name = GluepumpNode._name_strangers.__get__(stub)
    name(m.COMMAND)
    assert stub.foreign_publishers[m.COMMAND] == {unnamed} and stub._graph_period[m.COMMAND] == 0.1
    name(m.COMMAND)
    assert stub.foreign_publishers[m.COMMAND] == {unnamed, "/other"}
    name(m.COMMAND)
    assert stub.foreign_publishers[m.COMMAND] == {"/intruder", "/other"} and stub._graph_period[m.COMMAND] == 1.0
    name(m.COMMAND)  # gone from the graph: a named stranger stays named in the report
    assert stub.foreign_publishers[m.COMMAND] == {"/intruder", "/other"}
    assert "_NODE_" not in stub.diag_values[f"foreign publishers {m.COMMAND}"]


def test_every_joint_state_converts_or_is_refused():
    """Seeded random JointStates: the conversion is total (values or MessageRefused)."""
    rng = random.Random(13)
    pool = ["u", "x1", "x2", "x3", "yd", "foo", "", "yd_dot"]
    for _ in range(2000):
        names = [rng.choice(pool) for _ in range(rng.randrange(0, 6))]
        values = [rng.choice([0.0, 1.0, -1e300, math.nan, math.inf, rng.uniform(-1e6, 1e6)])
                  for _ in range(rng.randrange(0, 7))]
        try:
            _stamp, got = m.state_from_msg(joint_state(names, values))
        except m.MessageRefused as exc:
            assert exc.reason in ("names", "length", "nonfinite")
        else:
            assert got.shape == (3,) and np.all(np.isfinite(got))


# ---- the command line: refused before any node starts (the ranges themselves: unit/test_input_ranges.py)
@pytest.mark.parametrize(("args", "words"), [
    (["--duration", "1e9"], "--duration"), (["--duration", "inf"], "--duration"),
    (["--duration", "nan"], "--duration"), (["--duration", "0"], "--duration"),
    (["--duration", "30000"], "--long-run"), (["--duration", "1e9", "--long-run"], "--duration"),
    (["--controller", "nosuch"], "--controller"), (["--lockstep-timeout", "1e4"], "--lockstep-timeout"),
])
def test_a_bad_option_stops_the_bringup_naming_it_before_any_node_starts(tmp_path, args, words):
    out = tmp_path / "run"
    proc = subprocess.run([sys.executable, "-m", "gluepump_bringup.run", "--out", str(out), *args],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2, proc.stderr
    assert words in proc.stderr and "error:" in proc.stderr, proc.stderr
    assert not out.exists(), "something started before the option was refused"


def test_a_duration_beyond_an_hour_starts_every_node(tmp_path):
    """--duration 5000 used to start the graph and kill every node with an rclpy
    InvalidParameterValueException (the nodes' range stopped at 3600 s). The bringup is started
    with SIGINT ignored, as a background job of a non-interactive shell is: a SIGINT must still
    stop the line (before, Python kept it ignored, the run went on and its nodes with it)."""
    out = tmp_path / "run"
    proc = start_run(out, "--namespace", "long", "--duration", "5000",
                     preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN))
    try:
        wait_running(out)
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.communicate(timeout=120)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.communicate()
            raise
    assert proc.returncode == 130, "SIGINT did not stop the run"
    logs = "".join(p.read_text(errors="replace") for p in (out / "logs").glob("*.log"))
    assert "InvalidParameterValue" not in logs
    assert "all nodes ready; running 5000000 samples" in logs


# ---- a stranger on the graph ------------------------------------------------------------------
def scripted_attack(intruder: Intruder, ns: str, run_id: str, dt: float, mode: str) -> None:
    """The issue's cases, each once per topic where it applies, each with a known reason."""
    dt_ns = round(dt * 1e9)
    now = time.time_ns if mode == "realtime" else (lambda: 0)
    base = (now() // dt_ns) * dt_ns if mode == "realtime" else 3 * dt_ns  # a plausible stamp
    for topic, names in INPUT_NAMES.items():
        legit = m.source_id(ns, m.TOPOLOGY[topic][0], run_id)
        good = [1.0] * len(names)
        if topic == m.SETPOINT:
            good = [20.0, *[0.0] * (len(names) - 1)]
        cases = [
            (["foo"], [1.0], legit, base, "names"),
            (list(names), [5.0] * (len(names) - 1), legit, base, "length"),  # the issue's short position
            (list(names), [math.nan, *good[1:]], legit, base, "nonfinite"),
            (list(names), good, "", base, "source"),  # a second publisher's good-looking message
            (list(names), good, m.source_id(ns, m.TOPOLOGY[topic][0], "0badc0de"), base, "source"),  # a 2nd bringup
            (list(names), [math.inf, *good[1:]], "", base, "source"),
        ]
        if mode == "lockstep":
            cases += [(list(names), good, legit, 10**15, "future"), (list(names), good, legit, 0, "backwards"),
                      (list(names), good, legit, base + 1, "clock")]
        else:
            cases += [(list(names), good, legit, now() + 5 * 10**9, "future"),
                      (list(names), good, legit, now() - 5 * 10**9, "backwards"),
                      (list(names), good, legit, 10**9, "clock")]
        for msg_names, values, frame, stamp, defect in cases:
            intruder.send(topic, joint_state(msg_names, values, stamp, frame), defect)
            time.sleep(0.002)
    for bad in (math.nan, math.inf, -1.0, 1e6):  # the issue's setpoints, from a stranger
        intruder.send(m.SETPOINT, joint_state(m.SETPOINT_NAMES, [bad, *[0] * 8], base), "source")


def test_a_stranger_on_every_input_of_a_lockstep_run_changes_nothing(tmp_path):
    """Malformed, foreign and mistimed messages on every input: every node keeps running,
    every message is refused by every reader and counted by reason, the stranger is named,
    and the metrics are the clean run's (the headless simulator's, bit for bit)."""
    ns, duration = "/strangers", 2.0
    out = tmp_path / "run"
    intruder = Intruder(ns)
    try:
        proc = start_run(out, "--namespace", ns, "--scenario", "case2-sine", "--duration", str(duration))
        # matched before the run starts (the line's readers exist from their nodes' start): a lockstep
        # run is over in seconds, and with the nodes' quick discovery (config/fastdds.xml) the run
        # began 1-2 s after the start, and once ended before this stranger had all its readers
        intruder.wait_matched()
        wait_running(out)
        intruder.wait_running(0.3)
        scripted_attack(intruder, *line_params(out), 1e-3, "lockstep")
        intruder.flush()
        assert intruder.running(), "the attack outlasted the run: make the run longer"
        code, metrics, stderr = finish(proc)
    finally:
        intruder.close()
    assert code == 0 and metrics["status"] == "ok", (metrics.get("failure"), stderr[-2000:])
    assert all(c == 0 for c in metrics["exit_codes"].values()), metrics["exit_codes"]
    assert_every_message_refused_by_every_reader(out, intruder)
    got = reports(out)
    for (topic, defect), n in intruder.defects.items():
        for reader in m.TOPOLOGY[topic][1]:
            assert refused_by(got[reader], topic)[defect] == n, (reader, topic, defect, got[reader]["refused"])
        assert "/intruder" in got[m.TOPOLOGY[topic][1][0]]["foreign_publishers"][topic]
    assert metrics["inputs_refused"]["controller"][m.SETPOINT]["source"] >= 4
    assert metrics["messages_lost"] == 0  # the line's own messages, counted apart from the stranger's
    # the recorder counts by the source id: a stranger's message that copied it counts as the line's
    copied = sum(n for (topic, defect), n in intruder.defects.items() if topic == m.SETPOINT and defect != "source")
    assert metrics["messages_recorded"][f"{ns}/{m.SETPOINT}"] == metrics["messages_published"][
        f"{ns}/{m.SETPOINT}"] + copied
    headless = run_headless(Scenario.load("case2-sine"), None, duration)[1]
    assert_same_metrics(metrics, headless)
    # the bag keeps the stranger's messages (what happened); the trace took none of them
    bag = decode_bag(out / "bag")["messages"]
    assert len(bag[f"{ns}/{m.SETPOINT}"]) == metrics["messages_published"][f"{ns}/{m.SETPOINT}"] + intruder.sent[
        m.SETPOINT]


def test_a_second_setpoint_publisher_is_refused_and_named_in_realtime(tmp_path):
    """The issue's realtime case: a valid setpoint from a second publisher used to be obeyed
    half the time. It is refused; the controller's setpoint (controller/status) stays the line's,
    /diagnostics names the stranger, and the metrics' setpoint is the one the loop used."""
    ns = "/second"
    out = tmp_path / "run"
    scenario_file = slow_realtime_scenario(tmp_path, 8.0)  # 4 s was outlasted on a loaded CI machine
    intruder = Intruder(ns, name="recipe_tool")
    try:
        proc = start_run(out, "--namespace", ns, "--scenario", str(scenario_file), "--mode", "realtime")
        intruder.wait_matched()
        wait_running(out)
        intruder.wait_running(0.5)
        end = time.monotonic() + 1.5
        while time.monotonic() < end:  # 15 L/min (under max_flow), well-formed, on the wall clock: only the source
            intruder.send(m.SETPOINT, joint_state(m.SETPOINT_NAMES, [15.0, *[0] * 8], time.time_ns(), ""), "source")
            time.sleep(0.01)
        intruder.flush(unseen=REALTIME_UNSEEN)
        assert intruder.running(), "the attack outlasted the run: make the run longer"
        code, metrics, stderr = finish(proc)
    finally:
        intruder.close()
    # the run's own exit rule: 0 only for ok (a loaded machine may make the recorder lose some)
    assert metrics["status"] in ("ok", "messages_lost") and code == (metrics["status"] != "ok"), (
        code, metrics["status"], metrics.get("failure"), metrics.get("messages_lost"), stderr[-2000:])
    assert_every_message_refused_by_every_reader(out, intruder, REALTIME_UNSEEN)
    controller = reports(out)["controller"]
    assert refused_by(controller, m.SETPOINT)["source"] == sum(refused_by(controller, m.SETPOINT).values())
    assert "/recipe_tool" in controller["foreign_publishers"][m.SETPOINT]
    bag = decode_bag(out / "bag")["messages"]
    used = [msg.position[list(msg.name).index("yd")] for _, msg in bag[f"{ns}/{m.STATUS}"]]
    assert used and max(used) < 15.0, "the stranger's setpoint reached the law"
    diag = [kv.value for _, arr in bag["/diagnostics"] for st in arr.status for kv in st.values
            if st.name == f"{ns}/controller" and kv.key == f"foreign publishers {m.SETPOINT}"]
    assert diag and "/recipe_tool" in diag[-1], "the stranger is not named on /diagnostics"
