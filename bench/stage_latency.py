#!/usr/bin/env python3
"""Where a realtime sample's latency goes, stage by stage, from a run's bag.

    .venv/bin/python bench/stage_latency.py RUN_DIR [--namespace /gluepump]

In realtime every node stamps a sample's messages with the sample's instant t0 + k·dt (one
time base, issue 15), and the recorder logs each message when it takes it. So log time minus
stamp is how long after the sample instant each stage's output reached the recorder: the
plant's measurement (one hop), the observers' estimates (two hops), the controller's command
(three hops). The differences between the stages are the per-hop costs (the recorder's own
take adds the same to each). Percentiles over the run, in ms.

The recorder also keeps when each message was written by its publisher (MCAP publish_time,
the DDS source timestamp), so the second table splits the path sample by sample without the
recorder's own take in it: from the plant's state to each observer's estimate, from the later
estimate to the controller's command. The third takes the slowest samples (the top
``--slowest`` share by state -> command, default 2 %) and shows which stage grew in them: each
hop's median there against its median over all samples, and in how many of them each stage
(the observers, the controller) had the largest excess.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from gluepump_bringup.bag.reader import read_bag

#: the sample path in the order a sample travels it (topic under the line's namespace, stage)
STAGES = (("flow", "measurement (plant)"), ("observers/eso1", "ESO1 estimate"),
          ("observers/eso2", "ESO2 estimate"), ("inverter/frequency_cmd", "command (controller)"))


def stage_delays_ms(bag_dir: Path, ns: str) -> dict[str, np.ndarray]:
    """Per stage topic: recorder log time minus header stamp of every message, in ms."""
    bag = read_bag(bag_dir)
    out = {}
    for topic, _label in STAGES:
        msgs = bag.get(f"{ns}/{topic}", [])
        out[topic] = np.array([(log_ns - (m.header.stamp.sec * 10**9 + m.header.stamp.nanosec)) / 1e6
                               for log_ns, m in msgs])
    return out


#: the hops of a sample's path, by publish time: (label, from topics (the latest of), to topic)
HOPS = (("state -> ESO1 estimate (hop + ESO1)", ("state",), "observers/eso1"),
        ("state -> ESO2 estimate (hop + ESO2)", ("state",), "observers/eso2"),
        ("later estimate -> command (hop + controller)", ("observers/eso1", "observers/eso2"),
         "inverter/frequency_cmd"),
        ("state -> command", ("state",), "inverter/frequency_cmd"))


def publish_times_ns(bag_dir: Path, ns: str) -> dict[str, dict[int, int]]:
    """Per topic of the path: header stamp -> publish time (ns) of every message."""
    from mcap_ros2.decoder import DecoderFactory

    from gluepump_bringup.bag.reader import iter_messages

    topics = {f"{ns}/{t}": t for t in ("state", *(t for t, _ in STAGES))}
    factory, decoders = DecoderFactory(), {}
    out: dict[str, dict[int, int]] = {t: {} for t in topics.values()}
    for item in iter_messages(bag_dir, topics):
        key = item.channel.id
        if key not in decoders:
            decoders[key] = factory.decoder_for(item.channel.message_encoding, item.schema)
        stamp = decoders[key](item.message.data).header.stamp
        out[topics[item.topic]][stamp.sec * 10**9 + stamp.nanosec] = item.message.publish_time
    return out


def hop_delays_ms(sent: dict[str, dict[int, int]]) -> dict[str, np.ndarray]:
    """Per hop (``HOPS``), over the samples that have all its messages: publish time of the
    hop's output minus the latest publish time of its inputs, in ms."""
    out = {}
    for label, sources, target in HOPS:
        d = [(t - max(sent[s][k] for s in sources)) / 1e6 for k, t in sent[target].items()
             if all(k in sent[s] for s in sources)]
        out[label] = np.array(d)
    return out


