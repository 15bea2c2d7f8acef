"""Ratio control in the lockstep graph (seven node processes): a line-shift cut equals the
headless run, and bad recipe changes are refused with their reason. The ratio core, headless:
test/unit/test_ratio.py."""

from __future__ import annotations

from gluepump_bringup.scenario import Scenario
from gluepump_bringup.simulate import run_headless


def test_a_line_shift_cut_in_the_lockstep_graph_equals_headless_and_refuses_bad_recipes(tmp_path):
    """A few minutes of line-shift with its events brought forward (the chips start at 10 s,
    step +20 % at 150 s, the recipe goes to 11 % at 200 s, the bunker runs empty at 260 s for
    60 s), as seven node processes in lockstep: the bag's metrics (production keys included) equal
    the headless run's, and the recipe changes tried meanwhile with bad values are refused with
    their reason and change nothing."""
    import json
    import signal
    import subprocess
    import sys

    import rclpy
    import yaml
    from rclpy.parameter import Parameter
    from rclpy.parameter_client import AsyncParameterClient

    # max_flow 12.5: the +20 % step (12 L/min) fits, at 11 % (13.2 L/min) the reference is clipped
    cut = {"extends": "line-shift", "name": "line-shift-cut", "duration": 400.0,
           "belt_scale": {"chips": {"start": 10.0, "steps": {"times": [150.0], "factors": [1.2]},
                                    "dropouts": {"starts": [260.0], "durations": [60.0], "rise": 30.0}}},
           "setpoint": {"max_flow": 12.5, "recipe": {"schedule": {"times": [200.0], "ratios": [0.11]}}}}
    path = tmp_path / "line-shift-cut.yaml"
    path.write_text(yaml.safe_dump(cut))
    out = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "gluepump_bringup.run", "--scenario", str(path), "--out", str(out),
                             "--json", "--no-report", "--namespace", "ratio_cut"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    reasons = {}
    try:
        rclpy.init()
        node = rclpy.create_node("recipe_tester")
        try:
            client = AsyncParameterClient(node, "/ratio_cut/setpoint")
            assert client.wait_for_services(timeout_sec=60.0), "setpoint parameter services not found"
            for name, value in (("setpoint.recipe.ratio", 10.0), ("setpoint.recipe.ratio", float("nan")),
                                ("setpoint.recipe.solids", 0.9), ("setpoint.value", 12.0),
                                ("setpoint.recipe.density", 1.1)):
                future = client.set_parameters([Parameter(name, value=value)])
                rclpy.spin_until_future_complete(node, future, timeout_sec=20.0)
                result = future.result().results[0]
                assert not result.successful, (name, value)
                reasons[(name, str(value))] = result.reason
        finally:
            node.destroy_node()
            rclpy.shutdown()
        stdout, stderr = proc.communicate(timeout=400)
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            proc.communicate(timeout=60)
    # out of the descriptor's range: rclpy's own check answers first, naming the range
    assert "Max: 0.2" in reasons[("setpoint.recipe.ratio", "10.0")], reasons
    assert "value: nan" in reasons[("setpoint.recipe.ratio", "nan")], reasons
    assert "Max: 0.75" in reasons[("setpoint.recipe.solids", "0.9")], reasons
    assert "follows the chips" in reasons[("setpoint.value", "12.0")]
    assert reasons[("setpoint.recipe.density", "1.1")]  # read-only
    graph = json.loads(stdout)
    assert proc.returncode in (0, 1), stderr[-3000:]
    assert graph["messages_lost"] == 0
    assert graph["messages_recorded"]["/ratio_cut/belt_scale/mass_flow"] == 4000
    assert graph["messages_recorded"]["/ratio_cut/setpoint/demand"] == 4000
    trace, headless = run_headless(Scenario.load(path), None, None)
    for key, value in headless.items():
        if key != "mode":
            assert graph[key] == value, (key, graph[key], value)
    assert headless["glue_mass_error_pct"] is not None and headless["ratio_error_rms_pct"] is not None
    assert trace["yd"].max() == 12.5 and trace["glue_demand"].max() > 13.0  # clipped; the demand is not
    # the clipping, with its reason, on /diagnostics (as recorded in the bag)
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    reasons_seen = set()
    with open(out / "bag" / "bag_0.mcap", "rb") as f:
        for _s, channel, _m, msg in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
            if channel.topic == "/diagnostics":
                for status in msg.status:
                    if status.name == "/ratio_cut/setpoint":
                        reasons_seen |= {kv.value for kv in status.values if kv.key == "clipped"}
    assert any("above the line's max_flow 12.5 L/min" in r for r in reasons_seen), reasons_seen


