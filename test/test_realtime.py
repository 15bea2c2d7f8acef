"""Realtime keeps real time: the wall schedule and its metrics (unit tests against analytic
answers), a stalled peer or a stalled plant (real node processes, SIGSTOP), the progress line
and the prompt end of a run whose node died."""

from __future__ import annotations

import json
import os
import pty
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from gluepump_common.realtime import (
    WallSchedule,
    awaited_window,
    clock_drift_s,
    realtime_request_from_env,
    request_realtime,
    run_start_ns,
    start_grid_ns,
)

from support.runs import decode_bag, finish, node_pids, start_run, wait_running

pytestmark = pytest.mark.wallclock  # realtime runs: wall-clock periods, latency and stalls are what they check

NS = "/gluepump"
PLANT_TOPICS = ("flow", "state", "plant/truth", "inverter/frequency")


# ---- the time base, ROS-free -----------------------------------------------------------------
def test_clock_drift_is_the_last_sample_time_minus_the_wall_time_elapsed():
    dt = 0.001
    k = np.arange(1000)
    held = 5.0 + k * dt  # a clock that holds: taken at its time (any wall origin)
    assert clock_drift_s(k * dt, held) == pytest.approx(0.0, abs=1e-12)
    stretched = 5.0 + k * dt * 1.765  # the run: 60 s of samples in 105.9 s of wall
    assert clock_drift_s(k * dt, stretched) == pytest.approx(-0.999 * 0.765, rel=1e-9)
    late_last = held.copy()
    late_last[-1] += 0.25  # the last sample taken 0.25 s late
    assert clock_drift_s(k * dt, late_last) == pytest.approx(-0.25, rel=1e-9)
    assert clock_drift_s([0.0], [1.0]) is None
    with pytest.raises(ValueError, match="wall times"):
        clock_drift_s([0.0, 1.0], [0.0])


def test_the_wall_schedule_keeps_sample_k_at_t0_plus_k_dt_and_counts_late_ones():
    dt = 0.01
    sched = WallSchedule(dt)
    t0 = sched.start(wall_ns=1_234_567_890_123, mono=100.0)
    grid = start_grid_ns(dt)
    assert grid == 1_000_000_000  # 100 samples of 10 ms, capped at 1 s
    assert t0 % grid == 0 and 0 <= t0 - 1_234_567_890_123 < grid  # the next grid point
    assert sched.mono0 == pytest.approx(100.0 + (t0 - 1_234_567_890_123) * 1e-9)
    assert sched.stamp_ns(7) == t0 + 7 * 10_000_000
    assert sched.due_index(sched.mono0 - 1e-4) == -1
    assert sched.due_index(sched.mono0) == 0
    assert sched.due_index(sched.mono0 + 3.5 * dt) == 3
    # a stall of 1 s: on resume, samples 0..100 are due; all but the newest are late by >= dt
    resume = sched.mono0 + 1.0 + 1e-4
    due = sched.due_index(resume)
    assert due == 100
    late = [sched.count_if_late(k, resume) for k in range(due + 1)]
    assert sum(late) == sched.overruns == 100 and not late[-1]
    # every node finds the same t0 from any of the run's first samples
    assert {run_start_ns(sched.stamp_ns(k), dt) for k in range(100)} == {t0}
    assert run_start_ns(sched.stamp_ns(100), dt) != t0  # beyond the grid: the limit is real
    assert start_grid_ns(0.001) == 100_000_000 and start_grid_ns(0.1) == 1_000_000_000