def hop_table(delays: dict[str, np.ndarray]) -> list[str]:
    lines = ["| hop (by publish times) | samples | p50 / p90 / p99 / max ms |", "|---|---:|---:|"]
    for label, d in delays.items():
        cells = (" / ".join(f"{np.percentile(d, q):.2f}" for q in (50, 90, 99)) + f" / {d.max():.2f}"
                 if len(d) else "–")
        lines.append(f"| {label} | {len(d)} | {cells} |")
    return lines


#: the per-sample path split into stages: (label, from topics (the latest of), to topic)
SLOW_STAGES = (("observers (state -> later estimate)", ("state",), ("observers/eso1", "observers/eso2")),
               ("controller (later estimate -> command)", ("observers/eso1", "observers/eso2"),
                ("inverter/frequency_cmd",)))


def slowest_samples(sent: dict[str, dict[int, int]], share: float = 0.02) -> dict:
    """Over the samples with every message of the path: the stages' delays (``SLOW_STAGES``,
    ms) at the median of all samples and of the slowest ``share`` by state -> command, and per
    stage the number of slow samples in which its excess over its own median is the largest."""
    topics = ("state", "observers/eso1", "observers/eso2", "inverter/frequency_cmd")
    keys = [k for k in sent["inverter/frequency_cmd"] if all(k in sent[t] for t in topics)]
    if not keys:
        return {"samples": 0}
    stages = np.array([[(max(sent[t][k] for t in to) - max(sent[f][k] for f in src)) / 1e6
                        for _, src, to in SLOW_STAGES] for k in keys])
    total = stages.sum(axis=1)  # state -> command
    slow = stages[total >= np.quantile(total, 1.0 - share)]
    median, slow_median = np.median(stages, axis=0), np.median(slow, axis=0)
    largest = np.argmax(slow - median, axis=1)
    return {"samples": len(keys), "slow": len(slow), "median_ms": median.tolist(),
            "slow_median_ms": slow_median.tolist(),
            "largest_excess": [int(np.sum(largest == i)) for i in range(len(SLOW_STAGES))]}


def slowest_table(res: dict, share: float) -> list[str]:
    if not res["samples"]:
        return ["no sample has every message of the path"]
    lines = [f"| stage | p50 over all {res['samples']} samples ms | p50 over the slowest {100 * share:g} % "
             f"({res['slow']}) ms | slow samples where it grew most |", "|---|---:|---:|---:|"]
    for (label, _, _), a, b, n in zip(SLOW_STAGES, res["median_ms"], res["slow_median_ms"], res["largest_excess"],
                                      strict=True):
        lines.append(f"| {label} | {a:.2f} | {b:.2f} | {n} |")
    return lines


def table(delays: dict[str, np.ndarray]) -> list[str]:
    lines = ["| stage (topic) | messages | after the sample instant p50 / p99 / max ms | added by the stage p50 ms |",
             "|---|---:|---:|---:|"]
    previous = 0.0
    for topic, label in STAGES:
        d = delays[topic]
        if not len(d):
            lines.append(f"| {label} (`{topic}`) | 0 | – | – |")
            continue
        p50 = float(np.percentile(d, 50))
        lines.append(f"| {label} (`{topic}`) | {len(d)} | {p50:.2f} / {np.percentile(d, 99):.2f} / {d.max():.2f} | "
                     f"{p50 - previous:+.2f} |")
        if topic != "observers/eso1":  # the two observers run side by side: one stage
            previous = p50
    return lines


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("run_dir", type=Path)
    p.add_argument("--namespace", default="/gluepump")
    p.add_argument("--slowest", type=float, default=0.02, help="the slowest samples' share (default 0.02)")
    args = p.parse_args(argv)
    bag = args.run_dir / "bag"
    if not bag.is_dir():
        print(f"error: {bag} is not a bag directory (a realtime run's RUN_DIR holds one)", file=sys.stderr)
        return 2
    ns = args.namespace.rstrip("/")
    print("\n".join(table(stage_delays_ms(bag, ns))))
    print()
    sent = publish_times_ns(bag, ns)
    print("\n".join(hop_table(hop_delays_ms(sent))))
    print()
    print("\n".join(slowest_table(slowest_samples(sent, args.slowest), args.slowest)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
