"""The benchmarks run on a tiny size and produce their tables (no timing is asserted)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
BENCH = ROOT / "bench"
sys.path.insert(0, str(BENCH))


def test_bench_run_quick_writes_every_table(tmp_path):
    out = tmp_path / "results.md"
    proc = subprocess.run([sys.executable, str(BENCH / "run.py"), "--quick", "--skip-graph", "--out", str(out)],
                          cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    text = out.read_text()
    for heading in ("## 1. Core step cost", "## 2. Headless simulator vs peers", "## 3. Monte Carlo", "## 5. A shift"):
        assert heading in text
    assert "| ppc_smdsc |" in text and "| adrc |" in text
    assert "scipy solve_ivp per sample" in text and "python-control" in text
    assert "held the envelope" in text
    assert "numpy / scipy" in text and "Quick run" in text


def test_montecarlo_cli_writes_summary_and_figure(tmp_path):
    proc = subprocess.run(
        [sys.executable, "-m", "gluepump_bringup.montecarlo", "--runs", "6", "--duration", "0.2", "--seed", "3",
         "--check", "2", "--out", str(tmp_path), "--json"],
        cwd=ROOT, capture_output=True, text=True, timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    summary = json.loads(proc.stdout)
    assert summary["runs"] == 6 and summary["scenario"] == "case2-uncertain"
    assert 0.0 <= summary["held_envelope_fraction"] <= 1.0
    assert summary["check"]["violations_mismatch"] == 0 and summary["check"]["status_mismatch"] == 0
    assert summary["check"]["iae_rel"] < 1e-9
    assert (tmp_path / "montecarlo_hist.png").stat().st_size > 1000
    assert "[montecarlo]" in proc.stderr  # progress on stderr
    data = json.loads((tmp_path / "montecarlo.json").read_text())
    assert len(data["runs"]["iae"]) == 6


def test_montecarlo_is_seeded():
    from gluepump_bringup.montecarlo import draw
    from gluepump_bringup.scenario import Scenario

    sc = Scenario.load("case2-uncertain")
    a, b, c = draw(sc, 5, 1), draw(sc, 5, 1), draw(sc, 5, 2)
    assert all(np.array_equal(a[k], b[k]) for k in a)
    assert not np.array_equal(a["dg"], c["dg"])


def test_batch_of_one_equals_the_scalar_run_closely():
    """The batched core gives the one-at-a-time trajectory (up to rounding of numpy's tanh/einsum)."""
    from gluepump_bringup.metrics import compute_metrics
    from gluepump_bringup.montecarlo import draw, run_overrides, simulate_batch
    from gluepump_bringup.scenario import Scenario
    from gluepump_bringup.simulate import simulate

    sc = Scenario.load("case2-uncertain")
    draws = draw(sc, 3, 7)
    res = simulate_batch(sc, draws, slice(0, 3), duration=0.3)
    for r in range(3):
        single = Scenario.load(sc.path, overrides=run_overrides(draws, r))
        m = compute_metrics(simulate(single, None, 0.3), single.build_envelope(), scenario="x", controller="y",
                            mode="headless", sample_time=single.dt)
        assert res["envelope_violations"][r] == m["envelope_violations"]
        assert res["iae"][r] == pytest.approx(m["iae"], rel=1e-9)
        assert res["eps_max_abs"][r] == pytest.approx(m["eps_max_abs"], rel=1e-9)


def test_bench_core_cold_times_the_update_hot_and_flushed():
    import bench_core

    from gluepump_bringup.scenario import Scenario

    res = bench_core.cold_law(Scenario.load("gmd-a"), "ppc_smdsc", repeats=1, samples=60, timed=20)
    assert res["timed"] == 20 and len(res["hot_us"]) == len(res["cold_us"]) == 1
    assert all(v > 0 for v in res["hot_us"] + res["cold_us"])
    assert "| cold |" in bench_core.cold_table(res)


def test_bench_graph_lockstep_run_and_table(tmp_path):
    import bench_graph

    domain = int(os.environ.get("ROS_DOMAIN_ID", "0"))
    r = bench_graph.run_graph_cli("case2-sine", "lockstep", 0.3, "events", tmp_path / "run", domain)
    assert r["status"] == "ok", r["stderr_tail"]
    assert r["rtf"] is not None and r["rtf"] > 0
    assert any(c for c in r["cpu"].values())
    text = bench_graph.table({"lockstep": [r], "realtime": [], "recorder": [], "realtime_scenario": "gmd-a"})
    assert "real-time factor" in text and "| events |" in text


def test_host_steal_over_the_run_and_its_worst_second():
    import bench_graph

    # steal grows 0.1 s per s of wall time, and 0.5 s within the second from 12 to 13
    times = np.arange(0.0, 20.01, 0.1)
    steal = 0.1 * times + 0.5 * np.clip(times - 12.0, 0.0, 1.0)
    r = bench_graph.steal_over(list(zip(times, steal, strict=True)), 10.0, 16.0)
    assert r["run_s"] == pytest.approx(0.6 + 0.5)
    assert r["worst_1s_ms"] == pytest.approx(600.0)
    assert bench_graph.host_steal_s() >= 0.0


def test_bench_shift_quick_every_controller(tmp_path):
    """The shift benchmark's short version: every feedback controller, its metrics and the
    section it writes into results.md (no timing asserted)."""
    import bench_shift

    result = bench_shift.run(quick=True)
    names = [r["controller"] for r in result["rows"]]
    assert names == list(bench_shift.feedback_controllers()) and "ppc_smdsc" in names and "constant" not in names
    for r in result["rows"]:
        assert r["samples"] == round(120.0 / 0.1) and r["wall_s"] > 0
        assert set(bench_shift.KEYS) <= set(r)
    out = tmp_path / "results.md"
    out.write_text("# gluepump benchmarks\n\n## 4. Node graph\n\nold\n")
    info = {"date": "today", "cpu": "cpu", "cores": 2, "load_start": 1.0}
    bench_shift.write_section(out, result, info)
    bench_shift.write_section(out, result, info)  # replaces, never duplicates
    text = out.read_text()
    assert text.count(bench_shift.HEADING) == 1 and "## 4. Node graph" in text
    assert "| ppc_smdsc |" in text and "| adrc |" in text


def test_stage_latency_reads_each_stage_delay_from_a_bag(tmp_path):
    """bench/stage_latency.py on a bag whose stage delays are known (a measurement 1 ms after
    each sample instant, the estimates 2 ms, the command 3.5 ms): each stage's p50 and its
    addition come out as written."""
    import stage_latency

    from gluepump_bringup.bag.writer import BagWriter
    from gluepump_common import messages as m

    ns, dt_ns = "/gluepump", 100_000_000
    delays_ms = {"flow": 1.0, "observers/eso1": 2.0, "observers/eso2": 2.0, "inverter/frequency_cmd": 3.5}
    build = {"flow": lambda s: m.flow_to_msg(10.0, s), "observers/eso1": lambda s: m.eso1_to_msg([10.0, 0.0, 0.0], s),
             "observers/eso2": lambda s: m.eso2_to_msg([1.0, 0.0], s),
             "inverter/frequency_cmd": lambda s: m.command_to_msg(20.0, s)}
    with BagWriter(tmp_path / "run" / "bag") as bag:
        for k in range(1, 21):
            stamp = 1_700_000_000_000_000_000 + k * dt_ns
            for topic, delay in delays_ms.items():
                bag.write_msg(f"{ns}/{topic}", build[topic](stamp), stamp + int(delay * 1e6))
    got = stage_latency.stage_delays_ms(tmp_path / "run" / "bag", ns)
    for topic, delay in delays_ms.items():
        np.testing.assert_allclose(got[topic], delay, atol=1e-6, err_msg=topic)
    text = "\n".join(stage_latency.table(got))
    assert "| command (controller) (`inverter/frequency_cmd`) | 20 | 3.50 / 3.50 / 3.50 | +1.50 |" in text, text
    assert stage_latency.main([str(tmp_path / "nothing")]) == 2


def test_the_slowest_samples_name_the_stage_that_grew():
    """Publish times whose stages are known: the observers 0.4 ms, the controller 0.7 ms; in
    the two slowest of 100 samples the controller took 1 ms more, in a third the observers
    0.5 ms more (not among the slowest 2 %)."""
    import stage_latency

    sent = {t: {} for t in ("state", "observers/eso1", "observers/eso2", "inverter/frequency_cmd")}
    for k in range(100):
        state = k * 100_000_000
        later = state + (900_000 if k == 50 else 400_000)
        sent["state"][k] = state
        sent["observers/eso1"][k], sent["observers/eso2"][k] = later, later - 100_000
        sent["inverter/frequency_cmd"][k] = later + (1_700_000 if k >= 98 else 700_000)
    sent["observers/eso1"].pop(10)  # a sample without every message of the path is left out
    res = stage_latency.slowest_samples(sent, 0.02)
    assert res["samples"] == 99 and res["slow"] == 2
    np.testing.assert_allclose(res["median_ms"], [0.4, 0.7])
    np.testing.assert_allclose(res["slow_median_ms"], [0.4, 1.7])
    assert res["largest_excess"] == [0, 2]
    assert "| controller (later estimate -> command) | 0.70 | 1.70 | 2 |" in "\n".join(
        stage_latency.slowest_table(res, 0.02))
