#!/usr/bin/env python3
# ruff: noqa: E501  (markdown table rows are long lines)
"""The node graph: lockstep real-time factor, realtime jitter and latency, CPU per node, and
the recorder's throughput, each with GLUEPUMP_EXECUTOR=loop (default: every node serves its
sample subscriptions and timer itself), =events (rclpy's EventsExecutor runs everything) and
=single (the SingleThreadedExecutor runs everything).

    .venv/bin/python bench/bench_graph.py [--quick] [--out DIR]
    .venv/bin/python bench/bench_graph.py --line-rate [--scenario S] [--duration 600] [--busy 1] [--idle-spinners]
    .venv/bin/python bench/bench_graph.py --focus [--duration 10]

``--line-rate``: the calibrated line's rate (the scenario's sample time; gmd-a) in realtime
with ``--busy`` competing processes, each keeping one core busy (a Python busy loop): samples
without a fresh command, sensor-to-command latency, overruns, clock drift, period, CPU per
node, and what the OS granted the nodes (SCHED_FIFO, affinity, mlockall); ``--idle-spinners``
adds a busy loop at SCHED_IDLE pinned to each CPU, which any other task preempts: the CPUs then
never halt (a userspace stand-in for ``idle=poll``, to see whether waking idle virtual CPUs is
what the latency is made of). ``--focus``: the
nodes' own loop only: 1 kHz realtime on case2-sine and gmd-a(-fast), lockstep case2-sine.

Every graph run is the CLI (``python -m gluepump_bringup.run --scenario S --mode M --duration D
--json --out RUN_DIR``) in a subprocess with its own ROS domain, nodes in separate processes.

* lockstep (case2-sine, 1 kHz): the real-time factor = simulated seconds / wall seconds of the
  run phase, from the plant's log lines "all nodes ready; running" and "run complete"
  (RUN_DIR/logs/plant.log, ROS log time stamps); the sensor-to-command latency of every sample
  from RUN_DIR/nodes/plant.json.
* realtime (gmd-a-fast, the 1 kHz load profile, if it exists: the paper's gains are unstable with
  realtime delays): period jitter |period - 1 ms| (p50, p99, max) and sensor-to-command latency (p50, p99) from
  metrics.json 'timing', commands missed, messages lost.
* CPU per node: /proc/<pid>/stat utime + stime of each node process (found by its command line,
  which holds RUN_DIR/params/<node>.yaml), polled every 0.1 s until it exits; reported over the
  run phase (CPU seconds / wall seconds of the run phase, 100 % = one core).
* host steal (line rate): /proc/stat's ``steal`` polled with the CPU, over the run phase and its
  worst 1 s window: time the hypervisor ran someone else while this VM's CPUs had work, which no
  priority inside the VM can win back (the series is kept in RUN_DIR/host_steal.json).
* recorder throughput: gluepump_bringup.recorder_node alone, and a publisher process that sends
  JointState samples at increasing rates (one topic per rate, 2 s each, the line's QoS); the
  bag's per-topic counts against the published counts. The throughput before a drop is the
  highest achieved rate with nothing lost.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
NODE_NAMES = ("recorder", "setpoint", "eso1", "eso2", "controller", "plant")
CLK_TCK = os.sysconf("SC_CLK_TCK")
LOG_TIME = re.compile(r"\[(\d+\.\d+)\]")


def _env(executor: str, domain: int) -> dict[str, str]:
    env = dict(os.environ)
    env.update(
        GLUEPUMP_EXECUTOR=executor,
        ROS_DOMAIN_ID=str(domain),
        ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
        AMENT_PREFIX_PATH=env.get("AMENT_PREFIX_PATH", sys.prefix),
        PYTHONUNBUFFERED="1",
    )
    return env


def _proc_cpu(pid: int) -> float | None:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = stat[stat.rindex(")") + 2:].split()
    return (int(fields[11]) + int(fields[12])) / CLK_TCK  # utime, stime (fields 14, 15)


def host_steal_s() -> float:
    """CPU time the hypervisor gave to others while this VM's CPUs wanted it (``steal`` in /proc/stat)."""
    fields = Path("/proc/stat").read_text().split("\n", 1)[0].split()
    return int(fields[8]) / CLK_TCK  # cpu user nice system idle iowait irq softirq steal