#: how many samples the realtime ratio path may lag the headless one (docstring below)
LATE_SAMPLES = 1


def test_ratio_control_in_realtime_follows_the_chips_as_headless(tmp_path):
    """Ratio control on the wall clock (the scale and the setpoint node on the plant's wall
    schedule, the setpoint holding the newest reading): 45 s of line-shift with the chips from
    1 s rising over 20 s and a 20 s belt, six node processes and the scale in realtime at 10 Hz. Every scale
    reading and demand is recorded, nothing is refused, and the chip flow weighed and the glue
    demanded at the blender are the headless run's sample by sample, each between the headless
    values of the sample before and its own (the scale and the setpoint node tick on the same
    wall instants, so the newest reading the setpoint node holds is mostly the one of the sample
    before: the demand 0.1 s late, against the pump's 11.5 s dead time). The shaped reference
    the controller got is compared only at the end, to 5 % (its start can come later: below)."""
    import json
    import subprocess
    import sys

    import numpy as np
    import yaml

    from gluepump_bringup.bagtrace import trace_from_bag

    # 45 s: the chips' glue is all at the blender by 41 s (a CI budget; the headless yd at the
    # end is 1.5 L/min rising 0.05 per 0.5 s, so a 0.5 s late start costs 3 % of the 5 % below)
    cut = {"extends": "line-shift", "name": "line-shift-realtime", "duration": 45.0,
           "belt_scale": {"chips": {"start": 1.0, "dropouts": {"rise": 20.0}}, "transport_delay": 20.0},
           "setpoint": {"recipe": {"smoothing": 10.0}}}
    path = tmp_path / "line-shift-realtime.yaml"
    path.write_text(yaml.safe_dump(cut))
    out = tmp_path / "run"
    proc = subprocess.run([sys.executable, "-m", "gluepump_bringup.run", "--scenario", str(path), "--out", str(out),
                           "--mode", "realtime", "--json", "--no-report", "--namespace", "ratio_rt"],
                          capture_output=True, text=True, timeout=300)
    graph = json.loads(proc.stdout)
    assert graph["status"] in ("ok", "messages_lost"), (graph["status"], graph.get("failure"), proc.stderr[-3000:])
    samples = round(45.0 / 0.1)
    for topic in ("belt_scale/mass_flow", "setpoint/demand"):
        assert graph["messages_recorded"][f"/ratio_rt/{topic}"] >= samples - 2, (topic, graph["messages_recorded"])
    assert not graph["inputs_refused"], graph["inputs_refused"]
    headless, _metrics = run_headless(Scenario.load(path), None, None)
    trace = trace_from_bag(out / "bag", "/ratio_rt", 0.1, hold_missing=True)
    for key in ("chip_flow", "glue_demand"):
        got, want = np.asarray(trace[key])[1:samples], np.asarray(headless[key])[1:samples]
        seen = np.isfinite(got)
        assert seen.sum() >= samples - 10, (key, int(seen.sum()))
        # between the headless values from LATE_SAMPLES before to the sample itself (to 1e-6)
        window = np.stack([np.r_[np.full(late, want[0]), want[:len(want) - late]] for late in range(LATE_SAMPLES + 1)])
        slack = 1e-6 * np.abs(want) + 1e-9
        inside = (got >= window.min(axis=0) - slack) & (got <= window.max(axis=0) + slack)
        bad = np.flatnonzero(~inside & seen)
        assert not len(bad), (key, bad[:5], got[bad[:5]].tolist(), want[bad[:5]].tolist())
    assert np.nanmax(trace["glue_demand"]) > 9.0  # the chips and their glue came
    # the shaped reference starts when the setpoint node has seen the chips: in realtime up to
    # a few samples later than headless (one run: 0.5 s; the start's segment is planned from
    # there), so it is compared at the end of the run, to 5 %
    got_yd, want_yd = np.asarray(trace["yd"])[samples - 1], np.asarray(headless["yd"])[samples - 1]
    assert want_yd > 0.1 and abs(got_yd - want_yd) <= 0.05 * want_yd, (got_yd, want_yd)