def test_realtime_os_requests_are_optional_and_refusals_reported(monkeypatch):
    assert realtime_request_from_env({}) == (0, None, True)  # SCHED_FIFO is opt-in
    assert realtime_request_from_env({"GLUEPUMP_RT_PRIORITY": "0", "GLUEPUMP_RT_CPUS": "0,1",
                                      "GLUEPUMP_RT_LOCK": "0"}) == (0, {0, 1}, False)
    with pytest.raises(ValueError, match="GLUEPUMP_RT_PRIORITY"):
        realtime_request_from_env({"GLUEPUMP_RT_PRIORITY": "200"})
    with pytest.raises(ValueError, match="GLUEPUMP_RT_CPUS"):
        realtime_request_from_env({"GLUEPUMP_RT_CPUS": "a,b"})
    assert request_realtime(0, None, False) == {"scheduler": "not asked (SCHED_OTHER)", "affinity": "not asked",
                                                "memory_lock": "not asked"}

    def refuse(*_args):
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", refuse)  # as for a user without CAP_SYS_NICE
    monkeypatch.setattr(os, "sched_setaffinity", refuse)
    got = request_realtime(10, {0}, False)
    assert got["scheduler"].startswith("refused") and "not permitted" in got["scheduler"]
    assert got["affinity"].startswith("refused")


def test_the_awaited_window_lies_around_the_next_samples_instant():
    # sample stamped 30 ms ago on the system clock: the next one's instant is dt - 30 ms from now
    wall_ns, mono = 5_000_000_000, 100.0
    start, end = awaited_window(wall_ns - 30_000_000, 0.1, 0.003, 0.02, wall_ns=wall_ns, mono=mono)
    assert start == pytest.approx(100.0 + 0.07 - 0.003, abs=1e-12)
    assert end == pytest.approx(100.0 + 0.07 + 0.02, abs=1e-12)


def test_the_sample_path_runs_in_priority_order_and_drops_below_it_once_answered():
    """Under SCHED_FIFO (GLUEPUMP_RT_PRIORITY = P) whichever node a sample is at outranks the
    nodes it has left or not reached: the plant's DDS threads (the command's arrival) first,
    the observers (their estimates), the controller, the setpoint node; the recorder below P, and
    a node that answered its sample drops to P - 1 (node_base.OFF_PATH)."""
    from gluepump_bringup.recorder_node import RecorderNode
    from gluepump_bringup.setpoint_node import SetpointNode
    from gluepump_common.node_base import OFF_PATH, path_priority
    from gluepump_controller.controller_node import ControllerNode
    from gluepump_observers.eso1_node import Eso1Node
    from gluepump_observers.eso2_node import Eso2Node
    from gluepump_plant.plant_node import PlantNode

    def at(node, base=20):
        return path_priority(base, node.PATH_PRIORITY)

    assert at(PlantNode) > at(Eso1Node) == at(Eso2Node) > at(ControllerNode) > at(SetpointNode) > 20
    assert at(RecorderNode) < 20 and path_priority(20, OFF_PATH) < min(at(n) for n in (
        PlantNode, Eso1Node, Eso2Node, ControllerNode, SetpointNode))
    assert path_priority(20, PlantNode.LOOP_PRIORITY) < at(ControllerNode)  # its loop yields to the path
    assert path_priority(0, 4) == 0  # no priority asked: SCHED_OTHER for every node
    assert path_priority(99, 4) == 99 and path_priority(1, OFF_PATH) == 1  # within SCHED_FIFO's 1..99


# ---- the node graph --------------------------------------------------------------------------
def line_rate_scenario(tmp_path: Path, **actuator: float) -> Path:
    """gmd-a at a fieldbus rate (100 Hz): the writers' keep-last 1000 holds 10 s of samples, so a
    reader stopped for a few seconds misses nothing once it runs again."""
    fields = {"ramp_rate": 100.0, "watchdog_timeout": 0.3, **actuator}
    path = tmp_path / "gmd-line.yaml"
    path.write_text("extends: gmd-a\nname: gmd-line\nsample_time: 0.01\n"
                    f"actuator: {{{', '.join(f'{k}: {v}' for k, v in fields.items())}}}\n")
    return path