def steal_over(series: list[tuple[float, float]], t0: float, t1: float) -> dict:
    """The host's steal in [t0, t1] from ``(wall time, steal s)`` samples: the total and the worst 1 s."""
    times = np.array([p[0] for p in series])
    steal = np.array([p[1] for p in series])
    total = float(np.interp(t1, times, steal) - np.interp(t0, times, steal))
    ends = np.arange(t0 + 1.0, t1 + 1e-9, 1.0)
    worst = float(np.max(np.interp(ends, times, steal) - np.interp(ends - 1.0, times, steal))) if ends.size else total
    return {"run_s": total, "worst_1s_ms": 1e3 * worst}


def _find_nodes(params_dir: str, known: dict[int, str]) -> None:
    for entry in os.listdir("/proc"):
        if not entry.isdigit() or int(entry) in known:
            continue
        try:
            cmd = Path(f"/proc/{entry}/cmdline").read_bytes().decode(errors="replace")
        except OSError:
            continue
        if params_dir in cmd:
            for node in NODE_NAMES:
                if f"{params_dir}/{node}.yaml" in cmd:
                    known[int(entry)] = node


def run_graph_cli(scenario: str, mode: str, duration: float, executor: str, run_dir: Path, domain: int,
                  controller: str | None = None) -> dict:
    """One graph run through the CLI, with CPU sampling of its node processes."""
    cmd = [sys.executable, "-m", "gluepump_bringup.run", "--scenario", scenario, "--mode", mode,
           "--duration", str(duration), "--json", "--out", str(run_dir)]
    if controller:
        cmd += ["--controller", controller]
    params_dir = str((run_dir / "params").resolve())
    series: dict[str, list[tuple[float, float]]] = {n: [] for n in NODE_NAMES}
    steal: list[tuple[float, float]] = []
    pids: dict[int, str] = {}
    start = time.time()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=_env(executor, domain),
                            cwd=ROOT, text=True)
    while proc.poll() is None:
        _find_nodes(params_dir, pids)
        now = time.time()
        steal.append((now, host_steal_s()))
        for pid, node in pids.items():
            cpu = _proc_cpu(pid)
            if cpu is not None:
                series[node].append((now, cpu))
        time.sleep(0.1)
    out, err = proc.communicate()
    wall = time.time() - start
    metrics = json.loads(out.strip().splitlines()[-1]) if out.strip() else {}
    plant_report = {}
    try:
        plant_report = json.loads((run_dir / "nodes" / "plant.json").read_text())
    except (OSError, json.JSONDecodeError):
        pass
    t_run0 = t_run1 = None
    try:
        for line in (run_dir / "logs" / "plant.log").read_text().splitlines():
            m = LOG_TIME.search(line)
            if m and "all nodes ready; running" in line:
                t_run0 = float(m.group(1))
            elif m and "run complete" in line:
                t_run1 = float(m.group(1))
    except OSError:
        pass
    run_wall = (t_run1 - t_run0) if (t_run0 and t_run1) else None
    host_steal = steal_over(steal, t_run0, t_run1) if run_wall and len(steal) > 1 else None
    if steal:
        (run_dir / "host_steal.json").write_text(json.dumps(steal))
    cpu = {}
    for node, pts in series.items():
        if not pts:
            cpu[node] = None
            continue
        times = np.array([p[0] for p in pts])
        values = np.array([p[1] for p in pts])
        entry = {"total_s": float(values[-1])}
        if run_wall:
            a = float(np.interp(t_run0, times, values))
            b = float(np.interp(t_run1, times, values))
            entry["run_s"] = b - a
            entry["run_pct"] = 100.0 * (b - a) / run_wall
        cpu[node] = entry
    return {
        "realtime_os": plant_report.get("realtime_os"),
        "scenario": scenario, "mode": mode, "duration_s": duration, "executor": executor,
        "returncode": proc.returncode, "status": metrics.get("status"), "wall_s": wall, "run_wall_s": run_wall,
        "rtf": (duration / run_wall) if run_wall else None,
        "messages_lost": metrics.get("messages_lost"),
        "messages_recorded": sum((metrics.get("messages_recorded") or {}).values()),
        "timing": metrics.get("timing"),
        "lockstep_latency_ms": (plant_report.get("timing") or {}).get("sensor_to_command_latency_ms"),
        "cpu": cpu, "host_steal": host_steal, "run_dir": str(run_dir), "stderr_tail": err.strip().splitlines()[-3:],
    }


