"""The shift's numbers of docs/production.md section 4, each from a run: the generated blocks.

    python -m gluepump_bringup.production [--scenario line-shift] [--controllers a,b]
        [--runs DIR] [--blocks shift,causes] [--write docs/production.md] [--check docs/production.md]

Blocks (between ``<!-- gen:NAME ... -->`` and ``<!-- /gen:NAME -->``, gluepump_bringup.findings'
format; ``--write`` rewrites them in place, ``--check`` exits 1 naming the stale ones):

    segments the envelope's segments the ratio setpoint starts over the shift (time, what,
             the move, rise, rho0, nu), and the moves it reports without shaping: the setpoint alone
    shift    per controller, the issue's targets (glue mass error, ratio error RMS, 0 envelope
             violations after settling) with the command's cost (u total variation per minute,
             saturated fraction) and the envelope's segments (re-arms, time outside)
    layers   the two layers of line-shift-2layer (section 6), each its own 8 h headless run of
             PPC-SMDSC (``simulate --line NAME``: what that line in the graph equals)
    causes   where the ratio error comes from: the RMS of the blender's ratio error
             (metrics.ratio_windows, the metrics' own windows) over the parts of the shift
    fill     PPC-SMDSC on the shift with the chips' fill (``dropouts.rise``: the start and the
             restart after the dropout) at FILL_S s and at the scenario's own: what the
             start-ramp decision costs, and what a faster fill would (one 8 h run each)

The parts are the scenario's own events at the blender (a chip weighed at t reaches it
``belt_scale.transport_delay`` later): ``start`` the first START_S; ``dropout`` from each
bunker dropout's start to DROPOUT_AFTER_S after its chips are back; ``changes`` EVENT_HALF_S
either side of each chip step's ramp and each recipe change; ``steady`` what none of these
covers. Each is a set of 10 s windows; a window belongs to a part when it starts in it.

``--runs DIR`` reads each controller's ``DIR/<controller>/trace.npz`` (``compare --out D`` writes
them under D/runs), else every controller runs headless (8 h each: ~1 min of CPU per controller).
test/test_docs_fresh.py checks the committed blocks against this (marker ``docs_expensive``).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

import numpy as np

from gluepump_bringup.figures import DOC_DPI, plot_production
from gluepump_bringup.findings import read_block, write_block
from gluepump_bringup.metrics import compute_metrics, ratio_windows
from gluepump_bringup.scenario import Scenario, ScenarioError
from gluepump_bringup.simulate import run_headless
from gluepump_bringup.trace import STATUS_CODES, Trace

PAGE = Path(__file__).resolve().parents[3] / "docs" / "production.md"
SCENARIO = "line-shift"
BLOCKS = ("segments", "shift", "causes", "layers", "fill")
LAYERS_SCENARIO = "line-shift-2layer"
#: the parts of a shift (decisions, the ones the page's table always used): the start is the
#: first 10 min; a dropout's part runs until 30 min after its chips are back; a chip step or a
#: recipe change is judged over 3 min around it
START_S = 600.0
DROPOUT_AFTER_S = 1800.0
EVENT_HALF_S = 90.0
#: issue 14's targets for PPC-SMDSC
GLUE_MASS_TARGET_PCT = 0.5
RATIO_RMS_TARGET_PCT = 1.0
#: the fills the fill block runs besides the scenario's own (s): the 30 s line-shift had until
#: 2026-12-23, two between it and the pump's least rise from rest (139.7 s), and a slower one
FILL_S = (30.0, 60.0, 90.0, 180.0)


def parts(scenario: Scenario, t: np.ndarray) -> dict[str, np.ndarray]:
    """Masks over the times ``t`` (at the blender): start, dropout, changes (module docstring)."""
    scale = scenario.build_belt_scale()  # the scenario's chips as the run weighs them (its defaults too)
    chips, delay = scale.chips, scale.transport_delay
    start = t < START_S
    dropout = np.zeros(len(t), dtype=bool)
    for s, d in zip(chips.dropout_starts, chips.dropout_durations, strict=True):
        dropout |= (t >= s + delay) & (t < s + d + chips.rise + delay + DROPOUT_AFTER_S)
    changes = np.zeros(len(t), dtype=bool)
    events = [v + chips.step_ramp / 2 for v in chips.step_times]
    sched = ((scenario.data["setpoint"].get("recipe", {}) or {}).get("schedule", {}) or {})
    if "ratios" in sched:
        events += [float(v) for v in sched.get("times", ())]
    for e in events:
        changes |= np.abs(t - (e + delay)) < EVENT_HALF_S
    return {"start": start, "dropout": dropout, "changes": changes}


def _rms(err: np.ndarray, mask: np.ndarray) -> float | None:
    sel = err[mask & np.isfinite(err)]
    return float(np.sqrt(np.mean(sel * sel))) if sel.size else None


def _share(err: np.ndarray, part: np.ndarray, every: np.ndarray) -> float | None:
    """The part's share (%) of the squared ratio error summed over the windows ``every``."""
    sq = np.where(every & np.isfinite(err), err * err, 0.0)
    total = float(np.sum(sq))
    return 100.0 * float(np.sum(sq[part])) / total if total > 0 else None