def stop_for(pids: list[int], seconds: float) -> float:
    """SIGSTOP the processes for ``seconds``; returns the system time of the stop."""
    stopped_at = time.time()
    for pid in pids:
        os.kill(pid, signal.SIGSTOP)
    try:
        time.sleep(seconds)
    finally:
        for pid in pids:
            os.kill(pid, signal.SIGCONT)
    return stopped_at


def applied_by_stamp(bag: dict) -> tuple[np.ndarray, np.ndarray]:
    truth = bag["messages"][f"{NS}/plant/truth"]
    stamps = np.array([m.header.stamp.sec + m.header.stamp.nanosec * 1e-9 for _, m in truth])
    applied = np.array([m.position[list(m.name).index("u_applied")] for _, m in truth])
    return stamps, applied


@pytest.mark.parametrize("stopped", [("controller", "recorder"), ("eso1", "eso2")])
def test_stopped_readers_do_not_stall_the_plant(tmp_path, stopped):
    """Realtime at 100 Hz: readers of the plant's topics are SIGSTOPped for 3 s (alive, not
    reading): the controller and the recorder (state, flow, truth, frequency), or both
    observers (state, frequency). The plant's loop keeps its schedule, and the applied frequency
    ramps (100 Hz/s) to the safe command (0 Hz) on time: through the plant's watchdog (0.3 s)
    when the controller is stopped, through the controller's stale inputs (20 samples) when the
    observers are; a stopped recorder gets every sample once it runs again (the plant's writers
    never waited for it). The issue's case, and CI's of 2026-12-15, was the first: the plant's
    loop froze 2.0 s in Fast DDS's shared-memory health check (config/fastdds.xml)."""
    out = tmp_path / "run"
    proc = start_run(out, "--scenario", str(line_rate_scenario(tmp_path)), "--mode", "realtime", "--duration", "9")
    wait_running(out)
    time.sleep(3.0)  # the inverter ramps toward the controller's command (~24 Hz)
    stopped_at = stop_for([pid for node in stopped for pid in node_pids(out, node)], 3.0)
    code, metrics, stderr = finish(proc, timeout=120)
    report = json.loads((out / "nodes" / "plant.json").read_text())
    timing = report["timing"]
    if "controller" in stopped:
        assert report["watchdog_trips"] >= 1, stderr
    assert timing["period_ms"]["max"] < 300.0, timing  # the loop never froze (the issue: 2008 ms)
    assert abs(timing["clock_drift_s"]) < 0.2, timing
    stamps, applied = applied_by_stamp(decode_bag(out / "bag"))
    dt = 0.01
    assert np.allclose(np.diff(stamps), dt, atol=1e-6), "a plant sample is missing from the bag"
    before = applied[stamps < stopped_at]
    assert before.size and before[-1] > 10.0, "the inverter was not running before the stop"
    # watchdog 0.3 s, then the ramp from <= 50 Hz at 100 Hz/s: 0 Hz by 0.8 s; 0.7 s of margin
    on_time = applied[(stamps > stopped_at + 1.5) & (stamps < stopped_at + 3.0)]
    assert on_time.size > 100 and on_time.max() <= 1e-9, (
        f"applied frequency 1.5-3 s after the stop: {on_time.min() if on_time.size else None}..{on_time.max()}")
    assert metrics["messages_lost"] == 0, metrics["messages_recorded"]
    assert code == 0 or metrics["status"] != "ok", stderr