# ---- recorder throughput --------------------------------------------------------------------------
def _publisher_main(argv: list[str]) -> int:
    """The stress publisher (a separate process): publishes on one topic per rate."""
    p = argparse.ArgumentParser()
    p.add_argument("--ns", required=True)
    p.add_argument("--rates", required=True)
    p.add_argument("--seconds", type=float, default=2.0)
    args = p.parse_args(argv)
    import rclpy
    from sensor_msgs.msg import JointState

    from gluepump_bringup.recorder_node import SAMPLE_TOPICS
    from gluepump_common.messages import SAMPLE_QOS, values_to_msg

    rclpy.init()
    node = rclpy.create_node("bench_publisher", namespace=args.ns)
    rates = [int(r) for r in args.rates.split(",")]
    pubs = [node.create_publisher(JointState, SAMPLE_TOPICS[i], SAMPLE_QOS) for i in range(len(rates))]
    deadline = time.monotonic() + 30
    while any(p.get_subscription_count() < 1 for p in pubs) and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(0.5)
    report = []
    tick = 0.002
    for rate, pub in zip(rates, pubs, strict=True):
        msg = values_to_msg(("x1", "x2", "x3"), [1.0, 2.0, 3.0], 0)
        sent = 0
        t0 = time.monotonic()
        end = t0 + args.seconds
        while True:
            now = time.monotonic()
            if now >= end:
                break
            due = int((now - t0) * rate)
            while sent < due:
                pub.publish(msg)
                sent += 1
            time.sleep(tick)
        elapsed = time.monotonic() - t0
        report.append({"topic": pub.topic_name, "target_rate": rate, "published": sent, "achieved_rate": sent / elapsed})
        pub.wait_for_all_acked(rclpy.duration.Duration(seconds=3.0))
        time.sleep(0.3)
    print(json.dumps(report), flush=True)
    node.destroy_node()
    rclpy.shutdown()
    return 0


def recorder_throughput(rates: list[int], seconds: float, executor: str, out_dir: Path, domain: int) -> dict:
    import yaml

    from gluepump_bringup.bag import bag_summary

    ns = "/benchrec"
    out_dir.mkdir(parents=True, exist_ok=True)
    params = out_dir / "recorder.yaml"
    params.write_text(yaml.safe_dump({f"{ns}/recorder": {"ros__parameters": {
        "use_sim_time": False, "mode": "realtime", "record": True, "run_dir": str(out_dir.resolve())}}}))
    env = _env(executor, domain)
    rec = subprocess.Popen([sys.executable, "-m", "gluepump_bringup.recorder_node", "--ros-args", "-r", f"__ns:={ns}",
                            "--params-file", str(params)], env=env, cwd=ROOT,
                           stdout=open(out_dir / "recorder.log", "wb"), stderr=subprocess.STDOUT)
    cpu0 = None
    try:
        time.sleep(1.0)
        cpu0 = _proc_cpu(rec.pid)
        t0 = time.time()
        pub = subprocess.run([sys.executable, str(Path(__file__).resolve()), "_publisher", "--ns", ns,
                              "--rates", ",".join(map(str, rates)), "--seconds", str(seconds)],
                             env=env, cwd=ROOT, capture_output=True, text=True, timeout=120 + 10 * len(rates) * seconds)
        wall = time.time() - t0
        cpu1 = _proc_cpu(rec.pid)
        report = json.loads(pub.stdout.strip().splitlines()[-1])
    finally:
        if rec.poll() is None:
            rec.send_signal(signal.SIGINT)
            try:
                rec.wait(timeout=15)
            except subprocess.TimeoutExpired:
                rec.kill()
                rec.wait()
    counts = {t: info["count"] for t, info in bag_summary(out_dir / "bag")["topics"].items()}
    for row in report:
        row["recorded"] = counts.get(row["topic"], 0)
        row["lost"] = row["published"] - row["recorded"]
    clean = None  # the highest rate before the first loss
    for row in report:
        if row["lost"]:
            break
        clean = row["achieved_rate"]
    return {"executor": executor, "seconds_per_rate": seconds, "rows": report, "max_clean_rate": clean,
            "recorder_cpu_pct": (100.0 * (cpu1 - cpu0) / wall) if (cpu0 is not None and cpu1 is not None) else None}


