"""Two layers behind one belt scale, headless (scenario line-shift-2layer): the lines section and
its refusals, the layer's share of the chips, both layers headless, and simulate --line. The
graph (both layers as node processes in lockstep, cross-talk): test/test_layers.py."""

from __future__ import annotations

import json

import pytest
import yaml

from gluepump_bringup.ratio import RatioSetpoint, Recipe
from gluepump_bringup.scenario import Scenario, ScenarioError
from gluepump_bringup.simulate import simulate

DT = 0.1


def write(tmp_path, name: str, data: dict):
    path = tmp_path / f"{name}.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def test_the_two_layer_scenario_has_two_lines_that_share_the_chips():
    scenario = Scenario.load("line-shift-2layer")
    assert scenario.lines == ["surface", "core"]
    surface, core = scenario.line("surface"), scenario.line("core")
    shares = [s.build_setpoint().share for s in (surface, core)]
    assert shares == [0.38, 0.62] and sum(shares) == 1.0
    assert surface.build_setpoint().recipe.ratio > core.build_setpoint().recipe.ratio  # the surface gets more resin
    assert surface.data["belt_scale"] == core.data["belt_scale"] == scenario.data["belt_scale"]  # one scale
    assert surface.seed != core.seed
    assert "lines" not in surface.data


@pytest.mark.parametrize("lines, words", [
    ({"surface": {"setpoint": {"recipe": {"share": 0.4}}}, "core": {"setpoint": {"recipe": {"share": 0.5}}}},
     "must add up to 1"),
    ({"surface": {"belt_scale": {"accuracy": 0.0}}}, r"lines\.surface\.belt_scale: shared by the lines"),
    ({"surface": {"duration": 10.0}}, r"lines\.surface\.duration: shared"),
    ({"surface": {"recipe": {}}}, r"lines\.surface\.recipe: unknown field"),
    ({"Surface": {}}, "lower-case ROS name"),
    ({"surface": {"setpoint": {"recipe": {"share": 1.5}}}}, r"lines\.surface: setpoint\.recipe\.share: must be in"),
    ({"surface": {"setpoint": {"kind": "constant", "value": 5.0}}}, "follows its chips"),
    ([], "must be a mapping"),
])
def test_a_bad_lines_section_is_refused_naming_the_field(tmp_path, lines, words):
    path = write(tmp_path, "bad", {"extends": "line-shift", "lines": lines})
    with pytest.raises(ScenarioError, match=words):
        Scenario.load(path)


def test_a_layer_takes_its_share_of_the_chips_weighed():
    """The same readings into a whole line and into a 0.38 layer: the layer's demand at the blender
    is 0.38 of the chips at its ratio, exactly (share 1 is the line of its own, unchanged)."""
    whole = RatioSetpoint(Recipe(0.11, 0.60, 1.25), DT, 30.0, 11.5, 30.0, 19.0)
    layer = RatioSetpoint(Recipe(0.11, 0.60, 1.25), DT, 30.0, 11.5, 30.0, 19.0, share=0.38)
    for k in range(400):
        w = 150.0 if k >= 50 else 0.0
        whole.take(w)
        layer.take(w)
    assert whole.demand[1] == 150.0 and layer.demand[1] == 150.0 * 0.38
    assert layer.demand[0] == pytest.approx(150.0 * 0.38 * 0.11 / 0.75, rel=1e-12)
    assert layer.demand[0] == pytest.approx(0.38 * whole.demand[0], rel=1e-12)
    with pytest.raises(ValueError, match="share"):
        RatioSetpoint(Recipe(), DT, 30.0, 11.5, 30.0, 19.0, share=0.0)


def test_each_layer_headless_doses_its_own_demand(tmp_path):
    """Headless, 20 min of both layers (the chips from 5 s, one +20 % step at 200 s): each line's
    demand is its recipe on its share of the one scale's readings, exactly, and each doses it
    within 1 % over the last 10 min. (Not over the first: the core pump's gain drift starts at
    +10 % (its phase), and PPC-SMDSC's integral takes ~10 min to learn it: core +6.5 % over
    300-600 s, surface +2.0 %; docs/production.md section 6.)"""
    path = write(tmp_path, "two", {"extends": "line-shift-2layer", "name": "two", "duration": 1200.0,
                                   "belt_scale": {"chips": {"start": 5.0, "steps": {"times": [200.0],
                                                                                   "factors": [1.2]},
                                                                         "dropouts": {"rise": 30.0}}}})
    scenario = Scenario.load(path)
    traces = {name: simulate(scenario.line(name)) for name in scenario.lines}
    assert (traces["surface"]["chip_flow"] == traces["core"]["chip_flow"]).all()  # one scale, the same readings
    for name, share, ratio in (("surface", 0.38, 0.11), ("core", 0.62, 0.08)):
        tr = traces[name]
        late = tr["t"] > 400
        expected = tr["chip_flow"][tr["t"] > 340] * share * ratio / 0.75  # weighed 60 s before
        assert tr["glue_demand"][late] == pytest.approx(expected[: late.sum()], rel=1e-12)
        last = tr["t"] >= 600
        assert abs(tr["x1"][last].sum() / tr["glue_demand"][last].sum() - 1.0) < 0.01


def test_simulate_runs_one_layer_of_a_lines_scenario(tmp_path, capsys):
    from gluepump_bringup import simulate as sim

    assert sim.main(["--scenario", "line-shift-2layer", "--duration", "5", "--out", str(tmp_path / "a")]) == 2
    assert "give --line NAME" in capsys.readouterr().err
    assert sim.main(["--scenario", "line-shift-2layer", "--line", "middle", "--duration", "5"]) == 2
    assert "no line 'middle'" in capsys.readouterr().err
    assert sim.main(["--scenario", "line-shift-2layer", "--line", "core", "--duration", "5", "--json",
                     "--out", str(tmp_path / "c")]) in (0, 1)
    assert json.loads(capsys.readouterr().out)["scenario"] == "line-shift-2layer.core"