def test_a_stalled_realtime_plant_catches_up_on_the_wall_clock_and_counts_overruns(tmp_path):
    """The plant itself is SIGSTOPped for 1 s: when it runs again it steps the 100 samples it
    was late for (with the command it holds; their truth is published, their measurements are
    not), counts them as overruns, and its stamps stay on the wall clock (stamp of sample k =
    t0 + k dt, recorded at about that time), instead of stretching the run by the stall."""
    out = tmp_path / "run"
    duration, dt = 6.0, 0.01
    proc = start_run(out, "--scenario", str(line_rate_scenario(tmp_path)), "--mode", "realtime",
                     "--duration", str(duration))
    wait_running(out)
    time.sleep(2.0)
    stopped_at = stop_for(node_pids(out, "plant"), 1.0)
    code, metrics, stderr = finish(proc, timeout=120)
    timing = metrics["timing"]
    assert timing["overruns"] >= 90, timing  # 1 s at 100 Hz, less the samples' share of the second
    assert abs(timing["clock_drift_s"]) < 0.2, timing  # stretched, it would be about -1 s
    bag = decode_bag(out / "bag")
    t0 = run_start_ns(bag["messages"][f"{NS}/plant/truth"][0][1].header.stamp.sec * 10**9
                      + bag["messages"][f"{NS}/plant/truth"][0][1].header.stamp.nanosec, dt)
    for topic in PLANT_TOPICS:
        msgs = bag["messages"][f"{NS}/{topic}"]
        stamps = np.array([m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for _, m in msgs])
        k = list(np.round((stamps - t0) / (dt * 1e9)).astype(int))
        if topic in ("plant/truth", "inverter/frequency"):  # the physics: every sample, once
            assert k == list(range(round(duration / dt))), topic
        else:  # measurements: each once; missing exactly the ones stepped late
            assert k == sorted(set(k)) and len(k) == round(duration / dt) - timing["overruns"], topic
    truth = bag["messages"][f"{NS}/plant/truth"]
    stamp = np.array([m.header.stamp.sec + m.header.stamp.nanosec * 1e-9 for _, m in truth])
    recorded = np.array([t for t, _ in truth]) * 1e-9
    after = stamp > stopped_at + 2.0  # well after the catch-up
    assert after.sum() > 100
    lag = recorded[after] - stamp[after]
    assert np.median(lag) < 0.05 and lag.max() < 0.5, (np.median(lag), lag.max())  # stretched: ~1 s
    assert stamp[-1] - stamp[0] == pytest.approx(duration - dt, abs=1e-6)
    assert code == 0 or metrics["status"] != "ok", stderr


def run_with_terminal_stderr(out: Path, *args: str) -> tuple[int, str, str]:
    """The bringup with stderr on a pseudo-terminal (where the progress line shows) and stdout
    on a pipe. Returns (exit code, stdout, what the terminal got)."""
    master, slave = pty.openpty()
    cmd = [sys.executable, "-m", "gluepump_bringup.run", "--out", str(out), "--no-report", *args]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=slave, text=True)
    os.close(slave)
    chunks = []
    while True:
        try:
            data = os.read(master, 4096)
        except OSError:  # EIO: the terminal's other end closed
            break
        if not data:
            break
        chunks.append(data)
    stdout = proc.stdout.read()
    proc.wait(timeout=60)
    os.close(master)
    return proc.returncode, stdout, b"".join(chunks).decode(errors="replace")


def test_progress_goes_to_a_terminal_stderr_and_never_to_stdout_under_json(tmp_path):
    code, stdout, terminal = run_with_terminal_stderr(tmp_path / "a", "--scenario", "case2-sine", "--duration",
                                                      "1.5", "--json")
    assert code == 0, terminal
    lines = [line for line in stdout.splitlines() if line.strip()]
    assert len(lines) == 1 and json.loads(lines[0])["status"] == "ok", stdout
    assert "[gluepump] t " in terminal and "real time" in terminal and "controller:" in terminal, terminal
    assert "[gluepump] t " not in stdout
    code, stdout, terminal = run_with_terminal_stderr(tmp_path / "b", "--scenario", "case2-sine", "--duration",
                                                      "1.5", "--json", "--quiet")
    assert code == 0 and "[gluepump] t " not in terminal, terminal
    # not a terminal: no progress either (the killed-node test below checks its piped stderr)


#: this machine is shared and loaded (2 cores, ~5 engineers): 2 s is the target, the margin is for
#: reading the bag and for the interpreter's exit; the line itself stops in about 0.5 s here
DEATH_EXIT_BOUND_S = 2.0 + 1.5


