"""The node graph as a user runs it: separate processes over Fast DDS, a real MCAP bag read
back by an independent decoder (mcap-ros2-support), supervision, parameters, namespaces."""

from __future__ import annotations

import itertools
import json
import os
import signal
import time
from pathlib import Path

import numpy as np
import pytest

from gluepump_bringup.bagtrace import trace_from_bag
from gluepump_bringup.scenario import Scenario
from gluepump_bringup.simulate import simulate

from support.runs import decode_bag, finish, node_pids, start_run, wait_running

NS = "/gluepump"
SAMPLE_TOPICS = ("flow", "state", "plant/truth", "setpoint", "observers/eso1", "observers/eso2",
                 "inverter/frequency_cmd", "inverter/frequency", "controller/status", "clock")


@pytest.fixture(scope="module")
def lockstep_run(tmp_path_factory) -> tuple[Path, int, dict]:
    out = tmp_path_factory.mktemp("lockstep") / "run"
    code, metrics, stderr = finish(start_run(out, "--scenario", "case2-sine", "--duration", "2"))
    return out, code, metrics | {"_stderr": stderr}


def test_lockstep_run_exits_zero_with_counts(lockstep_run):
    out, code, metrics = lockstep_run
    assert code == 0, metrics["_stderr"]
    assert metrics["status"] == "ok"
    assert metrics["mode"] == "lockstep"
    for topic in SAMPLE_TOPICS:
        assert metrics["messages_published"][f"{NS}/{topic}"] == 2000, topic
    assert metrics["messages_recorded"] == metrics["messages_published"]
    assert metrics["messages_lost"] == 0
    assert (out / "metrics.json").exists() and (out / "bag" / "metadata.yaml").exists()


