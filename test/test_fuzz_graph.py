"""The graph under fuzz (issue 13, real processes): a hostile node sends seeded random
JointStates (random names, lengths, values, stamps, sources, rates) on every input topic of a
lockstep and a realtime run. The core under fuzz (hypothesis) is test/unit/test_fuzz.py."""

from __future__ import annotations

import math
import random
import time

import numpy as np

from gluepump_bringup.bagtrace import trace_from_bag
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
)
from support.runs import finish, line_params, slow_realtime_scenario, start_run, wait_running

FUZZ_SEED = 1313


def hostile_message(rng, topic: str, mode: str, legit: str, dt: float):
    """A seeded random JointState for ``topic`` with at least one defect the line must refuse:
    a foreign source (then anything goes, good-looking values too), or the line's own source id
    copied with wrong names, a wrong length, a non-finite value, or a stamp off the time base;
    or bytes that are no JointState (published raw). Returns (message or bytes, defect)."""
    names = list(INPUT_NAMES[topic])
    values = [rng.choice([rng.uniform(-100.0, 100.0), 0.0, 10.0, -1.0, 1e6, 1e300]) for _ in names]
    dt_ns = round(dt * 1e9)
    now = time.time_ns()
    plausible = (now // dt_ns) * dt_ns if mode == "realtime" else rng.randrange(1, 2000) * dt_ns
    # Realtime leaves the malformed bytes out: mixed into the same writer's stream, they made
    # Fast DDS lose about a third of that stranger's other messages before the line's readers
    # took them (12 of 35 on state, 2026-12-18, deterministic with the seed; cause not found).
    # The line's own: 2 observer steps held and 4 of 600 commands missed in that run, 0 without
    # the bytes (one run each: the bytes or the machine's timing, not told apart).
    # The lockstep run and test/test_messages_wire.py send them and see every one refused.
    defects = ["source", "names", "length", "nonfinite", "stamp"] + (["malformed"] if mode == "lockstep" else [])
    defect = rng.choice(defects)
    frame, stamp = legit, plausible
    if defect == "malformed":  # bytes, no JointState: the line's own message cut short, or noise
        whole = m.SampleEncoder(names, legit).encode([rng.uniform(0.0, 10.0) for _ in names], plausible)
        noise = bytes(rng.randrange(256) for _ in range(rng.randrange(0, 40)))
        return rng.choice([whole[:-rng.randrange(1, 9)], whole[:rng.randrange(0, len(whole) - 8)], noise]), defect
    if defect == "source":
        frame = rng.choice(["", "intruder", legit + "x", legit.split("@")[0] + "@0badc0de", "/other_line/plant",
                            "".join(rng.choice("abc/@_") for _ in range(rng.randrange(1, 12)))])
        if rng.random() < 0.5:
            values = [rng.choice([math.nan, math.inf, -1e6, 5.0]) for _ in range(rng.randrange(0, 6))]
            names = [rng.choice([*names, "foo", ""]) for _ in range(len(values))]
    elif defect == "names":
        kept = rng.sample(names, rng.randrange(0, len(names)))  # at least one missing
        names = kept + rng.sample(["foo", "", "x9", "flow_total"], rng.randrange(0, 3))
        if names and rng.random() < 0.3:
            names.append(names[0])  # and a repeated one
        values = [rng.uniform(-10, 10) for _ in names]
    elif defect == "length":
        rng.shuffle(names)
        n = max(0, len(names) + rng.choice([-3, -2, -1, 1, 2]))
        values = [rng.uniform(-10, 10) for _ in range(n)]
    elif defect == "nonfinite":
        values[rng.randrange(len(values))] = rng.choice([math.nan, math.inf, -math.inf])
    else:
        if mode == "lockstep":
            stamp = rng.choice([plausible + rng.randrange(1, dt_ns), 10**15 + dt_ns * rng.randrange(1000), 0])
        else:
            stamp = rng.choice([now + rng.randrange(1, 30) * 10**9, now - rng.randrange(2, 30) * 10**9,
                                rng.randrange(0, 10**10), now + 3600 * 10**9])
    return joint_state(names, values, stamp, frame), defect


def fuzz_the_line(tmp_path, ns: str, args: list[str], mode: str, dt: float, duration: float, t_from: float,
                  send_s: float, seed: int = FUZZ_SEED):
    """Run the line with a hostile node sending seeded random messages at random rates on
    every input topic for ``send_s`` wall seconds, from when its publishers have all their
    readers and the line is past ``t_from``; returns the run's results."""
    rng = random.Random(seed)
    out = tmp_path / "run"
    intruder = Intruder(ns, name="hostile")
    try:
        proc = start_run(out, "--namespace", ns, "--duration", str(duration), *args)
        intruder.wait_matched()  # before the run starts: a lockstep run is over in seconds (test_inputs)
        wait_running(out)
        _ns, run_id = line_params(out)
        intruder.wait_running(t_from)
        end = time.monotonic() + send_s
        while time.monotonic() < end:
            topic = rng.choice(sorted(INPUT_NAMES))
            legit = m.source_id(ns, m.TOPOLOGY[topic][0], run_id)
            for _ in range(rng.choice([1, 1, 1, 2, 5])):  # now and then a burst
                msg, defect = hostile_message(rng, topic, mode, legit, dt)
                intruder.send(topic, msg, defect)
            time.sleep(rng.expovariate(1 / 0.01))
        intruder.flush(unseen=REALTIME_UNSEEN if mode == "realtime" else 0.0)
        sent_before_end = intruder.running()
        code, metrics, stderr = finish(proc)
    finally:
        intruder.close()
    assert sent_before_end, "the hostile node outlasted the run: make the run longer"
    return out, intruder, code, metrics, stderr


def assert_commands_finite_and_within_limits(out, ns: str, scenario, mode: str) -> None:
    """The controller's commands, as the line took them (the trace passes the bag through the
    nodes' input gate: a hostile message that copied the controller's source id is not one)."""
    limits = scenario.command_limits()  # finite even for an ideal actuator (its guard)
    lo, hi = limits.u_min, limits.u_max
    trace = trace_from_bag(out / "bag", ns, scenario.dt, hold_missing=mode == "realtime", run_id=line_params(out)[1])
    u = trace["u"][np.isfinite(trace["u_applied"])]  # (lockstep: the last sample has no command)
    assert len(u) > 10 and np.all(np.isfinite(u)) and u.min() >= lo and u.max() <= hi, (u.min(), u.max())


def test_fuzz_a_lockstep_line_refuses_every_hostile_message_and_runs_as_clean(tmp_path):
    """Seeded random JointStates on every input of a lockstep case2-sine run (2 s): the line
    finishes, every message is refused by every reader and counted, and the metrics are the
    clean run's (the headless simulator's) exactly."""
    ns = "/fuzz_lockstep"
    out, intruder, code, metrics, stderr = fuzz_the_line(tmp_path, ns, ["--scenario", "case2-sine"], "lockstep",
                                                         1e-3, 2.0, 0.1, 0.6)
    assert code == 0 and metrics["status"] == "ok", (metrics.get("failure"), stderr[-2000:])
    assert sum(intruder.sent.values()) >= 40, intruder.sent
    assert sum(n for (_t, defect), n in intruder.defects.items() if defect == "malformed") >= 5, intruder.defects
    assert_every_message_refused_by_every_reader(out, intruder)
    scenario = Scenario.load("case2-sine")
    assert_same_metrics(metrics, run_headless(scenario, None, 2.0)[1])
    assert_commands_finite_and_within_limits(out, ns, scenario, "lockstep")


def test_fuzz_a_realtime_line_refuses_every_hostile_message(tmp_path):
    """The same on a realtime gmd-a line at 100 Hz (6 s): it finishes, every hostile message
    is refused by every reader and counted, the command stays finite and within 0-50 Hz."""
    ns = "/fuzz_realtime"
    path = slow_realtime_scenario(tmp_path, 6.0)
    out, intruder, code, metrics, stderr = fuzz_the_line(
        tmp_path, ns, ["--scenario", str(path), "--mode", "realtime"], "realtime", 0.01, 6.0, 0.5, 1.5)
    # the run's own exit rule: 0 only for ok (a loaded machine may make the recorder lose some)
    assert metrics["status"] in ("ok", "messages_lost") and code == (metrics["status"] != "ok"), (
        code, metrics["status"], metrics.get("failure"), metrics.get("messages_lost"), stderr[-2000:])
    assert sum(intruder.sent.values()) >= 40, intruder.sent
    assert_every_message_refused_by_every_reader(out, intruder, REALTIME_UNSEEN)
    assert_commands_finite_and_within_limits(out, ns, Scenario.load(path), "realtime")
    assert all(v is None or (isinstance(v, (int, float)) and math.isfinite(v))
               for k, v in metrics.items() if k in ("iae", "eps_max_abs", "u_max_abs"))