# ---- the benchmark ------------------------------------------------------------------------------
def run(quick: bool = False, out: Path | None = None) -> dict:
    from gluepump_bringup.scenario import list_scenarios

    out = out or ROOT / "runs" / f"bench-graph-{time.strftime('%Y%m%dT%H%M%S')}"
    realtime_scenario = "gmd-a-fast" if "gmd-a-fast" in list_scenarios() else "case2-sine"
    lock_d = 0.3 if quick else 10.0
    real_d = 0.3 if quick else 10.0
    rates = [1000, 5000] if quick else [1000, 2000, 5000, 10000, 20000, 40000]
    seconds = 0.5 if quick else 2.0
    base_domain = 91
    res: dict = {"lockstep": [], "realtime": [], "recorder": [], "realtime_scenario": realtime_scenario}
    for i, executor in enumerate(("loop", "events", "single")):
        print(f"[bench_graph] lockstep case2-sine {lock_d:g} s, executor {executor}", file=sys.stderr, flush=True)
        res["lockstep"].append(run_graph_cli("case2-sine", "lockstep", lock_d, executor,
                                             out / f"lockstep-{executor}", base_domain + i))
        print(f"[bench_graph] realtime {realtime_scenario} {real_d:g} s, executor {executor}", file=sys.stderr, flush=True)
        res["realtime"].append(run_graph_cli(realtime_scenario, "realtime", real_d, executor,
                                             out / f"realtime-{executor}", base_domain + i))
        print(f"[bench_graph] recorder throughput, executor {executor}", file=sys.stderr, flush=True)
        try:
            res["recorder"].append(recorder_throughput(rates, seconds, executor, out / f"recorder-{executor}",
                                                       base_domain + i))
        except (subprocess.SubprocessError, OSError, ValueError, KeyError, IndexError) as exc:
            res["recorder"].append({"executor": executor, "error": str(exc), "rows": [], "max_clean_rate": None,
                                    "recorder_cpu_pct": None})
    res["out"] = str(out)
    return res


BUSY_LOOP = "import os, signal; signal.signal(signal.SIGTERM, lambda *a: os._exit(0))\nwhile True: pass"
#: a busy loop on one CPU (argv[1]) at SCHED_IDLE: whatever else wants the CPU preempts it
IDLE_SPINNER = ("import os, signal, sys; signal.signal(signal.SIGTERM, lambda *a: os._exit(0))\n"
                "os.sched_setaffinity(0, {int(sys.argv[1])}); os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))\n"
                "while True: pass")


