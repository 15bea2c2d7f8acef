"""The line split over a real network link: the plant and the recorder in one Linux network
namespace, the controller, both observers and the setpoint in another, a veth pair between
them, random packet loss (nftables) of 0 and 5 %, and a cut link that the plant's command
watchdog must turn into a stopped pump. Realtime mode, gmd-a-fast (the 1 kHz load profile). Needs root for ``ip netns``
and ``nft`` (skipped, saying why, where they are missing); the machinery is bench/network.py.

The metrics of every loss rate are printed (also without -s) and written to
<pytest tmp>/network/network_metrics.json. Timing and loss effects are reported, not asserted
(the machine is shared); what is asserted is that the link really carries the line and drops
what it is told to, that the recorder sees every topic, and the watchdog's behaviour."""

from __future__ import annotations

import json
import os
import re
import sys
import time
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "bench"))

import network as net  # bench/network.py

from gluepump_bringup.bag import read_bag

pytestmark = pytest.mark.wallclock  # a link with real loss and delay on the wall clock

NS = "/gluepump"
LOSS_RATES = (0, 5)  # (bench/network.py runs 1 % too; here the CI's 20 min keep two)
DURATION_S = 6.0
CUT_DURATION_S = 6.0
#: the cut test runs gmd-a-fast at 5 ms (200 Hz) instead of 1 ms: the same loop (headless, 8 s: iae 51.137
#: against 51.144), a fifth of the CPU, so that on a loaded machine the controller is not starved
#: into its stale safe command before the cut and the pump really runs when the link goes
CUT_SCENARIO = "extends: gmd-a-fast\nname: gmd-a-fast-5ms\nsample_time: 0.005\n"
CUT_DT = 0.005
RAMP_HZ_PER_S = 10.0  # gmd-a-fast's inverter
CUT_WHEN_HZ = 3.0  # the link is cut once the pump runs (u_applied in the bag) ...
CUT_WAIT_S = (1.0, 4.0)  # ... at the earliest / latest this many wall seconds after "all nodes ready"
PLANT_TOPICS = ("flow", "state", "plant/truth")
OTHER_TOPICS = ("setpoint", "observers/eso1", "observers/eso2", "inverter/frequency_cmd", "controller/status")


def latest_applied(bag_dir: Path) -> float | None:
    """u_applied of the last plant/truth sample in the bag the recorder is still writing
    (chunks are flushed every 200 messages; a torn last chunk ends the read)."""
    from mcap.records import Channel, Message, Schema
    from mcap.stream_reader import StreamReader
    from mcap_ros2.decoder import DecoderFactory

    path = bag_dir / "bag_0.mcap"
    if not path.exists():
        return None
    schemas, channel, last = {}, None, None
    with open(path, "rb") as f:
        try:
            for record in StreamReader(f, validate_crcs=True).records:
                if isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel) and record.topic == f"{NS}/plant/truth":
                    channel = record
                elif isinstance(record, Message) and channel is not None and record.channel_id == channel.id:
                    last = record
        except Exception:  # the chunk being written
            pass
    if last is None:
        return None
    msg = DecoderFactory().decoder_for(channel.message_encoding, schemas[channel.schema_id])(last.data)
    return float(msg.position[list(msg.name).index("u_applied")])


@pytest.fixture(scope="module")
def netns_ok() -> None:
    reason = net.netns_unavailable()
    if reason:
        pytest.skip(f"network test needs `ip netns` and `nft` as this user: {reason}")
    net.remove_stale_namespaces()  # left by a test run that was killed before its cleanup


@pytest.fixture
def netns_pair(netns_ok):
    """A fresh pair of namespaces; deleted at teardown whatever happened (a bringup left
    running is killed first; its nodes die with it)."""
    pair = net.NetnsPair()
    pair.procs = []
    try:
        pair.__enter__()
        yield pair
    finally:
        for proc in pair.procs:
            if proc.poll() is None:
                proc.kill()
                proc.wait(timeout=30)
        pair.close()
        assert not pair.exists(), f"namespaces {pair.a}, {pair.b} were not deleted"


def domain() -> int:
    return int(os.environ["ROS_DOMAIN_ID"])  # conftest.py: one of our own (GLUEPUMP_TEST_DOMAIN pins it)


def applied_commands(bag: dict, dt: float = 1e-3) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """plant/truth: log times (ns, when the recorder got it), sample indices, u_applied."""
    truth = bag[f"{NS}/plant/truth"]
    log_ns = np.array([t for t, _ in truth], dtype=np.int64)
    stamps = np.array([m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for _, m in truth], dtype=np.int64)
    k = np.round((stamps - stamps[0]) / (dt * 1e9)).astype(np.int64)
    u = np.array([m.position[list(m.name).index("u_applied")] for _, m in truth])
    return log_ns, k, u