def causes(trace: Trace, scenario: Scenario) -> dict[str, float | None]:
    """The ratio error RMS (%) over the parts of the shift, and the start's and the dropout's
    shares (%) of its squared sum (the columns of the causes block)."""
    t = trace["t"]
    y = trace["x1"] if np.all(np.isfinite(trace["x1"])) else trace["x1m"]
    dt = scenario.dt
    starts, err, running = ratio_windows(y, trace["glue_demand"], dt)
    p = {name: mask[starts] for name, mask in parts(scenario, t).items()}
    every = running
    return {
        "all": _rms(err, every),
        "without the start": _rms(err, every & ~p["start"]),
        "without start and dropout": _rms(err, every & ~p["start"] & ~p["dropout"]),
        "steady": _rms(err, every & ~p["start"] & ~p["dropout"] & ~p["changes"]),
        "chip steps and recipe change": _rms(err, every & p["changes"] & ~p["start"] & ~p["dropout"]),
        "start": _rms(err, every & p["start"]),
        "dropout + 30 min": _rms(err, every & p["dropout"]),
        "start's share of the error^2 (%)": _share(err, p["start"], every),
        "dropout's share (%)": _share(err, p["dropout"] & ~p["start"], every),
    }


def runs(scenario: Scenario, controllers: list[str], runs_dir: Path | None) -> dict[str, tuple[Trace, dict]]:
    """Each controller's trace and metrics: from ``runs_dir`` (compare's runs) or headless."""
    out = {}
    for name in controllers:
        if runs_dir is not None:
            trace = Trace.load(runs_dir / name / "trace.npz")
            metrics = compute_metrics(trace, scenario.build_envelope(), scenario=scenario.name, controller=name,
                                      mode="headless", sample_time=scenario.dt)
        else:
            print(f"[production] {name}: {scenario.duration:g} s headless", file=sys.stderr, flush=True)
            trace, metrics = run_headless(scenario, name, None)
        out[name] = (trace, metrics)
    return out


def _f(value: Any, fmt: str) -> str:
    return "null" if value is None else format(value, fmt)


def segment_changes(scenario: Scenario) -> tuple[list, list]:
    """The setpoint's segments (setpoint.Retarget) and its unshaped too-fast moves over the
    scenario, from the setpoint and the scale alone (what every controller is given)."""
    sp = scenario.build_setpoint()
    scale = scenario.build_belt_scale()
    for k in range(scenario.samples()):
        sp.take(scale.sample()[0])
        sp.at(k * scenario.dt)
    return list(sp.changes), list(sp.changes_refused)


def block_segments(scenario: Scenario, _results: Any = None) -> str:
    changes, refused = segment_changes(scenario)
    lines = [f"`python -m gluepump_bringup.production --blocks segments` ({scenario.name}, {scenario.duration:g} s): "
             f"{len(changes)} segments, {sum(c.reason.startswith('shaped') for c in changes)} of them shaped moves",
             "", "| t (s) | segment | to (L/min) | rise (s) | rho0' (L/min) | nu' (1/s) | why |",
             "|---:|---:|---:|---:|---:|---:|---|"]
    for c in changes:
        why = "shaped: " + c.reason.split("; the move")[0].removeprefix("shaped: ") if c.reason.startswith("shaped") \
            else c.reason
        lines.append(f"| {c.t:.1f} | {c.segment} | {c.value:.3f} | {c.rise:g} | {c.rho0:.3f} | {c.nu:.5f} | {why} |")
    if refused:
        lines += ["", "Too fast for the pump and not shaped (the kernel's reference kept):", ""]
        lines += [f"- t = {t:.1f} s: {why}" for t, why in refused]
    return "\n".join(lines)


