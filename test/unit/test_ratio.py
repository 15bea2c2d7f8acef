"""Ratio control, headless: the belt scale, the glue demand shaped for the pump, the recipe's
refusals, the production metrics against analytic cases, and what the glue does without chips.
(A line-shift cut in the lockstep graph: test/test_ratio_graph.py.)"""

from __future__ import annotations

import math

import numpy as np
import pytest

from gluepump_bringup.metrics import RATIO_WINDOW_S, production_metrics
from gluepump_bringup.ratio import RatioSetpoint, Recipe, check_recipe, kernel
from gluepump_bringup.scenario import Scenario, ScenarioError, load_with_options
from gluepump_bringup.simulate import run_headless, simulate
from gluepump_plant.belt_scale import BeltScale, ChipFlow

DT = 0.1


def quiet_line(tmp_path, **chips) -> Scenario:
    """line-shift without noise, drift or recipe change: one chip event, so the answer is known."""
    import yaml

    data = {
        "extends": "line-shift", "name": "ratio-test", "duration": 1200.0,
        "disturbances": {"gain_drift": {"amplitude": 0.0}},
        "flowmeter": {"noise_std": 0.0, "state_noise_std": [0.0, 0.0], "resolution": 0.0},
        "belt_scale": {"accuracy": 0.0, "chips": {"start": 0.0, "drift": {"amplitude": 0.0},
                                                    "steps": {"times": [], "factors": []},
                                                    "dropouts": {"starts": [], "durations": []}, **chips}},
        "setpoint": {"kind": "ratio"},
    }
    path = tmp_path / "ratio-test.yaml"
    path.write_text(yaml.safe_dump(data))
    return Scenario.load(path)


# ---- the belt scale -----------------------------------------------------------------------

def test_the_scale_reads_its_class_seeded_and_never_negative():
    chips = ChipFlow(base=75.0)
    a = BeltScale(chips, DT, accuracy=0.01, seed=3)
    b = BeltScale(ChipFlow(base=75.0), DT, accuracy=0.01, seed=3)
    ra = np.array([a.sample() for _ in range(20000)])
    rb = np.array([b.sample() for _ in range(20000)])
    assert np.array_equal(ra, rb)  # seeded: the node's readings are the simulator's
    ra, rb = ra[300:], rb[300:]  # after the line filled (30 s)
    rel = ra[:, 0] / ra[:, 1] - 1.0
    assert abs(np.std(rel) - 0.01) < 0.0005  # one reading: 1 % std (class 1)
    minute = ra[:600, 0].sum() / ra[:600, 1].sum() - 1.0
    assert abs(minute) < 0.005  # a minute's total within class 0.5
    empty = BeltScale(ChipFlow(base=75.0, start=1e9), DT, accuracy=0.05, seed=1)
    assert all(empty.sample()[0] == 0.0 for _ in range(100))


def test_chip_flow_steps_ramp_and_a_dropout_falls_to_zero_and_returns():
    c = ChipFlow(base=100.0, start=0.0, rise=10.0, step_times=(100.0,), step_factors=(1.2,), step_ramp=20.0,
                 dropout_starts=(300.0,), dropout_durations=(120.0,), fall=60.0)
    assert c.at(5.0) == pytest.approx(50.0)
    assert c.at(90.0) == pytest.approx(100.0)
    assert c.at(110.0) == pytest.approx(110.0)  # half-way up the 20 s ramp
    assert c.at(200.0) == pytest.approx(120.0)
    assert c.at(330.0) == pytest.approx(60.0)  # half-way down the 60 s fall
    assert c.at(400.0) == 0.0
    assert c.at(425.0) == pytest.approx(60.0)  # refilled: half-way up the 10 s rise
    assert c.at(500.0) == pytest.approx(120.0)


# ---- the shaping --------------------------------------------------------------------------