def line_rate(scenario: str, duration: float, busy: int, out: Path, domain: int = 88,
              idle_spinners: bool = False) -> dict:
    """The realtime graph at the scenario's rate while ``busy`` processes each keep a core busy
    (and, with ``idle_spinners``, a SCHED_IDLE busy loop on every CPU)."""
    hogs = [subprocess.Popen([sys.executable, "-c", BUSY_LOOP]) for _ in range(busy)]
    if idle_spinners:
        hogs += [subprocess.Popen([sys.executable, "-c", IDLE_SPINNER, str(cpu)])
                 for cpu in sorted(os.sched_getaffinity(0))]
    try:
        load0 = os.getloadavg()[0]
        res = run_graph_cli(scenario, "realtime", duration, "loop", out, domain)
        res["load_start_end"] = (load0, os.getloadavg()[0])
    finally:
        for hog in hogs:
            hog.terminate()
            hog.wait()
    res["busy"] = busy
    res["idle_spinners"] = idle_spinners
    return res


def realtime_rows(rows: list[dict]) -> list[str]:
    """Markdown rows: one realtime run each (metrics.json timing)."""
    lines = ["| run | simulated s | commands missed / samples | latency p50 / p99 / max ms | overruns | clock drift s | "
             "period p99 / max ms | CPU plant / controller / recorder % | lost | status |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---:|---|"]
    for r in rows:
        t = r["timing"] or {}
        lat, per = t.get("sensor_to_command_latency_ms") or {}, t.get("period_ms") or {}
        cpu = [((r["cpu"].get(n) or {}).get("run_pct")) for n in ("plant", "controller", "recorder")]
        label = r.get("label") or (f"{r['scenario']} {r['mode']}" + (f", {r['busy']} busy core" if r.get("busy") else "")
                                   + (", SCHED_IDLE spinners" if r.get("idle_spinners") else ""))
        samples = round(r["duration_s"] / r["sample_time_s"]) if r.get("sample_time_s") else None
        lines.append(f"| {label} | {r['duration_s']:g} | {_f(t.get('commands_missed'), 'd')} / {_f(samples, 'd')} | "
                     f"{_f(lat.get('p50'), '.3f')} / {_f(lat.get('p99'), '.3f')} / {_f(lat.get('max'), '.1f')} | "
                     f"{_f(t.get('overruns'), 'd')} | {_f(t.get('clock_drift_s'), '.4f')} | "
                     f"{_f(per.get('p99'), '.2f')} / {_f(per.get('max'), '.1f')} | "
                     + " / ".join(_f(c, ".0f") for c in cpu) + f" | {_f(r['messages_lost'], 'd')} | {r['status']} |")
    return lines


def focus(duration: float, out: Path, realtime_scenarios: tuple[str, ...], domain: int = 84) -> dict:
    """The nodes' own loop only: 1 kHz realtime per scenario, lockstep case2-sine (ROS domains
    ``domain`` for lockstep, ``domain + 1 + i`` for realtime scenario i)."""
    res = {"realtime": [], "lockstep": []}
    for i, scenario in enumerate(realtime_scenarios):
        print(f"[bench_graph] realtime {scenario} {duration:g} s", file=sys.stderr, flush=True)
        res["realtime"].append(run_graph_cli(scenario, "realtime", duration, "loop", out / f"realtime-{scenario}",
                                               domain + 1 + i))
    print(f"[bench_graph] lockstep case2-sine {duration:g} s", file=sys.stderr, flush=True)
    res["lockstep"].append(run_graph_cli("case2-sine", "lockstep", duration, "loop", out / "lockstep", domain))
    return res


def _f(value, fmt: str = ".2f") -> str:
    return "–" if value is None else format(value, fmt)