@pytest.fixture(scope="module")
def loss_rows(netns_ok, tmp_path_factory):
    rows = []
    for loss in LOSS_RATES:
        out = tmp_path_factory.mktemp(f"network-loss{loss}") / "run"
        pair = net.NetnsPair()
        with pair:
            assert pair.exists()
            pair.set_loss(loss)
            proc = net.start_split(pair, out, domain(), "--scenario", "gmd-a-fast", "--mode", "realtime",
                                   "--duration", str(DURATION_S))
            try:
                code, metrics, stderr = net.finish(proc)
            finally:
                if proc.poll() is None:
                    proc.kill()
                counters = pair.counters()
        assert not pair.exists()
        row = net.summarize(loss, code, metrics, out, counters)
        row["metrics"], row["stderr"] = metrics, stderr[-3000:]
        rows.append(row)
    json_path = tmp_path_factory.mktemp("network") / "network_metrics.json"
    json_path.write_text(json.dumps([{k: v for k, v in r.items() if k not in ("metrics", "stderr")} for r in rows],
                                    indent=2) + "\n")
    return rows, json_path


def test_packet_loss_on_the_link_metrics_per_rate(loss_rows, capsys):
    rows, json_path = loss_rows
    with capsys.disabled():
        print(f"\n\nsplit line over veth + nft loss ({net.machine_line(DURATION_S)})\n{net.table(rows)}\n"
              f"metrics: {json_path}\n")
    for row in rows:
        loss, metrics, why = row["loss_pct"], row["metrics"], row["stderr"]
        # the run completed: every node stopped cleanly; lost messages (a loaded machine, a lossy link) are
        # allowed, and so is a loop that lost its envelope over them (the table reports it; metrics' status
        # says envelope_lost instead of a bare ok since issue 12)
        assert metrics["status"] in ("ok", "messages_lost", "envelope_lost"), (loss, metrics.get("failure"), why)
        assert "failure" not in metrics, (loss, metrics["failure"], why)
        assert all(code == 0 for code in metrics["exit_codes"].values()), (loss, metrics["exit_codes"])
        assert row["samples"] == round(DURATION_S / 1e-3), loss
        # the link carries the line: every state sample crosses it to eso1, eso2 and the controller
        assert row["link_packets"] >= metrics["messages_published"][f"{NS}/state"], (loss, row)
        # and drops what it is told to (binomial: 5 % of > 10^4 packets is far from 2 % and 9 %)
        dropped = row["link_dropped"] / row["link_packets"]
        if loss == 0:
            assert row["link_dropped"] == 0
        else:
            assert 0.4 * loss / 100 < dropped < 1.8 * loss / 100, (loss, row["link_dropped"], row["link_packets"])
        # the recorder, beside the plant, sees every topic of both sides
        for topic in (*PLANT_TOPICS, *OTHER_TOPICS):
            assert metrics["messages_recorded"].get(f"{NS}/{topic}", 0) > 0, (loss, topic)
        # the metrics are there (their values are the table's, not asserted; iae can be NaN when the
        # recorder missed the first setpoint samples, see docs/network.md)
        assert row["iae"] is None or isinstance(row["iae"], float), loss
        assert isinstance(row["envelope_violations"], int) and isinstance(row["watchdog_trips"], int)
        assert "sensor_to_command_latency_ms" in metrics["timing"], loss
    # over the clean link the loop works: commands answer their samples and drive the pump. (With
    # loss the reliable topics stall behind repairs, the controller sees stale inputs and sends
    # the safe command: measured in the table, docs/network.md, not asserted)
    clean = rows[0]
    assert clean["loss_pct"] == 0 and clean["latency_p99_ms"] >= clean["latency_p50_ms"] > 0
    _, _, u = applied_commands(read_bag(Path(clean["run_dir"]) / "bag"))
    assert u.max() > 5.0, "over the clean link the inverter was never driven"