def test_the_kernel_passes_a_constant_and_turns_a_step_into_a_centred_smoothstep():
    taps = kernel(20.0, DT)
    assert taps[0].sum() == pytest.approx(1.0, abs=1e-15)
    assert np.abs(taps[1:].sum(axis=1)).max() < 1e-12  # a constant demand has no derivatives
    sp = RatioSetpoint(Recipe(0.10, 0.60, 1.25), DT, transport_delay=30.0, lead=5.0, smoothing=20.0, max_flow=50.0)
    step_at = 100  # the chips weighed from sample 100 on are 75 kg/min: 10 L/min at the blender 30 s later
    yd, yd_dot = [], []
    for k in range(800):
        sp.take(75.0 if k >= step_at else 0.0)
        ref = sp.at(k * DT)
        yd.append(ref.yd)
        yd_dot.append(ref.yd_dot)
    yd, yd_dot = np.array(yd), np.array(yd_dot)
    centre = (step_at * DT + 30.0 - 5.0) / DT  # the chips' arrival, lead earlier
    s = (np.arange(800) - centre + 0.5) / (20.0 / DT) + 0.5  # the rectangle rule: half a sample on
    s = np.clip(s, 0, 1)
    septic = 35 * s**4 - 84 * s**5 + 70 * s**6 - 20 * s**7
    assert np.max(np.abs(yd - 10.0 * septic)) < 0.005  # the discrete kernel against the septic smoothstep
    assert np.max(np.abs(yd_dot[1:-1] - np.gradient(yd, DT)[1:-1])) < 0.01  # exact derivative, not a difference
    assert yd_dot.max() == pytest.approx(sp.max_slope * 10.0, rel=0.01)
    # the demand at the blender steps when the chips arrive, 30 s after they were weighed
    sp2 = RatioSetpoint(Recipe(0.10, 0.60, 1.25), DT, 30.0, 5.0, 20.0, 50.0)
    arrivals = []
    for k in range(800):
        sp2.take(75.0 if k >= step_at else 0.0)
        arrivals.append(sp2.demand[0])
    assert np.argmax(np.array(arrivals) > 0) == step_at + 300


def test_a_belt_too_short_for_the_preview_is_refused():
    with pytest.raises(ValueError, match=r"transport_delay .* shorter than .*lead"):
        RatioSetpoint(Recipe(), DT, transport_delay=20.0, lead=11.5, smoothing=60.0, max_flow=19.0)


def test_the_reference_is_clipped_at_max_flow_with_the_reason():
    sp = RatioSetpoint(Recipe(0.10, 0.60, 1.25), DT, 30.0, 0.0, 2.0, max_flow=12.0)
    for _ in range(600):
        sp.take(150.0)  # 20 L/min demanded
    ref = sp.at(60.0)
    assert ref.yd == 12.0 and ref.yd_dot == 0.0
    assert "20.000 L/min above the line's max_flow 12" in sp.clipped
    assert sp.demand[0] == pytest.approx(20.0)  # the demand stays what the recipe asked (the metrics judge it)


# ---- the recipe's refusals ----------------------------------------------------------------

@pytest.mark.parametrize("name, value, words", [
    ("ratio", 10.0, "looks like a percentage: 0.1"),
    ("ratio", float("nan"), "finite"),
    ("ratio", -0.1, "outside"),
    ("solids", 0.9, "outside [0.3, 0.75]"),
    ("density", 2.0, "kg/L"),
    ("ratio", "ten", "must be a number"),
])
def test_bad_recipe_values_are_refused_with_the_reason(name, value, words):
    with pytest.raises(ValueError) as exc:
        check_recipe(name, value)
    assert f"recipe.{name}" in str(exc.value) and words in str(exc.value)
    sp = RatioSetpoint(Recipe(0.10, 0.60, 1.25), DT, 60.0, 11.5, 60.0, 19.0)
    with pytest.raises(ValueError):
        sp.set_recipe(name, value)
    assert (sp.recipe.ratio, sp.recipe.solids, sp.recipe.density) == (0.10, 0.60, 1.25)  # the last good one kept