def block_shift(scenario: Scenario, results: dict[str, tuple[Trace, dict]]) -> str:
    lines = [f"`python -m gluepump_bringup.production --scenario {scenario.name}` ({scenario.duration:g} s headless, "
             "every controller):", "",
             "| controller | glue mass error (%) | ratio error RMS (%) | ratio error max (%) | u TV (Hz/min) "
             "| saturated fraction | envelope re-arms | time outside the envelope (s) "
             "| violations after settling | status | law at its envelope guard (s) |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---:|---|---:|"]
    guard = STATUS_CODES.index("envelope_violation")
    for name, (trace, m) in results.items():
        lines.append(
            f"| {name} | {_f(m['glue_mass_error_pct'], '+.3f')} | {_f(m['ratio_error_rms_pct'], '.2f')} "
            f"| {_f(m['ratio_error_max_pct'], '.1f')} | {_f(m['u_total_variation_per_min'], '.2f')} "
            f"| {_f(m['saturated_fraction'], '.4f')} | {m['envelope_rearms']} "
            f"| {_f(m['time_outside_envelope_s'], '.1f')} "
            f"| {m['envelope_violations_after_settling']} | {m['status']} "
            f"| {_f(float(np.sum(trace['status_code'] == guard)) * scenario.dt, '.1f')} |")
    lines += ["", "(The last column is the controller's own word, controller/status `envelope_violation`: "
              "PPC-SMDSC's law judges the error of its dead-time prediction, not the measured one the "
              "metrics judge; 0 for the laws without an envelope.)"]
    if "ppc_smdsc" in results:
        m = results["ppc_smdsc"][1]
        mass, rms, after = m["glue_mass_error_pct"], m["ratio_error_rms_pct"], m["envelope_violations_after_settling"]
        verdict = [
            f"glue mass error {_f(mass, '+.3f')} % (target +-{GLUE_MASS_TARGET_PCT:g} %: "
            f"{'met' if mass is not None and abs(mass) <= GLUE_MASS_TARGET_PCT else 'not met'})",
            f"ratio error RMS {_f(rms, '.2f')} % (target <= {RATIO_RMS_TARGET_PCT:g} %: "
            f"{'met' if rms is not None and rms <= RATIO_RMS_TARGET_PCT else 'not met'})",
            f"{after} envelope violations after settling (target 0: {'met' if after == 0 else 'not met'})"]
        lines += ["", "PPC-SMDSC against the issue's targets: " + "; ".join(verdict) + "."]
    return "\n".join(lines)


def block_causes(scenario: Scenario, results: dict[str, tuple[Trace, dict]]) -> str:
    rows = {name: causes(trace, scenario) for name, (trace, _m) in results.items()}
    cols = list(next(iter(rows.values())))
    lines = ["Ratio error RMS (%) over the parts of the shift, and the shares of its squared sum (`parts`: the first "
             f"{START_S / 60:g} min; each dropout until {DROPOUT_AFTER_S / 60:g} min after its chips are back; "
             f"{2 * EVENT_HALF_S / 60:g} min around each chip step and recipe change; steady: none of these):", "",
             "| controller | " + " | ".join(cols) + " |", "|---|" + "---:|" * len(cols)]
    for name, row in rows.items():
        lines.append(f"| {name} | " + " | ".join(_f(row[c], ".2f" if "share" not in c else ".0f") for c in cols) + " |")
    return "\n".join(lines)


def block_layers(_scenario: Scenario, _results: Any = None, controller: str = "ppc_smdsc") -> str:
    both = Scenario.load(LAYERS_SCENARIO)
    lines = [f"`python -m gluepump_bringup.production --blocks layers` ({LAYERS_SCENARIO}, {both.duration:g} s "
             f"headless per layer, {controller}):", "",
             "| layer | glue mass error (%) | ratio error RMS (%) | ratio error max (%) | envelope re-arms "
             "| time outside the envelope (s) | violations after settling | status |",
             "|---|---:|---:|---:|---:|---:|---:|---|"]
    for name in both.lines:
        print(f"[production] {LAYERS_SCENARIO} --line {name}: {both.duration:g} s headless", file=sys.stderr,
              flush=True)
        _trace, m = run_headless(both.line(name), controller, None)
        lines.append(f"| {name} | {_f(m['glue_mass_error_pct'], '+.3f')} | {_f(m['ratio_error_rms_pct'], '.2f')} "
                     f"| {_f(m['ratio_error_max_pct'], '.1f')} | {m['envelope_rearms']} "
                     f"| {_f(m['time_outside_envelope_s'], '.1f')} | {m['envelope_violations_after_settling']} "
                     f"| {m['status']} |")
    return "\n".join(lines)