def test_cutting_the_link_trips_the_watchdog_and_stops_the_pump(netns_pair, tmp_path, capsys):
    pair, out = netns_pair, tmp_path / "run"
    pair.set_loss(0)
    scenario = tmp_path / "gmd-a-fast-5ms.yaml"
    scenario.write_text(CUT_SCENARIO)
    proc = net.start_split(pair, out, domain(), "--scenario", str(scenario), "--mode", "realtime",
                           "--duration", str(CUT_DURATION_S))
    pair.procs.append(proc)
    ready_wall = net.wait_running(out, proc)
    time.sleep(CUT_WAIT_S[0])
    while time.time() < ready_wall + CUT_WAIT_S[1] and (latest_applied(out / "bag") or 0.0) < CUT_WHEN_HZ:
        time.sleep(0.2)
    cut_wall = time.time()
    pair.link_down()  # in the controller's namespace
    _code, metrics, stderr = net.finish(proc)

    # the run ends with lost messages (the controller side's topics never reach the recorder
    # again), but every node stops on its own
    assert "failure" not in metrics, (metrics.get("failure"), stderr[-2000:])
    assert all(c == 0 for c in metrics["exit_codes"].values()), metrics["exit_codes"]
    report = json.loads((out / "nodes" / "plant.json").read_text())
    assert report["watchdog_trips"] >= 1, report
    assert report["samples"] == round(CUT_DURATION_S / CUT_DT)

    # the plant's log: the watchdog tripped after the cut (ROS log times are wall seconds)
    plant_log = (out / "logs" / "plant.log").read_text(errors="replace")
    trips = [float(t) for t in re.findall(r"\[WARN\] \[(\d+\.\d+)\] \[[^]]*plant\]: command watchdog", plant_log)]
    assert trips and max(trips) >= cut_wall, (cut_wall, trips, plant_log[-2000:])
    with capsys.disabled():
        first = min(t for t in trips if t >= cut_wall)
        print(f"\nlink cut {cut_wall - ready_wall:.1f} s after the start; first watchdog trip {first - cut_wall:.2f} s "
              f"after the cut (actuator.watchdog_timeout 0.5 s); plant {report['samples']} samples, "
              f"period max {report['timing']['period_ms']['max']:.0f} ms")
    assert "driving the inverter to 0" in plant_log
    # the nodes' UDP sends never block (config/fastdds-subnet.xml), so the plant's loop goes on
    # and the watchdog trips at its timeout (0.5 s), not seconds later; 1.5 s leaves room for a
    # loaded machine
    assert first - cut_wall < 1.5, f"first watchdog trip {first - cut_wall:.2f} s after the cut"

    bag = read_bag(out / "bag")
    cut_ns = int(cut_wall * 1e9)
    # the recorder sits with the plant: the plant's topics go on being recorded after the cut;
    # nothing of the controller side published after it can arrive. Every sample's stamp is at
    # most the wall time its state sample was published (realtime: t0 + k dt, ticks never early),
    # and each controller-side message is stamped with the state sample it answers
    # every plant topic recorded to the end of the run (as flow, which no far-side node reads)
    end_ns = max(t for t, _ in bag[f"{NS}/flow"])
    starved = [topic for topic in PLANT_TOPICS
               if sum(t > cut_ns + 10**9 for t, _ in bag[f"{NS}/{topic}"]) <= 0.5 / CUT_DT
               or max(t for t, _ in bag[f"{NS}/{topic}"]) < end_ns - 0.5e9]
    # (until 2026-12-23 state, inverter/frequency and plant/truth stopped reaching it 0.2-2 s
    # after the cut: the datagrams the kernel holds for the far side's unresolved address filled
    # the plant's UDP send buffer (the default 208 KiB, as unres_qlen_bytes), and the sends
    # failed; config/fastdds-subnet.xml now asks for 4 MiB, docs/network.md)
    assert not starved, f"the recorder beside the plant lost {starved} after the link cut"
    for topic in OTHER_TOPICS:
        late = [m for _, m in bag.get(f"{NS}/{topic}", [])
                if m.header.stamp.sec * 10**9 + m.header.stamp.nanosec > cut_ns + 10**8]
        assert not late, (topic, len(late))

    # plant/truth (what the recorder got after the cut): the pump was running; u_applied ramps
    # (at most the inverter's 10 Hz/s per second of samples) down to the safe command 0 and stays
    # there to the last sample
    log_ns, k, u = applied_commands(bag, CUT_DT)
    after = log_ns > cut_ns
    k_after, u_after = k[after], u[after]
    assert len(u_after) > 1.0 / CUT_DT, len(u_after)
    assert u_after[0] > 1.0, (f"the pump was not running when the link was cut (u_applied {u_after[0]:.3f} Hz, "
                              f"{cut_wall - ready_wall:.1f} s after the start): the machine is too loaded")
    nonzero = np.nonzero(u_after > 1e-9)[0]
    first_zero = nonzero[-1] + 1
    assert first_zero < len(u_after) - 0.2 / CUT_DT, "u_applied did not reach 0 (safe_command) after the cut"
    assert np.all(u_after[first_zero:] == 0.0)
    # the last descent (a command still in the plant's queue can release the watchdog once more)
    rises = np.nonzero(np.diff(u_after[:first_zero + 1]) > 1e-9)[0]
    start = rises[-1] + 1 if len(rises) else 0
    steps, gaps = np.diff(u_after[start:first_zero + 1]), np.diff(k_after[start:first_zero + 1])
    assert u_after[start] > 1.0, f"the pump was at {u_after[start]:.3f} Hz when the ramp down began"
    assert np.all(-steps <= RAMP_HZ_PER_S * CUT_DT * gaps + 1e-9), "u_applied fell faster than the inverter's ramp"