def table(res: dict) -> str:
    lines = ["Lockstep, case2-sine at 1 kHz (every node its own process):", "",
             "| executor | simulated s | run-phase wall s | real-time factor | latency p50 / p99 / max ms | whole CLI wall s | lost | status |",
             "|---|---:|---:|---:|---:|---:|---:|---|"]
    for r in res["lockstep"]:
        lat = r["lockstep_latency_ms"] or {}
        lines.append(f"| {r['executor']} | {r['duration_s']:g} | {_f(r['run_wall_s'])} | {_f(r['rtf'], '.3f')} | "
                     f"{_f(lat.get('p50'))} / {_f(lat.get('p99'))} / {_f(lat.get('max'), '.1f')} | {r['wall_s']:.1f} | "
                     f"{_f(r['messages_lost'], 'd')} | {r['status']} |")
    lock_met = all((r["rtf"] or 0) >= 1 for r in res["lockstep"])
    lines += ["", f"Target lockstep >= real time: **{'met' if lock_met else 'NOT met'}**.", "",
              f"Realtime, {res['realtime_scenario']} at 1 kHz:", "",
              "| executor | simulated s | period jitter p50 / p99 / max ms | latency p50 / p99 / max ms | commands missed | lost | status |",
              "|---|---:|---:|---:|---:|---:|---|"]
    for r in res["realtime"]:
        t = r["timing"] or {}
        j, lat = t.get("period_jitter_ms") or {}, t.get("sensor_to_command_latency_ms") or {}
        lines.append(f"| {r['executor']} | {r['duration_s']:g} | {_f(j.get('p50'), '.3f')} / {_f(j.get('p99'), '.3f')} / "
                     f"{_f(j.get('max'), '.1f')} | {_f(lat.get('p50'), '.3f')} / {_f(lat.get('p99'), '.3f')} / "
                     f"{_f(lat.get('max'), '.1f')} | {_f(t.get('commands_missed'), 'd')} | {_f(r['messages_lost'], 'd')} | {r['status']} |")
    rt_met = all(((r["timing"] or {}).get("sensor_to_command_latency_ms") or {}).get("p99") is not None
                 and r["timing"]["sensor_to_command_latency_ms"]["p99"] <= 1.0 for r in res["realtime"])
    lines += ["", f"Target realtime p99 latency <= 1 ms: **{'met' if rt_met else 'NOT met'}**.", "",
              "CPU per node over the run phase (% of one core; total CPU s of the process incl. start-up in brackets):", "",
              "| run | executor | " + " | ".join(NODE_NAMES) + " |", "|---|---|" + "---:|" * len(NODE_NAMES)]
    for r in res["lockstep"] + res["realtime"]:
        cells = []
        for n in NODE_NAMES:
            c = r["cpu"].get(n)
            cells.append("–" if not c else f"{_f(c.get('run_pct'), '.0f')} % ({c['total_s']:.1f})")
        lines.append(f"| {r['mode']} {r['scenario']} | {r['executor']} | " + " | ".join(cells) + " |")
    secs = next((r["seconds_per_rate"] for r in res["recorder"] if "seconds_per_rate" in r), 0.0)
    lines += ["", f"Recorder throughput (recorder_node alone; one publisher process; {secs:g} s per rate, "
              "one topic per rate, reliable, the recorder's queue 10 000 deep):", "",
              "| executor | target msg/s | achieved msg/s | published | recorded | lost |", "|---|---:|---:|---:|---:|---:|"]
    for r in res["recorder"]:
        if r.get("error"):
            lines.append(f"| {r['executor']} | error: {r['error']} | | | | |")
        for row in r["rows"]:
            lines.append(f"| {r['executor']} | {row['target_rate']} | {row['achieved_rate']:.0f} | {row['published']} | "
                         f"{row['recorded']} | {row['lost']} |")
    for r in res["recorder"]:
        lines.append("")
        lines.append(f"{r['executor']}: highest rate before the first loss {_f(r['max_clean_rate'], '.0f')} msg/s "
                     f"(a realtime line sends the recorder 9 sample topics x 1 kHz = 9000 msg/s); recorder CPU during the test "
                     f"{_f(r['recorder_cpu_pct'], '.0f')} % of one core (over the publisher's whole life, its start-up included).")
    for r in res["realtime"]:
        lines.append(f"Realtime {r['executor']}: {r['messages_recorded']} messages recorded, {r['messages_lost']} lost.")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] == "_publisher":
        return _publisher_main(argv[1:])
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--quick", action="store_true")
    p.add_argument("--out", type=Path, default=None)
    p.add_argument("--line-rate", action="store_true", help="the line-rate realtime run with a competing load")
    p.add_argument("--focus", action="store_true", help="1 kHz realtime and lockstep, the nodes' own loop only")
    p.add_argument("--scenario", default="gmd-a", help="--line-rate: the scenario (default gmd-a)")
    p.add_argument("--realtime-scenarios", default="case2-sine,gmd-a-fast",
                   help="--focus: the 1 kHz realtime scenarios (default case2-sine,gmd-a-fast; gmd-a where no -fast)")
    p.add_argument("--duration", type=float, default=None, help="simulated s (--line-rate 600, --focus 10)")
    p.add_argument("--busy", type=int, default=1, help="--line-rate: competing processes, one core each (default 1)")
    p.add_argument("--idle-spinners", action="store_true",
                   help="--line-rate: a SCHED_IDLE busy loop pinned to each CPU, so that no CPU halts")
    p.add_argument("--domain", type=int, default=84,
                   help="--focus: ROS domain of the lockstep run, the realtime runs the next ones (default 84)")
    args = p.parse_args(argv)
    stamp = time.strftime('%Y%m%dT%H%M%S')
    if args.line_rate or args.focus:
        from gluepump_bringup.scenario import Scenario, list_scenarios

        def dt_of(name: str) -> float:
            return Scenario.load(name).dt

        load = os.getloadavg()
        print(f"machine: {os.cpu_count()} cores, load average {load[0]:.1f} / {load[1]:.1f} / {load[2]:.1f} at start",
              flush=True)
    if args.line_rate:
        out = args.out or ROOT / "runs" / f"bench-line-rate-{stamp}"
        r = line_rate(args.scenario, args.duration or 600.0, args.busy, out, idle_spinners=args.idle_spinners)
        r["sample_time_s"] = dt_of(args.scenario)
        print(f"realtime OS requests granted to the plant: {r['realtime_os']}")
        print("\n".join(realtime_rows([r])))
        steal = r["host_steal"] or {}
        print(f"host steal over the run: {_f(steal.get('run_s'))} s, worst 1 s window {_f(steal.get('worst_1s_ms'), '.0f')} ms")
        print(json.dumps({k: r[k] for k in ("timing", "cpu", "host_steal", "load_start_end", "status",
                                            "messages_lost")}))
        return 0
    if args.focus:
        names = [n if n in list_scenarios() else n.removesuffix("-fast")
                 for n in args.realtime_scenarios.split(",") if n]  # "": lockstep only
        res = focus(args.duration or 10.0, args.out or ROOT / "runs" / f"bench-focus-{stamp}", tuple(names),
                    args.domain)
        for r in res["realtime"]:
            r["sample_time_s"] = dt_of(r["scenario"])
        print("\n".join(realtime_rows(res["realtime"])))
        for r in res["lockstep"]:
            lat = r["lockstep_latency_ms"] or {}
            print(f"lockstep case2-sine {r['duration_s']:g} s: real-time factor {_f(r['rtf'], '.3f')}, latency p50 / p99 "
                  f"{_f(lat.get('p50'))} / {_f(lat.get('p99'))} ms, lost {r['messages_lost']}, {r['status']}")
            samples = round(r["duration_s"] / dt_of("case2-sine"))
            per = {n: (c or {}).get("run_s") for n, c in r["cpu"].items()}
            print("lockstep CPU per sample of each node process over the run phase (all its threads, /proc), us: "
                  + ", ".join(f"{n} {_f(None if v is None else 1e6 * v / samples, '.0f')}" for n, v in per.items())
                  + f"; sum {_f(1e6 * sum(v for v in per.values() if v) / samples, '.0f')}")
        print(f"load average at end {os.getloadavg()[0]:.1f}")
        return 0
    res = run(args.quick, args.out)
    print(table(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