def test_a_killed_node_ends_the_run_promptly_with_the_bag_finalized_naming_the_node(tmp_path):
    out = tmp_path / "run"
    proc = start_run(out, "--scenario", str(line_rate_scenario(tmp_path)), "--mode", "realtime", "--duration", "60")
    wait_running(out)
    time.sleep(2.0)
    pids = node_pids(out, "eso1")
    assert pids
    killed_at = time.monotonic()
    for pid in pids:
        os.kill(pid, signal.SIGKILL)
    code, metrics, stderr = finish(proc, timeout=60)
    exit_after = time.monotonic() - killed_at
    assert code != 0 and metrics["status"] == "node_failed"
    assert "node eso1 exited with code -9" in metrics["failure"], metrics["failure"]
    assert "node eso1 exited with code -9; stopping the line and finalizing the bag" in stderr, stderr
    assert "line stopped and bag finalized in" in stderr
    assert "[gluepump] t " not in stderr  # a pipe, not a terminal: no progress line
    assert exit_after < DEATH_EXIT_BOUND_S, f"the bringup exited {exit_after:.2f} s after the kill; {stderr}"
    bag = decode_bag(out / "bag")  # finalized: its summary reads
    assert len(bag["messages"][f"{NS}/state"]) > 100
    assert metrics["messages_recorded"][f"{NS}/state"] == metrics["messages_published"][f"{NS}/state"]


def test_a_run_time_setpoint_change_rearms_the_envelope_and_is_reported_on_diagnostics(tmp_path):
    """Realtime gmd-a (10 Hz), 12 s: `ros2 param set .../setpoint setpoint.value 12.0` after the
    line runs. The setpoint node shapes the change (1 s asked; the pump needs ~51 s) and says why,
    the controller re-arms once and says so on /diagnostics, and controller/status carries the
    new segment (the metrics count one re-arm, from the bag)."""
    import rclpy
    from rclpy.parameter import Parameter
    from rclpy.parameter_client import AsyncParameterClient

    out = tmp_path / "run"
    proc = start_run(out, "--scenario", "gmd-a", "--mode", "realtime", "--duration", "12")
    try:
        wait_running(out)
        time.sleep(2.0)
        rclpy.init()
        node = rclpy.create_node("rearm_tester")
        try:
            client = AsyncParameterClient(node, f"{NS}/setpoint")
            assert client.wait_for_services(timeout_sec=20.0), "setpoint parameter services not found"
            future = client.set_parameters([Parameter("setpoint.value", value=12.0)])
            rclpy.spin_until_future_complete(node, future, timeout_sec=20.0)
            assert future.done() and future.result().results[0].successful, future.result()
        finally:
            node.destroy_node()
            rclpy.shutdown()
        code, metrics, stderr = finish(proc, timeout=120)
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            proc.communicate(timeout=60)
    assert metrics["envelope_rearms"] == 1, (metrics.get("failure"), stderr[-2000:])
    bag = decode_bag(out / "bag")
    values: dict[str, dict[str, str]] = {}
    for _, arr in bag["messages"]["/diagnostics"]:
        for status in arr.status:
            values.setdefault(status.name, {}).update({kv.key: kv.value for kv in status.values})
    ctrl, setpoint = values[f"{NS}/controller"], values[f"{NS}/setpoint"]
    assert ctrl["envelope_rearms"] == "1" and "re-armed" in ctrl["last_rearm"], ctrl
    assert setpoint["setpoint_changes"] == "1" and "shaped" in setpoint["last_change"], setpoint
    segments = [m.position[list(m.name).index("segment")] for _, m in bag["messages"][f"{NS}/controller/status"]]
    assert segments[0] == 0.0 and segments[-1] == 1.0
    assert code == 0 or metrics["status"] != "ok", stderr
