#!/usr/bin/env python3
# ruff: noqa: E501  (markdown table rows are long lines)
"""Core step cost: one control sample (ESO1 observe+update, ESO2 observe+update, controller
update) in microseconds, for ppc_smdsc and every rival of gluepump_controller.registry.

    .venv/bin/python bench/bench_core.py [--quick] [--scenario case2-sine] [--repeats N]
    .venv/bin/python bench/bench_core.py --cold [--scenario gmd-a] [--controller C]

Realistic states: the scenario is simulated once per controller (gluepump_bringup.simulate);
then fresh ESOs and a fresh controller are fed that trajectory's measured states and setpoints
in order, so they pass through exactly the states of the run (start-up transient, envelope,
steady state). Each control sample is timed on its own (time.perf_counter_ns around the call;
the timer's own cost is measured and subtracted); a repeat is one replay of the whole run.
Reported: median and p99 over every sample of every repeat, the spread of the per-repeat
medians (min..max), and the timeit-style mean (total loop time / samples, no per-call timer).

``--cold``: the controller's update alone (no observers), hot (back to back) and cold (a
``FLUSH_BYTES`` array read and written between calls, so that the caches hold none of the law's
code or data, as after the 100 ms a 10 Hz line sleeps between samples while other processes
run): the inputs of ``COLD_SAMPLES`` samples of the scenario's closed loop are recorded, and the
last ``COLD_TIMED`` of them are replayed into the same controller, hot then cold, ``--repeats``
times (default 3); the median per pass.
"""

from __future__ import annotations

import argparse
import gc
import sys
import time

import numpy as np

from gluepump_bringup.scenario import Scenario
from gluepump_bringup.simulate import simulate
from gluepump_controller.interface import ControlInput, Reference
from gluepump_controller.registry import CONTROLLERS


def _replay_inputs(scenario: Scenario, controller: str, duration: float | None):
    trace = simulate(scenario, controller, duration)
    measured = np.column_stack([trace["x1m"], trace["x2m"], trace["x3m"]])
    refs = [Reference(*r) for r in zip(trace["yd"].tolist(), trace["yd_dot"].tolist(),
                                       trace["yd_ddot"].tolist(), trace["yd_dddot"].tolist(), strict=True)]
    return trace["t"].tolist(), [m.copy() for m in measured], refs, trace["u"]


def _timer_overhead_ns(n: int = 20000) -> float:
    clock = time.perf_counter_ns
    samples = np.empty(n)
    for i in range(n):
        a = clock()
        b = clock()
        samples[i] = b - a
    return float(np.median(samples))


def bench_controller(scenario: Scenario, controller: str, repeats: int, duration: float | None) -> dict:
    ts, measured, refs, u_sim = _replay_inputs(scenario, controller, duration)
    n = len(ts)
    overhead = _timer_overhead_ns()
    clock = time.perf_counter_ns
    per_call: list[np.ndarray] = []
    means: list[float] = []
    for rep in range(repeats + 1):  # the first replay warms up and checks; not counted
        eso1, eso2 = scenario.build_observers()
        ctrl = scenario.build_controller(controller)
        times = np.empty(n)
        us = np.empty(n)
        gc.disable()
        try:
            for k in range(n):
                m, ref, t = measured[k], refs[k], ts[k]
                a = clock()
                est1 = eso1.observe(m).copy()
                est2 = eso2.observe(m).copy()
                out = ctrl.update(ControlInput(t, m, ref, est1, est2))
                eso1.update(m)
                eso2.update(m, out.u)
                b = clock()
                times[k] = b - a - overhead
                us[k] = out.u
        finally:
            gc.enable()
        if rep == 0:
            if not np.array_equal(us, u_sim):
                raise AssertionError(f"{controller}: the replay does not reproduce the simulated commands")
            continue
        per_call.append(times / 1e3)
        # timeit-style: the same loop, no per-call timer
        eso1, eso2 = scenario.build_observers()
        ctrl = scenario.build_controller(controller)
        gc.disable()
        try:
            a = time.perf_counter()
            for k in range(n):
                m, ref, t = measured[k], refs[k], ts[k]
                est1 = eso1.observe(m).copy()
                est2 = eso2.observe(m).copy()
                out = ctrl.update(ControlInput(t, m, ref, est1, est2))
                eso1.update(m)
                eso2.update(m, out.u)
            means.append((time.perf_counter() - a) / n * 1e6)
        finally:
            gc.enable()
    allc = np.concatenate(per_call)
    rep_medians = [float(np.median(x)) for x in per_call]
    return {
        "controller": controller,
        "samples": n,
        "repeats": repeats,
        "median_us": float(np.median(allc)),
        "p99_us": float(np.percentile(allc, 99)),
        "max_us": float(np.max(allc)),
        "median_of_repeats_min_us": min(rep_medians),
        "median_of_repeats_max_us": max(rep_medians),
        "mean_us": float(np.median(means)),
        "mean_min_us": min(means),
        "mean_max_us": max(means),
        "timer_overhead_ns": overhead,
    }


