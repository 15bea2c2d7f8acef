"""Two layers behind one belt scale in the graph (gluepump_bringup.run, gluepump_bringup.layers):
--lines checked before anything starts, the layers' parameter files, and a short cut of both
layers as thirteen node processes in lockstep: each layer's metrics equal its headless run's,
both took the one scale's readings, and a message of one line sent to the other is refused and
counted. The headless part: test/unit/test_layers_core.py."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time

import yaml

from gluepump_bringup import run
from gluepump_bringup.scenario import Scenario
from gluepump_bringup.simulate import run_headless

DT = 0.1


def write(tmp_path, name: str, data: dict):
    path = tmp_path / f"{name}.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def test_lines_option_is_checked_before_anything_starts(tmp_path, capsys):
    assert run.main(["--scenario", "line-shift", "--lines", "surface", "--out", str(tmp_path / "a")]) == 2
    assert "has no lines section" in capsys.readouterr().err
    assert run.main(["--scenario", "line-shift-2layer", "--lines", "surface,middle", "--out", str(tmp_path / "b")]) == 2
    assert "it has surface,core" in capsys.readouterr().err
    assert run.main(["--scenario", "line-shift-2layer", "--mode", "realtime", "--out", str(tmp_path / "c")]) == 2
    assert "in lockstep" in capsys.readouterr().err
    assert not any((tmp_path / d).exists() for d in "abc")


def test_two_layers_in_the_lockstep_graph_equal_headless_without_cross_talk(tmp_path):
    """Both layers, 90 s (the belt shortened to 30 s and the kernel to 30 s so the glue flows
    within the cut; the chips from 2 s, +20 % at 40 s) as thirteen node processes in lockstep:
    each layer's metrics from its bag equal its headless run's, both bags hold the one scale's
    900 readings, setpoints sent on the core's topic with the surface setpoint's source id are
    refused by the core's controller, and chips from another scale on the shared topic by both
    setpoints, each counted, and they change nothing."""
    import rclpy
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState

    from gluepump_common.messages import SETPOINT_NAMES, belt_scale_to_msg, setpoint_to_msg, source_id

    path = write(tmp_path, "cut", {
        "extends": "line-shift-2layer", "name": "line-shift-2layer-cut", "duration": 90.0,
        "belt_scale": {"transport_delay": 30.0, "chips": {"start": 2.0, "steps": {"times": [40.0], "factors": [1.2]},
                                                   "dropouts": {"rise": 30.0}}},
        "setpoint": {"recipe": {"smoothing": 30.0}},
    })
    out = tmp_path / "run"
    parent = "layers_cut"
    started = time.monotonic()
    proc = subprocess.Popen([sys.executable, "-m", "gluepump_bringup.run", "--scenario", str(path), "--out", str(out),
                             "--json", "--no-report", "--namespace", parent],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    sent, chips_sent = 5, 3
    try:
        params = out / "surface" / "params" / "setpoint.yaml"
        while not params.is_file() and proc.poll() is None and time.monotonic() - started < 30:
            time.sleep(0.05)
        time.sleep(0.2)  # the file is written whole before the nodes start; read it once it is there
        run_id = next(iter(yaml.safe_load(params.read_text()).values()))["ros__parameters"]["run_id"]
        rclpy.init()
        node = rclpy.create_node("cross_talker")
        try:
            pub = node.create_publisher(JointState, f"/{parent}/core/setpoint",
                                        QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE))
            deadline = time.monotonic() + 60
            while pub.get_subscription_count() < 2 and time.monotonic() < deadline:  # the controller, the recorder
                rclpy.spin_once(node, timeout_sec=0.05)
            assert pub.get_subscription_count() >= 2, "core's controller never subscribed"
            for k in range(sent):
                values = [15.0] + [0.0] * (len(SETPOINT_NAMES) - 1)  # a well-formed setpoint, from another line
                msg = setpoint_to_msg(values, round(k * DT * 1e9))
                msg.header.frame_id = source_id(f"/{parent}/surface", "setpoint", run_id)  # the surface line's
                pub.publish(msg)
            # and chips from a scale that is not the shared one (a line's own, as a single line has):
            # refused by both layers' setpoints
            chips = node.create_publisher(JointState, f"/{parent}/belt_scale/mass_flow",
                                          QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE))
            while chips.get_subscription_count() < 4 and time.monotonic() < deadline:  # 2 setpoints, 2 recorders
                rclpy.spin_once(node, timeout_sec=0.05)
            for k in range(chips_sent):
                msg = belt_scale_to_msg(500.0, round(k * DT * 1e9))
                msg.header.frame_id = source_id(f"/{parent}/surface", "belt_scale", run_id)
                chips.publish(msg)
            time.sleep(1.0)  # reliable: let them be delivered (and acknowledged) before the publisher goes
        finally:
            node.destroy_node()
            rclpy.shutdown()
        stdout, stderr = proc.communicate(timeout=300)
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            proc.communicate(timeout=60)
    wall = time.monotonic() - started
    assert proc.returncode in (0, 1), stderr[-3000:]
    graph = json.loads(stdout)
    scale_topic = f"/{parent}/belt_scale/mass_flow"
    assert graph["belt_scale"] == {"topic": scale_topic, "published": 900, "recorded": {"surface": 900, "core": 900},
                                   "exit_code": 0}
    scenario = Scenario.load(path)
    for name in ("surface", "core"):
        line = graph["lines"][name]
        assert line["namespace"] == f"/{parent}/{name}"
        assert line["messages_lost"] == 0
        assert line["messages_recorded"][scale_topic] == 900  # the shared scale, seen by this line
        assert line["messages_recorded"][f"/{parent}/{name}/setpoint/demand"] == 900
        _, headless = run_headless(scenario.line(name), None, None)
        for key, value in headless.items():
            if key != "mode":
                assert line[key] == value, (name, key, line[key], value)
        assert headless["glue_mass_error_pct"] is not None
        dosed = graph["production"][name]
        assert dosed["glue_demanded_l"] > 0 and dosed["glue_dosed_l"] > 0
    # the cross-talk: every message refused by the core's controller as from another source, none by the surface's
    chips_refused = {"setpoint": {"belt_scale/mass_flow": {"source": chips_sent}}}
    refused = graph["lines"]["core"]["inputs_refused"]
    assert refused == {"controller": {"setpoint": {"source": sent}}, **chips_refused}, refused
    assert graph["lines"]["surface"]["inputs_refused"] == chips_refused
    assert graph["production"]["surface"]["glue_demanded_l"] < graph["production"]["core"]["glue_demanded_l"]
    print(f"two layers, 90 s simulated: {wall:.1f} s wall")
    assert (out / "surface" / "bag" / "bag_0.mcap").is_file() and (out / "core" / "bag" / "bag_0.mcap").is_file()
    assert json.loads((out / "metrics.json").read_text())["lines"]["core"]["status"] == graph["lines"]["core"]["status"]
    # a line's run directory reads back as any single line's (the report finds the shared scale's topic)
    from gluepump_bringup.report import report

    again = report(out / "core", tmp_path / "core-report", figures=False)["metrics"]
    assert again["glue_mass_error_pct"] == graph["lines"]["core"]["glue_mass_error_pct"]
    assert again["iae"] == graph["lines"]["core"]["iae"]


def test_every_parameter_the_layers_are_given_is_described(tmp_path):
    """The layers' parameter files (each line's nodes with shared_namespace, the shared scale
    with its lines): each name has a description in its node's PARAMETERS."""
    from gluepump_bringup.recorder_node import RecorderNode
    from gluepump_bringup.run import NODE_MODULES, _scale_params, write_params
    from gluepump_bringup.setpoint_node import SetpointNode
    from gluepump_common.parameters import describe
    from gluepump_controller.controller_node import ControllerNode
    from gluepump_observers.eso1_node import Eso1Node
    from gluepump_observers.eso2_node import Eso2Node
    from gluepump_plant.belt_scale_node import BeltScaleNode
    from gluepump_plant.plant_node import PlantNode

    nodes = {"plant": PlantNode, "eso1": Eso1Node, "eso2": Eso2Node, "controller": ControllerNode,
             "setpoint": SetpointNode, "recorder": RecorderNode}

    scenario = Scenario.load("line-shift-2layer")
    files = {}
    for name in scenario.lines:
        line = scenario.line(name)
        for node, path in write_params(line, tmp_path / name, f"/gluepump/{name}", "lockstep", line.controller,
                                       {"*": {"shared_namespace": "/gluepump"}}, run_id="r1",
                                       nodes=list(NODE_MODULES)).items():
            files[(node, path)] = nodes[node].PARAMETERS
    scale = _scale_params(scenario, tmp_path, "/gluepump", ["/gluepump/surface", "/gluepump/core"], "lockstep", "r1")
    files[("belt_scale", scale)] = BeltScaleNode.PARAMETERS
    undescribed = set()
    for (node, path), table in files.items():
        (params,) = (v["ros__parameters"] for v in yaml.safe_load(path.read_text()).values())
        undescribed |= {f"{node}: {p}" for p in params if p != "use_sim_time" and describe(p, table)[0] == p}
    assert not undescribed, sorted(undescribed)
    assert yaml.safe_load(scale.read_text())["/gluepump/belt_scale"]["ros__parameters"]["lines"] == [
        "/gluepump/surface", "/gluepump/core"]