def block_fill(scenario: Scenario, results: dict[str, tuple[Trace, dict]], controller: str = "ppc_smdsc") -> str:
    """PPC-SMDSC over the shift with the chips' fill at each of FILL_S and at the scenario's own
    (its run from ``results`` when there): the metrics, the start's and the dropout's shares."""
    own = scenario.build_belt_scale().chips.rise
    lines = [f"`python -m gluepump_bringup.production --blocks fill` ({scenario.name}, {scenario.duration:g} s "
             f"headless each, {controller}; `belt_scale.chips.dropouts.rise`, the start's and the restart's fill):", "",
             "| fill (s) | glue mass error (%) | ratio error RMS (%) | ratio error max (%) | start's share of the "
             "error^2 (%) | dropout's share (%) | shaped segments | envelope re-arms | violations after settling "
             "| status |", "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|"]
    for fill in sorted({*FILL_S, own}):
        if fill == own and controller in results:
            variant, (trace, m) = scenario, results[controller]
        else:
            variant = Scenario.load(scenario.path, overrides={"belt_scale": {"chips": {"dropouts": {"rise": fill}}}})
            print(f"[production] {scenario.name} with a {fill:g} s fill: {scenario.duration:g} s headless",
                  file=sys.stderr, flush=True)
            trace, m = run_headless(variant, controller, None)
        c = causes(trace, variant)
        start_share, dropout_share = c["start's share of the error^2 (%)"], c["dropout's share (%)"]
        shaped = sum(ch.reason.startswith("shaped") for ch in segment_changes(variant)[0])
        lines.append(f"| {fill:g}{' (the scenario)' if fill == own else ''} | {_f(m['glue_mass_error_pct'], '+.3f')} "
                     f"| {_f(m['ratio_error_rms_pct'], '.2f')} | {_f(m['ratio_error_max_pct'], '.1f')} "
                     f"| {_f(start_share, '.0f')} | {_f(dropout_share, '.0f')} | {shaped} | {m['envelope_rearms']} "
                     f"| {m['envelope_violations_after_settling']} | {m['status']} |")
    return "\n".join(lines)


def generate(scenario: Scenario, results: dict[str, tuple[Trace, dict]],
             names: tuple[str, ...] = BLOCKS) -> dict[str, str]:
    gens = {"segments": block_segments, "shift": block_shift, "causes": block_causes, "layers": block_layers,
            "fill": block_fill}
    return {name: gens[name](scenario, results) for name in names}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m gluepump_bringup.production", description=__doc__.split("\n")[0])
    parser.add_argument("--scenario", default=SCENARIO, help=f"a scenario with a belt scale (default {SCENARIO})")
    parser.add_argument("--controllers", default=None,
                        help="comma-separated (default: every closed loop of the scenario)")
    parser.add_argument("--runs", type=Path, default=None, help="read DIR/<controller>/trace.npz instead of running")
    parser.add_argument("--blocks", default=",".join(BLOCKS), help=f"comma-separated, of {', '.join(BLOCKS)}")
    parser.add_argument("--write", type=Path, default=None, help="rewrite the blocks of this markdown file")
    parser.add_argument("--check", type=Path, default=None, help="exit 1 if this file's blocks are stale")
    parser.add_argument("--figure", type=Path, default=None, metavar="PNG",
                        help="also draw PPC-SMDSC's shift report figure here (figures.plot_production, the docs' "
                             "resolution: docs/figures/line-shift-production.png)")
    args = parser.parse_args(argv)
    try:
        scenario = Scenario.load(args.scenario)
        if not scenario.ratio_controlled:
            raise ValueError(f"scenario {scenario.name}: no belt scale to judge the dosing by")
        names = tuple(b.strip() for b in args.blocks.split(",") if b.strip())
        unknown = [n for n in names if n not in BLOCKS]
        if unknown:
            raise ValueError(f"--blocks: unknown {', '.join(unknown)} (known: {', '.join(BLOCKS)})")
        controllers = ([c.strip() for c in args.controllers.split(",") if c.strip()] if args.controllers
                       else [c for c in scenario.data["controllers"] if c != "constant"])
        for c in controllers:
            scenario.build_controller(c)
        results = runs(scenario, controllers, args.runs) if set(names) & {"shift", "causes"} else {}
        if "fill" in names and "ppc_smdsc" not in results:
            results.update(runs(scenario, ["ppc_smdsc"], args.runs))
    except (ScenarioError, ValueError, FileNotFoundError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.figure is not None:
        trace = results["ppc_smdsc"][0] if "ppc_smdsc" in results else run_headless(scenario, "ppc_smdsc", None)[0]
        plot_production(trace, scenario, args.figure, label="ppc_smdsc (headless)", dpi=DOC_DPI)
    blocks = generate(scenario, results, names)
    for page, rewrite in ((args.write, True), (args.check, False)):
        if page is None:
            continue
        text = page.read_text()
        missing = [n for n in names if read_block(text, n) is None]
        if missing:
            print(f"error: {page} has no block {', '.join(missing)}", file=sys.stderr)
            return 2
        if rewrite:
            for n in names:
                text = write_block(text, n, blocks[n])
            page.write_text(text)
        else:
            stale = [n for n in names if read_block(text, n) != blocks[n]]
            if stale:
                print(f"{page}: stale blocks {', '.join(stale)}", file=sys.stderr)
                return 1
    for n in names:
        print(f"<!-- {n} -->\n{blocks[n]}\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