def test_a_scenario_with_a_bad_recipe_is_refused_naming_the_field(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text("extends: line-shift\nsetpoint: {recipe: {ratio: 10}}\n")
    with pytest.raises(ScenarioError, match=r"setpoint\.recipe\.ratio: must be in \[0.02, 0.2\]"):
        Scenario.load(path)
    path.write_text("extends: line-shift\nbelt_scale: {transport_delay: 20.0}\n")
    with pytest.raises(ScenarioError, match=r"shorter than setpoint\.recipe\.lead"):
        Scenario.load(path)


def test_refused_recipe_values_never_reach_the_metrics():
    """A run where a stream of refused changes was tried equals the clean run: the refusals
    leave the recipe, hence the demand the metrics are computed against, as they were."""
    scenario = load_with_options("line-shift", {"--duration": ("duration", 300.0)})
    _, clean = run_headless(scenario, None, None)
    sp = scenario.build_setpoint()
    for bad in (10.0, float("nan"), -1.0, 0.5):
        with pytest.raises(ValueError):
            sp.set_recipe("ratio", bad)
    assert sp.recipe.ratio == 0.10
    _, again = run_headless(scenario, None, None)
    assert again == clean


# ---- the metrics, analytic ----------------------------------------------------------------

def test_production_metrics_against_analytic_cases():
    n = 6000
    demand = np.full(n, 10.0)
    w = round(RATIO_WINDOW_S / DT)
    m = production_metrics(demand * 1.01, demand, DT)
    assert m["glue_mass_error_pct"] == pytest.approx(1.0)
    assert m["ratio_error_rms_pct"] == pytest.approx(1.0) and m["ratio_error_max_pct"] == pytest.approx(1.0)
    # +2 % in the first half, -2 % in the second: no mass error, every window 2 % off
    glue = np.where(np.arange(n) < n // 2, 10.2, 9.8)
    m = production_metrics(glue, demand, DT)
    assert abs(m["glue_mass_error_pct"]) < 1e-12
    assert m["ratio_error_rms_pct"] == pytest.approx(2.0) and m["ratio_error_max_pct"] == pytest.approx(2.0)
    # a sample-by-sample alternation within a window is mixed in the blender: no ratio error
    glue = np.where(np.arange(n) % 2 == 0, 11.0, 9.0)
    m = production_metrics(glue, demand, DT)
    assert m["ratio_error_rms_pct"] == pytest.approx(0.0, abs=1e-12)
    # no chips for the last third, and the pump kept dosing 10 L/min: all of it is waste in the
    # mass error (+50 %), and the empty windows are not ratio errors
    demand2 = np.where(np.arange(n) < 4 * n // 6, 10.0, 0.0)
    m = production_metrics(np.full(n, 10.0), demand2, DT)
    assert m["glue_mass_error_pct"] == pytest.approx(50.0)
    assert m["ratio_error_rms_pct"] == pytest.approx(0.0)
    assert (4 * n // 6) % w == 0
    # a line without a belt scale: null
    assert production_metrics(demand, np.full(n, np.nan), DT) == dict.fromkeys(
        ("glue_mass_error_pct", "ratio_error_rms_pct", "ratio_error_max_pct"))


# ---- the closed loop ----------------------------------------------------------------------

def test_ratio_mode_follows_a_chip_step_with_the_delay_compensated(tmp_path):
    """Chips step +20 % at 600 s (a 2 s ramp); they reach the blender 60 s later. The glue
    crosses the middle of its step within a few seconds of the chips' arrival, and the glue dosed
    over the change equals the demand within 0.5 %; without the lead (the pump's 11.5 s dead time
    not anticipated) it is more than 10 s late."""
    scenario = quiet_line(tmp_path, steps={"times": [600.0], "factors": [1.2], "ramp": 2.0})
    tr = simulate(scenario)
    t, y, demand = tr["t"], tr["x1"], tr["glue_demand"]
    arrive = 600.0 + 60.0 + 1.0  # the ramp's middle, at the blender
    assert demand[round(arrive / DT)] == pytest.approx(11.0, rel=0.01)
    crossing = t[np.argmax((t > 500) & (y > 11.0))]
    assert abs(crossing - arrive) < 4.0, crossing
    window = (t >= 560) & (t < 900)
    assert abs(y[window].sum() / demand[window].sum() - 1.0) < 0.005
    # no bang-bang, no limit cycle: the command goes up to its overdrive and back once (its
    # total variation is that excursion's), then holds (quiet line: no noise to answer)
    u = tr["u"]
    move = (t >= 600) & (t < 900)
    excursion = (u[move].max() - u[t < 600][-1]) + (u[move].max() - u[(t >= 900)][0])
    assert np.abs(np.diff(u[move])).sum() < 1.1 * excursion
    assert np.abs(np.diff(u[t >= 900])).sum() < 0.1  # Hz over the last 300 s

    import yaml
    late = yaml.safe_load((tmp_path / "ratio-test.yaml").read_text())
    late["setpoint"]["recipe"] = {"lead": 0.0}
    (tmp_path / "late.yaml").write_text(yaml.safe_dump(late))
    tr0 = simulate(Scenario.load(tmp_path / "late.yaml"))
    crossing0 = t[np.argmax((t > 500) & (tr0["x1"] > 11.0))]
    assert crossing0 - arrive > 10.0, crossing0


def test_no_chips_no_glue_the_pump_stops_during_a_bunker_dropout(tmp_path):
    """The bunker runs empty at 400 s (the chips fall to 0 over 60 s) for 300 s: the glue
    follows the chips down, the inverter is sent 0 Hz and the pump stops while there are no chips
    at the blender, and starts again for the chips that come back."""
    scenario = quiet_line(tmp_path, dropouts={"starts": [400.0], "durations": [300.0], "fall": 60.0, "rise": 30.0})
    tr = simulate(scenario)
    t, y, u, demand = tr["t"], tr["x1"], tr["u"], tr["glue_demand"]
    empty = (demand == 0.0) & (t > 300)
    assert empty.sum() * DT == pytest.approx(240.0, abs=1.0)  # 300 s less the 60 s fall at the blender
    # once the reference has been 0 for two minutes the inverter is at 0 Hz and the glue has
    # stopped (the pump's 31.6 s lag lets it run down; 0 Hz is the fastest it can stop)
    zero = tr["yd"] == 0.0
    held = np.convolve(zero, np.ones(1200), mode="full")[: len(t)] == 1200
    assert held.sum() * DT > 45.0  # (the restart's shaped move starts as soon as the chips are seen)
    assert np.all(u[held] == 0.0) and np.all(y[held] < 0.1), (u[held].max(), y[held].max())
    wasted = y[empty].sum() * DT / 60.0  # L of glue onto no chips (the tail of the pump's lag, the restart's lead)
    dosed = y[(t > 300) & (t < 1100)].sum() * DT / 60.0
    print(f"glue onto no chips {wasted:.3f} L of {dosed:.2f} L")
    assert wasted < 0.02 * dosed, (wasted, dosed)
    assert y[(t > 1000) & (t < 1100)].mean() == pytest.approx(10.0, rel=0.02)  # back with the chips
    assert math.isfinite(tr["glue_demand"][-1])


def test_recipe_mode_plays_a_schedule_of_flows_through_retarget(tmp_path):
    """``kind: recipe`` with flows (no belt scale): each flow at its time, a smooth step of
    ``rise`` s from the reference as it is (SetpointProfile.retarget); a flow above max_flow is
    refused naming the field."""
    path = tmp_path / "flows.yaml"
    path.write_text("extends: gmd-a\nname: flows\nduration: 900.0\n"
                    "setpoint: {kind: recipe, rise: 60.0, initial: 10.0, recipe: {schedule: {times: [300.0, 600.0], "
                    "flows: [12.0, 8.0]}}}\n")
    scenario = Scenario.load(path)
    assert not scenario.has_belt_scale and not scenario.ratio_controlled
    trace, metrics = run_headless(scenario, None, None)
    t, yd = trace["t"], trace["yd"]
    assert np.all(yd[t < 300] == 10.0)
    assert yd[round(330 / DT)] == pytest.approx(11.0)  # half-way up the quintic
    # 12 -> 8 L/min in 60 s is more than the pump follows: retarget lengthens it (docs/rearm.md)
    shaped = scenario.build_setpoint()
    shaped.at(900.0)
    assert [c.rise for c in shaped.changes] == [60.0, 76.9] and "shaped" in shaped.changes[1].reason
    assert np.all(yd[(t >= 360) & (t < 600)] == 12.0) and np.all(yd[t >= 676.9 + 1e-9] == 8.0)
    assert yd[round(670 / DT)] > 8.0
    assert metrics["envelope_rearms"] == 2 and metrics["envelope_violations"] == 0
    assert metrics["glue_mass_error_pct"] is None  # no chips, no demand: not a production run
    path.write_text(path.read_text().replace("flows: [12.0, 8.0]", "flows: [12.0, 25.0]"))
    with pytest.raises(ScenarioError, match="above the line's maximum 19"):
        Scenario.load(path)


# ---- the envelope's segments on a ratio line (docs/production.md section 2) ----------------

def _unarmed_violations(trace, scenario) -> int:
    """The same trace judged against the envelope of t = 0 alone (no segment): what a ratio
    line read before its reference carried segments."""
    from gluepump_bringup.metrics import compute_metrics
    from gluepump_bringup.trace import Trace

    zeros = {c: np.zeros(len(trace)) for c in trace.columns if c.startswith("segment")}
    return compute_metrics(Trace({**trace.columns, **zeros}), scenario.build_envelope(), scenario="x",
                           controller="x", mode="headless", sample_time=DT)["envelope_violations"]


def test_a_chip_step_the_envelope_cannot_absorb_starts_a_segment_and_is_followed_inside_it(tmp_path):
    """+20 % chips at 1500 s, when the start's envelope has decayed to ~rinf: the loop's error one
    dead time late (~0.8 L/min) is more than half the envelope, so the setpoint starts a segment
    before the reference moves (rho0 from rearm_parameters for the 2 L/min move, nu' over the
    kernel's 60 s), every controller re-arms on it and the step is followed with 0 violations;
    judged against the decayed envelope alone, the same run violates it."""
    scenario = quiet_line(tmp_path, steps={"times": [1500.0], "factors": [1.2], "ramp": 20.0})
    sp = scenario.build_setpoint()
    scale = scenario.build_belt_scale()
    for k in range(scenario.samples(2400.0)):
        sp.take(scale.sample()[0])
        sp.at(k * DT)
    step = [c for c in sp.changes if c.t > 1000]
    assert len(step) == 1, [c.describe() for c in sp.changes]
    change = step[0]
    assert 1500.0 < change.t < 1500.0 + 30.0  # seen on the belt, before the error grows (the move's middle: 1548.5 s)
    assert change.value == pytest.approx(12.0, abs=0.1) and change.side == -1 and "envelope" in change.reason
    assert change.rho0 == pytest.approx(0.3 + 1.4 * (change.value - 10.0), abs=0.1)
    assert change.nu == pytest.approx(1.0 / (1.0 / 0.01 + 60.0))
    for name in ("ppc_smdsc", "smc"):
        trace, metrics = run_headless(scenario, name, 2400.0)
        assert metrics["envelope_rearms"] == len(sp.changes), name
        assert metrics["envelope_violations"] == 0 and metrics["status"] == "ok", (name, metrics)
        assert _unarmed_violations(trace, scenario) > 0, name
        later = trace["t"] > change.t
        assert np.all(trace["segment"][later] == change.segment)


def test_a_move_the_pump_cannot_follow_is_shaped_with_the_reason_and_followed(tmp_path):
    """The line's start (0 -> 10 L/min with the chips' 30 s fill) and a bunker dropout's restart
    would ask the pump for more than it gives (the kernel's reference: its model-inverse command
    faster than 0.8 of the inverter's ramp): the setpoint replaces each rise with retarget's
    quintic over the least rise the pump follows, says why (the reason names the demand's move
    and the rise), starts a segment on it, and the loop follows it with 0 violations. The
    dropout's fall is not shaped (the pump coasts at 0 Hz, nothing falls faster): that is
    reported too, and the envelope's segments absorb it."""
    from gluepump_bringup.setpoint import RAMP_SHARE

    scenario = quiet_line(tmp_path, dropouts={"starts": [1200.0], "durations": [300.0], "fall": 60.0, "rise": 30.0})
    trace, metrics = run_headless(scenario, "ppc_smdsc", 2400.0)
    sp = scenario.build_setpoint()
    scale = scenario.build_belt_scale()
    for k in range(scenario.samples(2400.0)):
        sp.take(scale.sample()[0])
        sp.at(k * DT)
    shaped = [c for c in sp.changes if c.reason.startswith("shaped")]
    assert [round(c.value) for c in shaped if c.t < 100][-1] == 10  # the start, ending on the demand's level
    assert [round(c.value) for c in shaped if 1500 < c.t < 1600][-1] == 10  # the restart
    for c in shaped:
        assert "cannot follow" in c.reason or "moved on" in c.reason
        assert f"over {c.rise:g} s, the least over which the pump follows it" in c.reason
    assert sp.changes_refused and all("a fall" in why for _t, why in sp.changes_refused)
    assert all(1200 < t < 1400 for t, _why in sp.changes_refused)
    # what the controller was given while shaped: the model inverse inside the inverter's range
    # and within RAMP_SHARE of its ramp
    pump = sp.pump
    f1, f2, f3 = pump.f
    t = trace["t"]
    yd, d1, d2, d3 = trace["yd"], trace["yd_dot"], trace["yd_ddot"], trace["yd_dddot"]
    u_ff = (d3 - f1 * yd - f2 * d1 - f3 * d2) / pump.k
    during = np.zeros(len(t), dtype=bool)
    for c in shaped:
        during |= (t >= c.t) & (t < c.t + c.rise)
    assert u_ff[during].min() >= pump.u_min - 0.01 * pump.u_max and u_ff[during].max() <= pump.u_max
    # (a change's first sample steps u_ff by the jerk a quintic restarts with: 0.05 Hz once, not a slope)
    inside = during[1:] & during[:-1]
    for c in shaped:
        inside[max(0, round(c.t / DT) - 2):round(c.t / DT) + 2] = False
    slope = np.abs(np.diff(u_ff)) / DT
    assert slope[inside].max() <= 1.02 * RAMP_SHARE * pump.ramp_rate
    assert metrics["envelope_rearms"] == len(sp.changes) and metrics["envelope_violations"] == 0
    assert metrics["status"] == "ok", metrics


def test_a_fill_slower_than_the_level_window_is_followed_not_waited_for(tmp_path):
    """The chips fill the belt over 90 s, faster than the pump follows (its least rise from rest
    to 10 L/min is ~140 s) but slower than the level's 5 s window: the shaped reference keeps
    moving with the level seen (a retarget from where it is every MIDMOVE_RETARGET_S while the
    level moves on past its target) and reaches the demand's level within one least rise from
    rest of the first shaped move. Until 2026-12-23 it came to rest on the level first seen
    (2.7 L/min) until the fill was over, and reached 10 L/min ~40 s later than that bound."""
    from gluepump_bringup.ratio import MIDMOVE_RETARGET_S

    scenario = quiet_line(tmp_path, start=60.0, dropouts={"starts": [], "durations": [], "rise": 90.0})
    sp = scenario.build_setpoint()
    scale = scenario.build_belt_scale()
    yd = np.empty(scenario.samples(600.0))
    for k in range(len(yd)):
        sp.take(scale.sample()[0])
        yd[k] = sp.at(k * DT).yd
    level = sp.level()
    shaped = [c for c in sp.changes if c.reason.startswith("shaped")]
    assert len(shaped) >= 3 and "moved on" in shaped[1].reason
    assert len(shaped) <= 2 + 90.0 / MIDMOVE_RETARGET_S  # one per 10 s of the fill, one at its end
    bound = shaped[0].t + sp.pump.least_rise(0.0, 0.0, 0.0, level)
    reached = np.argmax(yd >= 0.99 * level) * DT
    assert yd.max() >= 0.99 * level and reached <= bound, (reached, bound)
    assert np.all(np.diff(yd[: round(reached / DT)]) >= -1e-9)  # never back down on the way up


def test_a_rise_too_fast_at_its_first_sample_is_shaped_not_taken_for_a_fall(tmp_path):
    """A step of chips under a narrow kernel (10 s): the pump cannot follow the kernel's reference
    from the sample where the first reading enters its window, where its first and second
    derivatives are still 0 (to rounding: the first was -1.4e-18) and only the third is not.
    That is a rise, shaped like any other. (Until 2026-12-23 the sign of the first derivative
    alone decided, so it was taken for a fall, the kernel's reference was kept for the whole
    rise, and the controller was asked for 10 L/min within seconds: a realtime CI run whose
    setpoint node held a reading one sample late hit it.)"""
    import yaml

    scenario = quiet_line(tmp_path, start=10.0, dropouts={"starts": [], "durations": [], "rise": 0.1})
    data = dict(scenario.data, name="narrow")
    data["belt_scale"] = dict(data["belt_scale"], transport_delay=20.0)
    data["setpoint"] = dict(data["setpoint"], recipe=dict(data["setpoint"]["recipe"], smoothing=10.0))
    path = tmp_path / "narrow.yaml"
    path.write_text(yaml.safe_dump(data))
    scenario = Scenario.load(path)
    sp = scenario.build_setpoint()
    scale = scenario.build_belt_scale()
    first_too_fast = None
    for k in range(scenario.samples(120.0)):
        sp.take(scale.sample()[0])
        sp.at(k * DT)
        if first_too_fast is None and sp.kernel_too_fast(k + sp.back) is not None:
            first_too_fast = sp.kernel_at(k + sp.back)
    # the case: the first derivative 0 to rounding (here -1.4e-18), the third what the pump cannot follow
    assert first_too_fast is not None and abs(first_too_fast[1]) < 1e-15 and first_too_fast[3] > 0
    assert not any("a fall" in why for _t, why in sp.changes_refused), sp.changes_refused
    shaped = [c for c in sp.changes if c.reason.startswith("shaped")]
    assert shaped and shaped[0].t < 12.0, sp.changes


def test_the_shift_parts_and_the_ratio_error_per_part_against_an_analytic_trace():
    """production.causes on a made-up 8 h trace of line-shift's events: the glue 4 % over the demand
    in the windows of the start, 2 % in the dropout's part, 1 % around each chip step and the
    recipe change, exact elsewhere: each part's RMS is its own number, steady 0, and the shares
    of the squared sum are the parts' window counts x their squares."""
    from gluepump_bringup.production import DROPOUT_AFTER_S, EVENT_HALF_S, START_S, causes, parts
    from gluepump_bringup.trace import Trace

    scenario = Scenario.load("line-shift")
    t = np.arange(scenario.samples()) * DT
    p = parts(scenario, t)
    assert p["start"].sum() * DT == pytest.approx(START_S)
    rise = scenario.data["belt_scale"]["chips"]["dropouts"]["rise"]  # the refill (140 s)
    assert p["dropout"].sum() * DT == pytest.approx(300.0 + rise + DROPOUT_AFTER_S)  # from 21 660 s
    assert p["dropout"][round(21660.0 / DT)] and not p["dropout"][round(21659.9 / DT)]
    # 9 chip steps and the recipe change, each EVENT_HALF_S either side (open): 2 x 900 - 1 samples
    assert p["changes"].sum() == 10 * (2 * round(EVENT_HALF_S / DT) - 1)
    assert p["changes"][round((1800.0 + 10.0 + 60.0) / DT)]  # a step's ramp middle at the blender
    w = round(RATIO_WINDOW_S / DT)
    first = (np.arange(len(t)) // w) * w  # each sample's window's first sample: a window is in a part by its start
    pattern = np.where(p["start"], 4.0, np.where(p["dropout"], 2.0, np.where(p["changes"], 1.0, 0.0)))
    over = pattern[first]
    demand = np.full(len(t), 10.0)
    from gluepump_bringup.trace import ALL_COLUMNS

    cols = {name: np.zeros(len(t)) for name in ALL_COLUMNS}
    trace = Trace({**cols, "t": t, "x1": demand * (1 + over / 100), "x1m": demand, "glue_demand": demand})
    c = causes(trace, scenario)
    assert c["start"] == pytest.approx(4.0) and c["dropout + 30 min"] == pytest.approx(2.0)
    assert c["chip steps and recipe change"] == pytest.approx(1.0) and c["steady"] == pytest.approx(0.0, abs=1e-9)
    counts = {v: int(np.sum(pattern[::w] == v)) for v in (4.0, 2.0, 1.0)}
    assert counts[4.0] == START_S / RATIO_WINDOW_S and counts[2.0] == (300 + rise + DROPOUT_AFTER_S) / RATIO_WINDOW_S
    squares = {v: v * v * n for v, n in counts.items()}
    total = sum(squares.values())
    assert c["all"] == pytest.approx(math.sqrt(total / (len(t) // w)), rel=1e-6)
    assert c["start's share of the error^2 (%)"] == pytest.approx(100 * squares[4.0] / total, rel=1e-6)
    assert c["dropout's share (%)"] == pytest.approx(100 * squares[2.0] / total, rel=1e-6)