def test_lockstep_trajectory_equals_headless(lockstep_run):
    out, _, _ = lockstep_run
    scenario = Scenario.load("case2-sine")
    headless = simulate(scenario, None, 2.0)
    graph = trace_from_bag(out / "bag", NS, scenario.dt)
    assert len(graph) == len(headless) == 2000
    np.testing.assert_allclose(graph["x1m"], headless["x1m"], rtol=0, atol=1e-9)
    np.testing.assert_allclose(graph["u"], headless["u"], rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(graph["xe2h"], headless["xe2h"], rtol=1e-12, atol=1e-9)


def test_gmd_a_open_loop_in_the_graph_equals_headless_with_dead_time_damping_and_drift(tmp_path):
    """The calibrated line through the nodes: the constant (open-loop) controller in the controller
    node, the plant node's dead time (115 samples), damped flowmeter and gain drift; 15 s at 10 Hz
    is past the dead time, and the graph's trajectory is the headless one."""
    out = tmp_path / "run"
    code, metrics, stderr = finish(start_run(out, "--scenario", "gmd-a", "--controller", "constant",
                                             "--duration", "15"))
    assert code == 0 and metrics["status"] == "ok", (metrics.get("failure"), stderr[-2000:])  # not settled yet
    assert metrics["controller"] == "constant" and metrics["messages_lost"] == 0
    scenario = Scenario.load("gmd-a")
    headless = simulate(scenario, "constant", 15.0)
    graph = trace_from_bag(out / "bag", NS, scenario.dt)
    assert len(graph) == len(headless) == 150
    np.testing.assert_array_equal(graph["u"], 25.0)
    d = scenario.build_line().dead_time.samples
    assert np.all(graph["x1"][: d + 1] == 0.0) and graph["x1"][-1] > 0.0  # the flow moves after the dead time
    for column in ("x1m", "x2m", "x1", "x3", "u_applied", "xe2"):
        np.testing.assert_allclose(graph[column], headless[column], rtol=1e-12, atol=1e-12, err_msg=column)


def test_gmd_a_shift_controller_in_the_graph_equals_headless(tmp_path):
    """PPC-SMDSC as gmd-a ships it for a shift (command filter, dead-time predictor over 115
    commands in flight, observer feedback, integral action) through the nodes: bit for bit the
    headless trajectory (docs/shift.md)."""
    out = tmp_path / "run"
    code, metrics, stderr = finish(start_run(out, "--scenario", "gmd-a", "--duration", "20"))
    assert code == 0 and metrics["controller"] == "ppc_smdsc", (metrics.get("failure"), stderr[-2000:])
    scenario = Scenario.load("gmd-a")
    headless = simulate(scenario, "ppc_smdsc", 20.0)
    graph = trace_from_bag(out / "bag", NS, scenario.dt)
    assert len(graph) == len(headless) == 200
    assert np.ptp(graph["u"]) > 1.0  # the law is acting, through the ramp
    for column in ("u", "u_applied", "x1m", "x1h", "x3h", "eps"):
        np.testing.assert_array_equal(graph[column], headless[column], err_msg=column)


def test_bag_reads_back_with_independent_decoder(lockstep_run):
    out, _, metrics = lockstep_run
    bag = decode_bag(out / "bag")
    for topic in SAMPLE_TOPICS:
        full = f"{NS}/{topic}"
        assert full in bag["messages"], f"{full} missing from the bag"
        schema = bag["schemas"][full]
        assert schema.encoding == "ros2msg" and schema.data, full
        assert bag["channels"][full].message_encoding == "cdr"
        assert "offered_qos_profiles" in bag["channels"][full].metadata
        assert len(bag["messages"][full]) == metrics["messages_published"][full]
        log_times = [t for t, _ in bag["messages"][full]]
        assert log_times == sorted(log_times), f"{full}: log times not monotonic"
        if topic != "clock":
            stamps = [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for _, m in bag["messages"][full]]
            assert all(b > a for a, b in itertools.pairwise(stamps)), f"{full}: stamps not increasing"
    flow = [m.position[0] for _, m in bag["messages"][f"{NS}/flow"]]
    assert np.all(np.isfinite(flow)) and abs(flow[-1] - 10.0) < 0.05
    assert "/diagnostics" in bag["messages"]


def test_killing_the_controller_ends_the_run_nonzero_with_a_readable_bag(tmp_path):
    out = tmp_path / "run"
    proc = start_run(out, "--scenario", "case2-sine", "--duration", "30")
    wait_running(out)
    time.sleep(1.0)
    pids = node_pids(out, "controller")
    assert pids, "controller process not found"
    killed_at = time.monotonic()
    for p in pids:
        os.kill(p, signal.SIGKILL)
    code, metrics, _stderr = finish(proc, timeout=60)
    assert code != 0
    assert metrics["status"] == "node_failed"
    assert "controller" in metrics["failure"] and "-9" in metrics["failure"], metrics["failure"]
    assert time.monotonic() - killed_at < 30  # detection is 20 ms polling; the rest is the ordered stop
    bag = decode_bag(out / "bag")  # finalized: has a summary, decodes
    assert len(bag["messages"][f"{NS}/state"]) > 100
    assert metrics["messages_recorded"][f"{NS}/state"] == metrics["messages_published"][f"{NS}/state"]


def test_a_supervisors_sigterm_stops_the_line_and_writes_the_metrics(tmp_path):
    """systemd, docker stop and timeout end a run with SIGTERM: the line is stopped in order,
    the bag finalized and metrics.json written, as for Ctrl-C (before, the bringup died at once
    and its nodes followed by their parent-death signal: no metrics)."""
    out = tmp_path / "run"
    proc = start_run(out, "--scenario", "case2-sine", "--duration", "30")
    wait_running(out)
    time.sleep(1.0)
    proc.send_signal(signal.SIGTERM)
    _stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 128 + signal.SIGTERM, stderr
    assert "interrupted (SIGTERM)" in stderr, stderr
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["failure"] == "interrupted" and metrics["exit_codes"]["plant"] == 0, metrics.get("exit_codes")
    bag = decode_bag(out / "bag")  # finalized: has a summary, decodes
    assert len(bag["messages"][f"{NS}/state"]) > 100


def test_two_namespaces_run_side_by_side_without_cross_talk(tmp_path):
    runs = {ns: tmp_path / ns for ns in ("line_a", "line_b")}
    procs = {
        "line_a": start_run(runs["line_a"], "--namespace", "line_a", "--scenario", "case2-sine", "--duration", "0.5"),
        "line_b": start_run(runs["line_b"], "--namespace", "line_b", "--scenario", "case2-noise", "--duration", "0.5"),
    }
    results = {ns: finish(p) for ns, p in procs.items()}
    for ns, (code, metrics, stderr) in results.items():
        assert code == 0, stderr
        assert metrics["messages_published"][f"/{ns}/state"] == 500
        topics = decode_bag(runs[ns] / "bag")["messages"]
        other = "line_b" if ns == "line_a" else "line_a"
        assert not [t for t in topics if t.startswith(f"/{other}/")], f"{ns} recorded {other}'s topics"
        # /diagnostics is shared by the domain: each bag holds its own line's statuses only
        statuses = {st.name for _, arr in topics["/diagnostics"] for st in arr.status}
        assert f"/{ns}/controller" in statuses and all(n.startswith(f"/{ns}/") for n in statuses), statuses
        scenario = Scenario.load("case2-sine" if ns == "line_a" else "case2-noise")
        headless = simulate(scenario, None, 0.5)
        graph = trace_from_bag(runs[ns] / "bag", f"/{ns}", scenario.dt)
        np.testing.assert_allclose(graph["x1m"], headless["x1m"], rtol=0, atol=1e-9)


def test_parameters_refuse_out_of_range_values_with_a_reason(tmp_path):
    import rclpy
    from rclpy.parameter import Parameter
    from rclpy.parameter_client import AsyncParameterClient

    out = tmp_path / "run"
    proc = start_run(out, "--namespace", "ptest", "--duration", "60")
    try:
        wait_running(out)
        rclpy.init()
        node = rclpy.create_node("param_tester")
        try:
            def set_params(target: str, params: list[Parameter]):
                client = AsyncParameterClient(node, target)
                assert client.wait_for_services(timeout_sec=20.0), f"{target} parameter services not found"
                future = client.set_parameters(params)
                rclpy.spin_until_future_complete(node, future, timeout_sec=20.0)
                assert future.done(), f"no answer from {target}"
                return future.result().results

            bad_gain = set_params("/ptest/controller", [Parameter("gains.k1", value=-5.0)])[0]
            assert not bad_gain.successful and bad_gain.reason, bad_gain
            good_gain = set_params("/ptest/controller", [Parameter("gains.k1", value=60.0)])[0]
            assert good_gain.successful, good_gain.reason
            read_only = set_params("/ptest/controller", [Parameter("envelope.rinf", value=1.0)])[0]
            assert not read_only.successful and read_only.reason
            too_high = set_params("/ptest/setpoint", [Parameter("setpoint.value", value=500.0)])[0]
            assert not too_high.successful and "maximum" in too_high.reason, too_high.reason
            nan = set_params("/ptest/setpoint", [Parameter("setpoint.value", value=float("nan"))])[0]
            assert not nan.successful and "nan" in nan.reason.lower(), nan.reason
            ok = set_params("/ptest/setpoint", [Parameter("setpoint.value", value=12.0)])[0]
            assert ok.successful, ok.reason
        finally:
            node.destroy_node()
            rclpy.shutdown()
    finally:
        proc.send_signal(signal.SIGINT)
        proc.communicate(timeout=60)
    # the refused values left the loop running on its last good values: the run stopped
    # only because we interrupted it, and the bag holds the line's samples
    assert (out / "bag" / "bag_0.mcap").exists()


def test_realtime_mode_runs_on_wall_clock_and_reports_timing(tmp_path):
    """Realtime: wall-clock timers, latest inputs. Timing is measured and reported, never
    asserted (the machine is shared); the loop must run, stay finite and move the flow."""
    out = tmp_path / "run"
    _code, metrics, stderr = finish(start_run(out, "--scenario", "gmd-a-fast", "--mode", "realtime", "--duration", "2"))
    assert metrics["mode"] == "realtime"
    assert metrics["status"] in ("ok", "messages_lost"), (metrics["status"], stderr)
    timing = metrics["timing"]
    for key in ("period_ms", "period_jitter_ms", "sensor_to_command_latency_ms"):
        assert timing[key]["p50"] is not None and timing[key]["p99"] >= timing[key]["p50"] >= 0, key
    assert 0.5 < timing["period_ms"]["p50"] < 5.0
    trace = trace_from_bag(out / "bag", NS, 0.001, hold_missing=True)
    flow = trace["x1"][np.isfinite(trace["x1"])]
    assert len(flow) > 500 and np.all(np.isfinite(flow))
    applied = trace["u_applied"][np.isfinite(trace["u_applied"])]
    # Driven at all, not how far: how far the 10 Hz/s ramp gets in 2 s depends on the machine's
    # load (a busy CI machine tripped the command watchdog once, at 2.6 Hz), which is timing.
    assert applied.max() > 0.5, ("the inverter was never driven", metrics["timing"])
    assert flow[-1] > flow[0], "the realtime loop did not move the flow"
    assert metrics["u_max_abs"] <= 50.0  # the inverter's limit
    # the bag keeps when each message was written (MCAP publish_time, the DDS source timestamp)
    # beside when the recorder took it (log_time): on one host's clock the
    # sample's instant (its stamp) <= its publication <= its recording
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    checked = 0
    with open(out / "bag" / "bag_0.mcap", "rb") as f:
        for _schema, channel, message, decoded in make_reader(f, decoder_factories=[DecoderFactory()]) \
                .iter_decoded_messages(topics=[f"{NS}/state", f"{NS}/inverter/frequency_cmd"]):
            stamp = decoded.header.stamp.sec * 10**9 + decoded.header.stamp.nanosec
            assert stamp <= message.publish_time < message.log_time, (channel.topic, stamp, message)
            checked += 1
    assert checked > 1000
