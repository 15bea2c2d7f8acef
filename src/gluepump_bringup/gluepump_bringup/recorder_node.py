"""Recorder node: writes every topic of the line to RUN_DIR/bag (rosbag2-compatible MCAP).

Subscriptions take the serialized bytes (``raw=True``), so the recorder never decodes a sample
on the hot path (it records everything published on the line's topics, a stranger's messages
too: the trace keeps only what the line took, gluepump_bringup.bagtrace); /diagnostics, shared
by every line on the domain, is decoded and only this line's statuses recorded. The node's
sample loop takes every queued message at each wake (no executor callback per message). Chunks
are flushed every ``flush_every`` messages, so a killed recorder leaves a file that
``gluepump_bringup.bag.recover`` completes. On SIGINT it keeps taking messages until none has
arrived for a short while (every publisher has already waited for its acknowledgements), then
closes the bag. A write that fails (a full disk, a vanished directory) is reported at once on
/diagnostics and in the log, and ends the recorder with exit code 4, so the bringup stops the
line; what was flushed before stays readable.
"""

from __future__ import annotations

import time
from collections import Counter

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.qos import QoSProfile
from rclpy.serialization import serialize_message
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import JointState

from gluepump_bringup.bag import BagWriter
from gluepump_bringup.parameters import ALL
from gluepump_common.messages import (
    BELT_SCALE,
    CLOCK,
    COMMAND,
    DEMAND,
    DIAGNOSTICS,
    ESO1,
    ESO2,
    FLOW,
    FREQUENCY,
    SAMPLE_QOS,
    SETPOINT,
    STATE,
    STATUS,
    TRUTH,
    frame_id_of,
    topic_source,
)
from gluepump_common.node_base import GluepumpNode, run_node

SAMPLE_TOPICS = (FLOW, STATE, TRUTH, SETPOINT, ESO1, ESO2, COMMAND, FREQUENCY, STATUS)
#: a line that weighs its chips (parameter ``weighs_chips``) also has these (setpoint/demand only in ratio control)
PRODUCTION_TOPICS = (BELT_SCALE, DEMAND)
#: the recorder's side of the sample topics: as the publishers' (SAMPLE_QOS), but 10 s deep at
#: 1 kHz, so a recorder starved of CPU for a while catches up instead of losing samples
RECORDER_QOS = QoSProfile(history=SAMPLE_QOS.history, depth=10_000, reliability=SAMPLE_QOS.reliability,
                          durability=SAMPLE_QOS.durability)
DRAIN_QUIET_S = 0.3
DRAIN_MAX_S = 5.0


class RecorderNode(GluepumpNode):
    PATH_PRIORITY = -1
    PARAMETERS = ALL

    def __init__(self, params_file: str | None = None) -> None:
        super().__init__("recorder", params_file)
        if self.run_dir is None:
            raise ValueError("recorder: parameter run_dir is required")
        self.flush_every = int(self.config.get("flush_every", 200))
        self.bag = BagWriter(self.run_dir / "bag", flush_every=self.flush_every)
        self.last_message = time.monotonic()
        self.write_errors = 0
        self.from_line: Counter[str] = Counter()
        # a real drive has no plant/truth: waiting for it would keep the line from starting
        record_truth = bool(self.config.get("record_truth", True))
        sample_topics = SAMPLE_TOPICS + (BELT_SCALE,) * bool(self.config.get("weighs_chips", False)) + (
            (DEMAND,) * bool(self.config.get("ratio_control", False)))
        topics = [(t, JointState, "sensor_msgs/msg/JointState") for t in sample_topics if record_truth or t != TRUTH]
        topics.append((DIAGNOSTICS, DiagnosticArray, "diagnostic_msgs/msg/DiagnosticArray"))
        if self.mode == "lockstep":
            topics.append((CLOCK, ClockMsg, "rosgraph_msgs/msg/Clock"))
        for topic, msg_type, type_name in topics:
            full_name = self.resolve_topic_name(topic)  # namespace and remaps applied
            self.bag.add_topic(full_name, type_name, SAMPLE_QOS)
            if topic == DIAGNOSTICS:  # shared by every line on the domain: this line's statuses only
                self.sample_subscription(msg_type, topic, self._line_diagnostics(self._writer_for(full_name)),
                                         qos=RECORDER_QOS, needs_publisher=False)
            else:
                publisher = topic_source(topic, self.get_namespace(), self.run_id, self.shared_namespace)
                source = publisher.encode() if publisher else None
                self.sample_subscription(msg_type, topic, self._writer_for(full_name, source), qos=RECORDER_QOS,
                                         raw=True, with_info=True)

    def _writer_for(self, full_name: str, source: bytes | None = None):
        """The writer of one topic; with ``source``, it also counts the messages that came from
        the line's publisher (``recorded_from_line``: what the loss check compares with what the
        line published, a stranger's messages on the topic are recorded but not counted there).
        Each message is logged when taken, and published (MCAP ``publish_time``) when its
        publisher wrote it, as the DDS reports it (``info``; the take time where it has none)."""
        def write(serialized: bytes, info: dict | None = None) -> None:
            now = time.time_ns()
            sent = info.get("source_timestamp") if info else None
            self.last_message = time.monotonic()
            if self.write_errors:
                self.write_errors += 1  # counted as lost: the file after a failed write is not trusted
                return
            try:
                self.bag.write(full_name, serialized, now, publish_time_ns=sent if sent and sent > 0 else None)
            except OSError as exc:  # a full disk or a vanished directory: say so at once
                self.write_errors += 1
                self.fail(f"cannot write the bag: {exc}; what was flushed before stays readable", code=4)
                return
            if source is not None and frame_id_of(serialized) == source:
                self.from_line[full_name] += 1

        return write

    def _line_diagnostics(self, write):
        """/diagnostics stays the one absolute topic the standard tools (aggregator, rqt)
        read; each status is named ``<namespace>/<node>``, so this line's are the ones under
        its namespace. An array with none of them is not recorded, one with some is recorded
        with those alone."""
        prefix = self.get_namespace().rstrip("/") + "/"

        def record(msg: DiagnosticArray) -> None:
            ours = [st for st in msg.status if st.name.startswith(prefix)]
            if not ours:
                return
            if len(ours) != len(msg.status):
                msg.status = ours
            write(serialize_message(msg))

        return record

    def on_stop(self) -> None:
        """Take what is still in flight, then close the bag."""
        start = time.monotonic()
        while time.monotonic() - self.last_message < DRAIN_QUIET_S and time.monotonic() - start < DRAIN_MAX_S:
            self.serve_samples(0.05)
        try:
            self.bag.close()
        except OSError as exc:
            self.fail(f"cannot finalize the bag: {exc}; gluepump_bringup.bag.recover reads what was flushed", code=4)

    def report(self) -> dict:
        out = super().report()
        out["recorded"] = self.bag.counts()
        out["recorded_from_line"] = dict(self.from_line)
        out["write_errors"] = self.write_errors
        return out


def main(args: list[str] | None = None) -> int:
    return run_node(RecorderNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