#: what is read and written between two cold calls: more than this machine's caches hold
FLUSH_BYTES = 32 * 2**20
COLD_SAMPLES, COLD_TIMED = 2500, 500


def cold_law(scenario: Scenario, controller: str, repeats: int = 3, samples: int = COLD_SAMPLES,
             timed: int = COLD_TIMED) -> dict:
    """The controller's ``update`` per sample, hot and with the caches flushed (``--cold``)."""
    from gluepump_bringup.simulate import closed_loop

    ctrl = scenario.build_controller(controller)
    inputs: list[ControlInput] = []

    def record(inp: ControlInput):
        inputs.append(inp)
        return ctrl.update(inp)

    for _ in closed_loop(scenario, scenario.build_line(), ctrl, samples, command=record):
        pass
    flush = np.ones(FLUSH_BYTES // 8)
    clock = time.perf_counter_ns
    passes: dict[str, list[float]] = {"hot": [], "cold": []}
    gc.disable()
    try:
        for _ in range(repeats):
            for kind in passes:
                times = []
                for inp in inputs[-timed:]:
                    if kind == "cold":
                        flush.sum()
                        flush[::7] += 1.0
                    a = clock()
                    ctrl.update(inp)
                    times.append(clock() - a)
                passes[kind].append(float(np.median(times)) / 1e3)
    finally:
        gc.enable()
    return {"scenario": scenario.name, "controller": controller, "timed": min(timed, len(inputs)),
            "hot_us": passes["hot"], "cold_us": passes["cold"]}


def cold_table(res: dict) -> str:
    return "\n".join([
        f"{res['controller']} on {res['scenario']}: `update` per sample, median of {res['timed']} samples per pass",
        "", "| pass | median us per repeat |", "|---|---|",
        *(f"| {kind} | {', '.join(f'{v:.1f}' for v in res[f'{kind}_us'])} |" for kind in ("hot", "cold"))])


def run(quick: bool = False, scenario: str = "case2-sine", repeats: int | None = None) -> dict:
    sc = Scenario.load(scenario)
    duration = 1.0 if quick else None
    repeats = repeats or (2 if quick else 5)
    rows = []
    for name in CONTROLLERS:
        print(f"[bench_core] {name}", file=sys.stderr, flush=True)
        rows.append(bench_controller(sc, name, repeats, duration))
    base = next(r for r in rows if r["controller"] == "ppc_smdsc")
    for r in rows:
        r["ratio_to_ppc_smdsc"] = r["median_us"] / base["median_us"]
    return {"scenario": scenario, "duration_s": sc.samples(duration) * sc.dt, "rows": rows}


def table(res: dict) -> str:
    lines = [
        f"Scenario {res['scenario']}, {res['duration_s']:g} s replayed ({res['rows'][0]['samples']} samples) "
        f"x {res['rows'][0]['repeats']} repeats; per-call timer overhead "
        f"{res['rows'][0]['timer_overhead_ns']:.0f} ns subtracted.",
        "",
        "| controller | median µs | p99 µs | max µs | per-repeat median min..max µs | timeit mean µs (min..max) | median / ppc_smdsc |",
        "|---|---:|---:|---:|---:|---:|---:|",
    ]
    for r in res["rows"]:
        lines.append(
            f"| {r['controller']} | {r['median_us']:.1f} | {r['p99_us']:.1f} | {r['max_us']:.0f} | "
            f"{r['median_of_repeats_min_us']:.1f}..{r['median_of_repeats_max_us']:.1f} | "
            f"{r['mean_us']:.1f} ({r['mean_min_us']:.1f}..{r['mean_max_us']:.1f}) | {r['ratio_to_ppc_smdsc']:.2f} |"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--scenario", default=None, help="default case2-sine (--cold: gmd-a, the 10 Hz line)")
    parser.add_argument("--repeats", type=int, default=None)
    parser.add_argument("--cold", action="store_true", help="the update alone, hot and with the caches flushed")
    parser.add_argument("--controller", default=None, help="--cold: the controller (default: the scenario's)")
    args = parser.parse_args(argv)
    if args.cold:
        sc = Scenario.load(args.scenario or "gmd-a")
        print(cold_table(cold_law(sc, args.controller or sc.controller, args.repeats or 3)))
        return 0
    print(table(run(args.quick, args.scenario or "case2-sine", args.repeats)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
