"""What every gluepump node shares: parameters with descriptors, /diagnostics, readiness,
publish counts, and an orderly shutdown on SIGINT/SIGTERM that loses no message.

A node is started as its own process by the bringup::

    python -m gluepump_observers.eso1_node --ros-args -r __ns:=/gluepump --params-file P.yaml

Its parameters come from the params file the bringup generated from the scenario (nested
scenario keys become dotted names, e.g. ``observers.w1``). Each is declared with a descriptor
(description with units, range, read-only unless the node can change it at run time).

The sample path (subscriptions made with ``sample_subscription``, the ``create_sample_timer``)
is served by the node's own loop, ``serve_samples``: one wait set of the sample subscriptions,
every queued sample taken straight from them, the timer run when due. rclpy's executors cost
45-100 us per callback on these machines; at 1 kHz with six processes on two cores that was
more CPU than there is, and the recorder fell behind and lost samples. Everything else
(parameter services, diagnostics) is served by a SingleThreadedExecutor every 50 ms
(``serve_ready``). ``GLUEPUMP_EXECUTOR=events`` or ``=single`` hands everything to that
executor instead (for the benchmark).

Realtime at a line rate (a sample time of ``SLACK_MIN_DT_S`` or more) each node tells its loop
when it has answered a sample (``await_next``): its housekeeping then stays out of the next
sample's window, the garbage collector runs only there, and under SCHED_FIFO the node drops
below the nodes the sample is still on. Each node's priority follows the sample path
(``PATH_PRIORITY``): at 10 Hz on two cores that took the sensor-to-command p99 from 3.1 ms to
1.93 ms over 1 h and 1.68-3.03 ms in 10 min runs (bench/results.md section 6).
"""

from __future__ import annotations

import gc
import json
import math
import os
import signal
import sys
import time
from collections import Counter
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import FloatingPointRange, ParameterDescriptor, SetParametersResult
from rclpy.callback_groups import CallbackGroup
from rclpy.clock import Clock, ClockType
from rclpy.executors import ExternalShutdownException, ShutdownException, SingleThreadedExecutor, TimeoutException
from rclpy.node import Node
from rclpy.parameter import Parameter, parameter_dict_from_yaml_file, parameter_value_to_python
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import JointState

from gluepump_common.messages import (
    CLOCK,
    DIAGNOSTICS,
    LATEST_QOS,
    SAMPLE_QOS,
    SHARED_TOPICS,
    TOPIC_NAMES,
    TOPOLOGY,
    Conversion,
    InputGate,
    MessageRefused,
    SampleEncoder,
    clock_bytes,
    clock_from_msg,
    source_id,
    topic_source,
)
from gluepump_common.parameters import COMMON, ParameterTable, describe, unflatten
from gluepump_common.rclpy_private import new_wait_set
from gluepump_common.realtime import awaited_window, realtime_request_from_env, request_realtime

#: how often the executor serves what is not on the sample path (parameters, diagnostics), s
SERVICE_PERIOD_S = 0.05
#: what rclpy's graph gives for a publisher's node before discovery has brought its name
UNNAMED_NODE = "_NODE_NAME_UNKNOWN_"

#: longest a stopping node waits, in total, for its readers to acknowledge what it published
ACK_WAIT_S = 1.5
#: the same after SIGTERM: the bringup stops a line whose node died (that reader never acks)
FAST_ACK_WAIT_S = 0.3

#: realtime at a sample time of at least this (s): the node keeps its housekeeping in the slack
#: between samples (``GluepumpNode.await_next``); at 1 kHz there is no slack to keep it in
SLACK_MIN_DT_S = 0.01
#: housekeeping (parameter services, diagnostics, garbage collection) stays out of the window
#: from QUIET_BEFORE_S before the awaited sample's instant until the node has answered it (at
#: most AWAITED_AFTER_S after the instant), s
QUIET_BEFORE_S, AWAITED_AFTER_S = 0.003, 0.02
#: a full garbage collection at most this often, in the slack (realtime, slack kept), s
FULL_GC_PERIOD_S = 30.0

#: realtime, SCHED_FIFO asked (GLUEPUMP_RT_PRIORITY = P): each node runs at P plus its
#: ``PATH_PRIORITY``, so that whichever node the sample is at runs first (the plant's DDS
#: threads P+4 and its loop P+1, observers P+3, controller P+2, setpoint P+1, recorder P-1), and
#: drops to P + OFF_PATH once it has answered its sample (``await_next``)
OFF_PATH = -1

#: parameters a node may change at run time (all others are read-only)
RUNTIME_PREFIXES = ("gains.", "setpoint.value", "setpoint.recipe.ratio", "setpoint.recipe.solids")


def descriptor(name: str, read_only: bool, table: ParameterTable) -> ParameterDescriptor:
    """The ROS descriptor of a parameter: its description and range from ``table``."""
    text, bounds = describe(name, table)
    desc = ParameterDescriptor(name=name, description=text, read_only=read_only)
    if bounds is not None:
        desc.floating_point_range = [FloatingPointRange(from_value=bounds[0], to_value=bounds[1], step=0.0)]
    return desc


class ServedByNodeLoop(CallbackGroup):
    """The callback group of the sample subscriptions: executors leave them to the node's
    own loop (``GluepumpNode.serve_samples``)."""

    def can_execute(self, entity: Any) -> bool:
        return False

    def beginning_execution(self, entity: Any) -> bool:
        return False

    def ending_execution(self, entity: Any) -> None:
        pass


class SampleTimer:
    """Due times of a sample timer (``GluepumpNode.create_sample_timer``): every ``period``
    from the first wait, or, given ``next_due``, at the absolute instants it returns (the wall
    schedule of a realtime run: sample k at t0 + k * dt, never shifted by a late run)."""

    def __init__(self, period: float, callback, next_due=None, on_samples=None) -> None:
        self.period = period
        self.callback = callback
        self.next_due = next_due
        self.on_samples = on_samples
        self.due: float | None = None

    def wait_time(self, now: float) -> float:
        if self.next_due is not None:
            due = self.next_due()
            return self.period if due is None else max(0.0, due - now)
        if self.due is None:
            self.due = now + self.period
        return max(0.0, self.due - now)

    def run_if_due(self, now: float) -> None:
        if self.next_due is not None:
            due = self.next_due()
            if due is None or now >= due:
                self.callback()
            return
        if self.due is None:
            self.due = now + self.period
        if now < self.due - 0.5 * self.period:
            return  # an expiry that came early (the events executor delivers missed ones at once)
        self.due = now + self.period if now > self.due + 5 * self.period else self.due + self.period
        self.callback()


#: the nodes whose diagnostics the bringup's progress line shows
PROGRESS_NODES = ("plant", "controller")


class ProgressWriter:
    """The newest snapshot offered is written (whole, then renamed: a reader never sees half
    of one) by a daemon thread; the offering thread never waits for the disk."""

    def __init__(self, path: Path) -> None:
        import threading

        self.path = path
        self._latest: dict[str, Any] | None = None
        self._ready = threading.Event()
        threading.Thread(target=self._run, name=f"progress-{path.stem}", daemon=True).start()

    def offer(self, snapshot: dict[str, Any]) -> None:
        self._latest = snapshot
        self._ready.set()

    def _run(self) -> None:
        tmp = self.path.with_name(f".{self.path.name}")
        while True:
            self._ready.wait()
            self._ready.clear()
            snapshot, self._latest = self._latest, None
            if snapshot is None:
                continue
            try:
                self.path.parent.mkdir(exist_ok=True)
                tmp.write_text(json.dumps(snapshot))
                tmp.replace(self.path)
            except OSError:
                pass  # progress is a courtesy; the run never depends on it


class GluepumpNode(Node):
    """Base of every gluepump node. Subclasses call ``super().__init__(name)`` and then
    create their publishers with ``self.sample_publisher`` and subscriptions as usual.
    ``PARAMETERS``: the descriptions and ranges of what the node's parameter file holds (the
    tables of its own package and of what it runs; gluepump_common.parameters)."""

    PARAMETERS: ParameterTable = COMMON
    #: realtime, SCHED_FIFO asked: the node's priority above GLUEPUMP_RT_PRIORITY, in the order
    #: the sample path runs (run_node)
    PATH_PRIORITY = 0
    #: the node's own loop at this offset instead, below its DDS threads (None: the same)
    LOOP_PRIORITY: int | None = None

    def __init__(self, name: str, params_file: str | None = None) -> None:
        super().__init__(name)
        self.node_key = name
        self.config = self._declare_from_file(params_file)
        self.mode = self.config.get("mode", "lockstep")
        if self.mode not in ("lockstep", "realtime"):
            raise ValueError(f"{name}: mode must be lockstep or realtime, got {self.mode!r}")
        self.record = bool(self.config.get("record", False))
        self.run_dir = Path(self.config["run_dir"]) if self.config.get("run_dir") else None
        self.published: Counter[str] = Counter()
        self.published_stamp_sum: Counter[str] = Counter()
        self.done = False
        self.exit_code = 0
        self.diag_level = DiagnosticStatus.OK
        self.diag_message = "starting"
        self.diag_values: dict[str, str] = {}
        self.hardware_id = "gluepump-sim"
        self._pubs: dict[str, Any] = {}
        self._encoders: dict[str, SampleEncoder] = {}  # sample topic -> its serialized JointState
        self._subs: list[tuple[str, Any]] = []  # subscriptions whose publisher readiness waits for
        self._taken: list[Any] = []  # sample subscriptions, served by serve_samples
        self._sample_timer: SampleTimer | None = None
        self._own_loop = executor_kind() == "loop"
        self._loop_group = ServedByNodeLoop()
        self._wait_set: Any = None
        self._dropped: list[Any] = []
        self._wall = Clock(clock_type=ClockType.STEADY_TIME)
        self.run_id = str(self.config.get("run_id", ""))
        #: two layers behind one belt scale: the scale's namespace (SHARED_TOPICS come from there)
        self.shared_namespace = str(self.config.get("shared_namespace", ""))
        self.source = source_id(self.get_namespace(), name, self.run_id)  # written in every header.frame_id
        self.refusals: Counter[tuple[str, str]] = Counter()  # (topic, reason) -> messages refused
        self.foreign_publishers: dict[str, set[str]] = {}  # topic -> nodes publishing there besides the line's
        self._graph_period: dict[str, float] = {}  # topic -> s between looks at its publishers
        self._last_refusal = -math.inf
        self._throttle: dict[str, float] = {}
        self.realtime_os: dict[str, str] = {}  # what the OS granted a realtime node (run_node)
        self._progress: ProgressWriter | None = None
        self.sample_time = float(self.config.get("sample_time", 1e-3))
        # realtime with slack between samples (await_next): the awaited sample's window
        self.slack_kept = self.mode == "realtime" and self.sample_time >= SLACK_MIN_DT_S
        self._awaited: tuple[float, float] | None = None  # (window start, end), monotonic s
        self._next_full_gc = 0.0
        self.path_priority = 0  # SCHED_FIFO priority granted on the sample path (run_node)
        self.off_path_priority = 0
        self._off_path = False
        diag_qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
        self._diag_pub = self.create_publisher(DiagnosticArray, DIAGNOSTICS, diag_qos)
        self.create_timer(0.25, self.publish_diagnostics, clock=self._wall)
        self.add_on_set_parameters_callback(self._on_set_parameters)

    # ---- parameters --------------------------------------------------------------------
    def _declare_from_file(self, params_file: str | None) -> dict[str, Any]:
        flat: dict[str, Any] = {}
        if params_file:
            found = parameter_dict_from_yaml_file(params_file, target_nodes=[self.get_fully_qualified_name()])
            for pname, pmsg in found.items():
                if pname == "use_sim_time":
                    continue
                value = parameter_value_to_python(pmsg.value)
                read_only = not pname.startswith(RUNTIME_PREFIXES)
                self.declare_parameter(pname, value, descriptor(pname, read_only, self.PARAMETERS))
                flat[pname] = self.get_parameter(pname).value
        return unflatten(flat)

    def _on_set_parameters(self, params: list[Parameter]) -> SetParametersResult:
        for p in params:
            if p.type_ in (Parameter.Type.DOUBLE, Parameter.Type.INTEGER) and not math.isfinite(float(p.value)):
                return SetParametersResult(successful=False, reason=f"{p.name}: must be finite, got {p.value}")
        try:
            reason = self.validate_parameters(params)
        except ValueError as exc:
            reason = str(exc)
        if reason:
            self.get_logger().warning(f"refused parameter change: {reason}")
            self.diag_values["last_refused"] = reason
            return SetParametersResult(successful=False, reason=reason)
        return SetParametersResult(successful=True)

    def validate_parameters(self, params: list[Parameter]) -> str | None:
        """Check (and, if good, take) a run-time change; return the reason to refuse it."""
        return None if not params else f"{params[0].name}: this node takes no run-time changes"

    # ---- topics ------------------------------------------------------------------------
    def create_sample_timer(self, period: float, callback, next_due=None, on_samples=None) -> None:
        """The node's sample timer, run by its sample loop (``serve_samples``); one per node.

        Without ``next_due``: every ``period`` s; after a stall of more than five periods it
        resumes at the rate from now instead of flooding its readers with catch-up samples.
        ``next_due()``: the monotonic time the callback is next due (None: poll every period),
        for a node that keeps the run's wall schedule itself (the realtime plant and setpoint).
        ``on_samples``: called right after samples were taken, so a node that works on data
        answers the sample at once instead of at its timer's next expiry (up to a period later).
        """
        if self._sample_timer is not None:
            raise RuntimeError(f"{self.node_key}: one sample timer per node")
        self._sample_timer = SampleTimer(period, callback, next_due, on_samples)
        if not self._own_loop:  # GLUEPUMP_EXECUTOR=events: the executor fires it
            self.create_timer(period, lambda: self._sample_timer.run_if_due(time.monotonic()), clock=self._wall)

    def sample_publisher(self, msg_type: type, topic: str, names: Sequence[str] | None = None):
        """A publisher of a sample topic. A JointState topic of known names (``TOPIC_NAMES``, or
        ``names``) is written serialized (``messages.SampleEncoder``, ``publish_values``)."""
        pub = self.create_publisher(msg_type, topic, SAMPLE_QOS)
        self._pubs[topic] = pub
        names = names if names is not None else TOPIC_NAMES.get(topic)
        if msg_type is JointState and names is not None:
            self._encoders[topic] = SampleEncoder(names, self.source)
        return pub

    def sample_subscription(self, msg_type: type, topic: str, callback, qos: QoSProfile | None = None,
                            raw: bool = False, needs_publisher: bool = True, convert=None,
                            with_info: bool = False) -> Any:
        """A subscription on the sample path, served by the node's own loop.

        Lockstep needs every sample (deep queue); realtime control a short queue whose newest
        accepted sample the node keeps. ``qos`` overrides that (the recorder keeps every
        sample in both modes); ``raw`` hands the callback the serialized bytes.
        ``needs_publisher``: readiness waits for a publisher. ``with_info``: the callback gets
        ``(message, info)``, info being rmw's message info (``source_timestamp``: when the
        publisher wrote it, system clock ns; ``received_timestamp``).

        ``convert`` (a ``*_from_msg`` of gluepump_common.messages): the message is taken through
        an ``InputGate`` (only from the line's publisher of ``topic``, converted, its stamp on
        the line's time base) and the callback gets the converted ``(stamp, values)``. A
        refusal (``MessageRefused``, from the gate or raised by the callback) is counted and
        reported here (``refuse``) and never reaches the node: one mechanism for every node.
        """
        if qos is None:
            qos = SAMPLE_QOS if self.mode == "lockstep" else LATEST_QOS
        group = self._loop_group if self._own_loop else None
        if convert is not None:
            if not raw and ((msg_type is JointState and isinstance(convert, Conversion))
                            or (msg_type is ClockMsg and convert is clock_from_msg)):
                raw = True  # read in place (InputGate.take_serialized), deserialized only if foreign
                callback = self._intake(topic, convert, callback, serialized=True)
            else:
                callback = self._intake(topic, convert, callback)
        sub = self.create_subscription(msg_type, topic, callback, qos, callback_group=group, raw=raw)
        sub.gluepump_with_info = with_info
        self._taken.append(sub)
        self._wait_set = None  # made anew for the new set of subscriptions
        if needs_publisher:
            self._subs.append((topic, sub))
        return sub

    def input_gate(self, topic: str, convert) -> InputGate:
        """The gate of one input: its source is the line's publisher of ``topic`` (none for
        a topic without a header, /clock)."""
        source = topic_source(topic, self.get_namespace(), self.run_id, self.shared_namespace)
        return InputGate(source, convert, self.sample_time, self.mode)

    def _intake(self, topic: str, convert, callback, serialized: bool = False):
        gate = self.input_gate(topic, convert)
        gate_take = gate.take_serialized if serialized else gate.take
        time_ns = time.time_ns

        def take(msg: Any) -> None:
            try:
                callback(gate_take(msg, time_ns()))
            except MessageRefused as exc:
                self.refuse(topic, exc)

        return take

    def refuse(self, topic: str, exc: MessageRefused) -> None:
        """Count a refused input by topic and reason; report it on /diagnostics (at once, at
        most once a second; the 0.25 s diagnostics timer carries the counts in between) and in
        the log (at most once a second: rclpy's logger costs milliseconds a call). A refusal
        for the source names the nodes that publish on the topic besides the line's one."""
        self.refusals[(topic, exc.reason)] += 1
        self.diag_values[f"refused {topic} {exc.reason}"] = str(self.refusals[(topic, exc.reason)])
        self.diag_values["refused_inputs"] = str(sum(self.refusals.values()))
        detail = str(exc)
        if exc.reason == "source" and self._due(f"graph {topic}", self._graph_period.get(topic, 1.0)):
            self._name_strangers(topic)
        if exc.reason == "source" and self.foreign_publishers.get(topic):
            detail += f"; publishers besides the line's: {sorted(self.foreign_publishers[topic])}"
        self.diag_values["last_refused"] = f"{topic}: {detail}"
        now = time.monotonic()
        self._last_refusal = now
        if self._due("log refusal"):
            self.get_logger().warning(f"refused a message on {topic}: {detail} "
                                      f"({sum(self.refusals.values())} refused so far)")
        if self._due("diagnostics refusal"):
            self.publish_diagnostics()

    def _due(self, key: str, period: float = 1.0) -> bool:
        """True at most once per ``period`` seconds for ``key`` (throttled reporting)."""
        now = time.monotonic()
        if now - self._throttle.get(key, -math.inf) < period:
            return False
        self._throttle[key] = now
        return True

    def _name_strangers(self, topic: str) -> None:
        """Add the nodes publishing on ``topic`` besides the line's to ``foreign_publishers``.
        Until discovery has brought a stranger's node name, the graph gives rclpy's placeholder
        (``_NODE_NAME_UNKNOWN_``): it stands in the list only until the next look, which then
        comes after 0.1 s instead of 1 s, so the name replaces it as soon as it is known."""
        strangers = set(self._strangers(topic))
        unnamed = {s for s in strangers if UNNAMED_NODE in s}
        found = self.foreign_publishers.setdefault(topic, set())
        found.difference_update({s for s in found if UNNAMED_NODE in s})
        found |= strangers
        self._graph_period[topic] = 0.1 if unnamed else 1.0
        if found:
            self.diag_values[f"foreign publishers {topic}"] = ", ".join(sorted(found))
        else:
            del self.foreign_publishers[topic]
            self.diag_values.pop(f"foreign publishers {topic}", None)

    def _strangers(self, topic: str) -> list[str]:
        """The nodes publishing on ``topic`` other than (one instance of) the line's publisher."""
        publisher = TOPOLOGY.get(topic, (None,))[0]
        ns = self.shared_namespace if self.shared_namespace and topic in SHARED_TOPICS else self.get_namespace()
        ours = f"{ns.rstrip('/')}/{publisher}"
        names = [f"{i.node_namespace.rstrip('/')}/{i.node_name}"
                 for i in self.get_publishers_info_by_topic(self.resolve_topic_name(topic))]
        if ours in names:
            names.remove(ours)
        return names

    def stop_taking(self, sub: Any) -> None:
        """Drop a sample subscription for good (its publisher then has one reader fewer)."""
        self._taken = [s for s in self._taken if s is not sub]
        self._wait_set = None
        self._subs = [(t, s) for t, s in self._subs if s is not sub]
        self._dropped.append(sub)  # destroyed after the take that may be using it

    # ---- the sample loop ---------------------------------------------------------------
    def serve_samples(self, max_wait: float) -> int:
        """Wait up to ``max_wait`` s (less if the sample timer is due sooner) for samples,
        take every one that is queued, then run the sample timer if it is due. Returns the
        number of samples taken.

        rclpy's executors cost 45-100 us per callback here (bench/); taking the queued
        samples straight from the subscriptions costs about half, and waiting on a wait
        set of the sample subscriptions alone is cheaper than the executor's full one.
        """
        timer = self._sample_timer
        if timer is not None:
            max_wait = min(max_wait, timer.wait_time(time.monotonic()))
        if self._off_path:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(self.path_priority))
            self._off_path = False
        if self._taken and max_wait > 0.0:
            self._wait_for_samples(max_wait)
        elif max_wait > 0.0:
            time.sleep(max_wait)
        taken = self.take_samples()
        while self._dropped:
            self.destroy_subscription(self._dropped.pop())
        if timer is not None:
            if taken and timer.on_samples is not None:
                timer.on_samples()
            timer.run_if_due(time.monotonic())
        return taken

    def await_next(self, stamp_ns: int) -> None:
        """Realtime, with slack between samples: the node has answered the sample stamped
        ``stamp_ns``; its next work comes with the next sample, at the instant stamp + dt.

        Housekeeping (parameter services, diagnostics, the garbage collector) stays out of the
        window from ``QUIET_BEFORE_S`` before that instant until the node calls this again (at
        most ``AWAITED_AFTER_S`` after it), so that it never delays a sample. Under SCHED_FIFO
        the node drops to the off-path priority until it waits again: what it does after
        answering (an observer's update, the controller's status) yields to the nodes the
        sample is still on. Measured effect: bench/results.md section 6."""
        if not self.slack_kept:
            return
        if self.path_priority and not self._off_path:
            # what the node does after answering (an observer's update, the status) yields to
            # the nodes still on the path; the wait for the next sample restores the priority
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(self.off_path_priority))
            self._off_path = True
        self._awaited = awaited_window(stamp_ns, self.sample_time, QUIET_BEFORE_S, AWAITED_AFTER_S)

    def quiet(self, now: float) -> bool:
        """Whether housekeeping should wait: the awaited sample's window is open."""
        return self._awaited is not None and self._awaited[0] <= now < self._awaited[1]

    def housekeeping_gc(self, now: float) -> None:
        """Realtime with slack: the garbage collector runs here, between samples, not wherever
        an allocation on the sample path happens to trigger it (run_node disables it)."""
        if now >= self._next_full_gc:
            gc.collect()
            self._next_full_gc = now + FULL_GC_PERIOD_S
        else:
            gc.collect(1)

    def take_samples(self) -> int:
        """Run the callback of every queued sample, subscription by subscription."""
        taken = 0
        for sub in self._taken:
            handle = sub.handle
            with_info = sub.gluepump_with_info
            while True:
                with handle:
                    got = handle.take_message(sub.msg_type, sub.raw)
                if got is None:
                    break
                taken += 1
                if with_info:
                    sub.callback(*got)
                else:
                    sub.callback(got[0])
        return taken

    def _wait_for_samples(self, timeout: float) -> None:
        # one wait set while the subscriptions stay the same (a new one per wait costs twice as much)
        if self._wait_set is None:
            self._wait_set = new_wait_set(len(self._taken), self.context.handle)  # rclpy_private: why
        # the handles are held while the wait set holds them (entered and left by hand: an
        # ExitStack costs ~3 us per handle per wait)
        handles = [self.context.handle, *(sub.handle for sub in self._taken)]
        entered = 0
        try:
            for handle in handles:
                handle.__enter__()
                entered += 1
            self._wait_set.clear_entities()
            for handle in handles[1:]:
                self._wait_set.add_subscription(handle)
            self._wait_set.wait(int(timeout * 1e9))
        finally:
            for handle in reversed(handles[:entered]):
                handle.__exit__(None, None, None)

    def publish(self, topic: str, msg: Any) -> None:
        """Publish and count; the sum of the stamps published (ns) goes to the node's report,
        so a reader of the bag can check that the very messages sent are there, not only as
        many. A JointState on a topic with an encoder (``sample_publisher``) and its names
        is written by the encoder, as ``publish_values`` writes it."""
        header = getattr(msg, "header", None)
        if header is not None:
            header.frame_id = self.source  # the subscribers take only their line's publisher
        stamp = header.stamp if header is not None else getattr(msg, "clock", None)
        encoder = self._encoders.get(topic)
        if encoder is not None and isinstance(msg, JointState) and tuple(msg.name) == encoder.names:
            self.publish_values(topic, msg.position, stamp.sec * 1_000_000_000 + stamp.nanosec)
            return
        self._pubs[topic].publish(msg)
        self.published[topic] += 1
        if stamp is not None:
            self.published_stamp_sum[topic] += stamp.sec * 1_000_000_000 + stamp.nanosec

    def publish_values(self, topic: str, values: Sequence[float], stamp_ns: int) -> None:
        """Publish one sample of a JointState topic: ``values`` in the order of its names,
        stamped ``stamp_ns``, from this node (``header.frame_id``); serialized by the topic's
        encoder (no message object is built). NaN, inf or a wrong count raise ValueError."""
        self._pubs[topic].publish(self._encoders[topic].encode(values, stamp_ns))
        self.published[topic] += 1
        self.published_stamp_sum[topic] += stamp_ns

    def publish_clock(self, stamp_ns: int) -> None:
        """/clock = ``stamp_ns`` (lockstep), serialized directly."""
        self._pubs[CLOCK].publish(clock_bytes(stamp_ns))
        self.published[CLOCK] += 1
        self.published_stamp_sum[CLOCK] += stamp_ns

    def ready(self) -> bool:
        """Every subscription has its publisher and every publisher all its subscribers."""
        for _topic, sub in self._subs:
            if self.count_publishers(sub.topic_name) < 1:
                return False
        for topic, pub in self._pubs.items():
            readers = TOPOLOGY.get(topic, ("", ()))[1]
            wanted = len(readers) + (1 if self.record else 0)
            if self.count_subscribers(pub.topic_name) < wanted:
                return False
        return True

    # ---- diagnostics -------------------------------------------------------------------
    def status_name(self) -> str:
        ns = self.get_namespace().rstrip("/")
        return f"{ns}/{self.node_key}"

    def publish_diagnostics(self) -> None:
        if self.diag_message == "starting" and self.ready():
            self.diag_message = "ready"
        values = {**self.diag_values, **{f"published {t}": str(n) for t, n in sorted(self.published.items())}}
        level = self.diag_level
        if time.monotonic() - self._last_refusal < 1.0:  # raised, not replaced: "ready" stays readable
            level = max(level, DiagnosticStatus.WARN)
        status = DiagnosticStatus(
            level=level,
            name=self.status_name(),
            message=self.diag_message,
            hardware_id=self.hardware_id,
            values=[KeyValue(key=k, value=v) for k, v in values.items()],
        )
        arr = DiagnosticArray(status=[status])
        arr.header.stamp = self.get_clock().now().to_msg()
        self._diag_pub.publish(arr)
        self.write_progress(values)

    def write_progress(self, values: dict[str, str]) -> None:
        """RUN_DIR/progress/<node>.json for the bringup's progress line (plant and controller:
        the ones it reads; a file, so the bringup needs no ROS participant of its own). Written
        by a thread of its own: a file write costs up to ~15 ms on this loaded machine's disk,
        which the sample loop must not wait for."""
        if self.run_dir is None or self.node_key not in PROGRESS_NODES:
            return
        if self._progress is None:
            self._progress = ProgressWriter(self.run_dir / "progress" / f"{self.node_key}.json")
        self._progress.offer({"message": self.diag_message, "wall": time.monotonic(), **values})

    def set_status(self, level: bytes, message: str) -> None:
        changed = (level, message) != (self.diag_level, self.diag_message)
        self.diag_level, self.diag_message = level, message
        if changed:
            self.publish_diagnostics()

    def fail(self, message: str, code: int = 3) -> None:
        """Stop this node with an error that the bringup reports."""
        self.get_logger().error(message)
        self.set_status(DiagnosticStatus.ERROR, message)
        self.exit_code = code
        self.done = True

    # ---- shutdown ----------------------------------------------------------------------
    def on_stop(self) -> None:
        """Called once when the spin loop ends, before ``finish`` (a driver stops its pump here)."""

    def report(self) -> dict[str, Any]:
        """What the node writes to RUN_DIR/nodes/<name>.json at the end."""
        refused: dict[str, dict[str, int]] = {}
        for (topic, reason), n in sorted(self.refusals.items()):
            refused.setdefault(topic, {})[reason] = n
        return {"node": self.node_key, "published": dict(self.published),
                "published_stamp_sum_ns": dict(self.published_stamp_sum), "exit_code": self.exit_code,
                "refused": refused, "foreign_publishers": {t: sorted(n) for t, n in self.foreign_publishers.items()},
                "realtime_os": self.realtime_os or None,
                "housekeeping_in_slack": self.slack_kept}

    def finish(self, ack_wait: float = ACK_WAIT_S) -> None:
        """Wait until every reader acknowledged every sample, then write the report."""
        # bounded in total: a reader that died stays "matched" until its lease runs out
        deadline = time.monotonic() + ack_wait
        for pub in self._pubs.values():
            left = max(0.0, deadline - time.monotonic())
            pub.wait_for_all_acked(rclpy.duration.Duration(seconds=left))
        self.set_status(DiagnosticStatus.OK if self.exit_code == 0 else DiagnosticStatus.ERROR,
                        "stopped" if self.exit_code == 0 else self.diag_message)
        self._diag_pub.wait_for_all_acked(rclpy.duration.Duration(seconds=0.2))
        if self.run_dir is not None:
            out = self.run_dir / "nodes"
            out.mkdir(parents=True, exist_ok=True)
            (out / f"{self.node_key}.json").write_text(json.dumps(self.report(), indent=2) + "\n")


def params_file_from_argv(argv: list[str]) -> str | None:
    """The --params-file given after --ros-args (the node reads it to know what to declare)."""
    if "--params-file" in argv:
        i = argv.index("--params-file")
        if i + 1 < len(argv):
            return argv[i + 1]
    return None


def _profiler_for(node: GluepumpNode):
    """GLUEPUMP_PROFILE=<node>[,<node>...]: cProfile that node's loop into
    RUN_DIR/profile-<node>.prof (bench/profile_node.py sorts it by where the time goes). The
    timer is the loop thread's CPU time: what a call costs, not how long a loaded machine kept
    it waiting (a wall-clock profile puts the other processes' time into whatever was running)."""
    if node.run_dir is None or node.node_key not in os.environ.get("GLUEPUMP_PROFILE", "").split(","):
        return None
    import cProfile

    profiler = cProfile.Profile(time.thread_time)
    profiler.enable()
    return profiler


def _mode_in(params_file: str | None) -> str | None:
    """The ``mode`` parameter of a bringup's params file, read before rclpy starts."""
    if not params_file:
        return None
    import yaml

    try:
        data = yaml.safe_load(Path(params_file).read_text()) or {}
    except (OSError, yaml.YAMLError):
        return None  # the node's own parameter loading reports it
    for entry in data.values() if isinstance(data, dict) else ():
        mode = (entry or {}).get("ros__parameters", {}).get("mode") if isinstance(entry, dict) else None
        if mode is not None:
            return mode
    return None


def path_priority(base: int, offset: int) -> int:
    """The SCHED_FIFO priority of a node ``offset`` above ``base`` (GLUEPUMP_RT_PRIORITY), in
    1..99; 0 (SCHED_OTHER) when no priority was asked."""
    return max(1, min(99, base + offset)) if base > 0 else 0


def run_node(factory, argv: list[str] | None = None) -> int:
    """Spin a node until it is done or SIGINT/SIGTERM arrives, then shut it down in order.

    rclpy's own signal handler would shut the context down at once and lose what is still
    queued, so the node installs its own: the signal ends the spin loop, and ``finish``
    still runs with a live context. After SIGTERM (the bringup stopping a line whose node
    died) ``finish`` waits at most FAST_ACK_WAIT_S for acknowledgements: the dead reader
    never sends its own.
    """
    argv = list(sys.argv if argv is None else argv)
    granted: dict[str, str] = {}
    base_priority = priority = 0
    try:
        if _mode_in(params_file_from_argv(argv)) == "realtime":
            # SCHED_FIFO, affinity, mlockall before rclpy starts its threads, so that Fast DDS's
            # receive threads inherit the policy; each optional, a refusal is reported
            base_priority, cpus, lock = realtime_request_from_env()
            priority = path_priority(base_priority, factory.PATH_PRIORITY)
            granted = request_realtime(priority, cpus, lock)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)
    stop = {"signal": None}

    def on_signal(signum, _frame):
        stop["signal"] = signum

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    node = None
    code = 0
    try:
        node = factory(params_file_from_argv(argv))
        if node.mode == "realtime":
            node.realtime_os = granted
            if granted.get("scheduler", "").startswith("SCHED_FIFO"):
                node.path_priority, node.off_path_priority = priority, path_priority(base_priority, OFF_PATH)
                loop = factory.LOOP_PRIORITY
                if loop is not None:  # the node's loop below its DDS threads (which inherited ``priority``)
                    node.path_priority = path_priority(base_priority, loop)
                    os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(node.path_priority))
                    granted["scheduler"] += f" (its DDS threads; its loop SCHED_FIFO {node.path_priority})"
            node.get_logger().info(f"realtime OS requests: {granted}")
        executor = make_executor()
        executor.add_node(node)
        profiler = _profiler_for(node)
        if node._own_loop:
            next_service = 0.0
            if node.slack_kept:
                gc.freeze()  # what start-up made is never collected again
                gc.disable()  # collected in the slack (housekeeping_gc)
            while not node.done and stop["signal"] is None:
                node.serve_samples(SERVICE_PERIOD_S)
                now = time.monotonic()
                if now >= next_service and not node.quiet(now):  # parameters, diagnostics, lockstep watchdog
                    serve_ready(executor)
                    if node.slack_kept:
                        node.housekeeping_gc(now)
                    next_service = now + SERVICE_PERIOD_S
        else:
            while not node.done and stop["signal"] is None:
                executor.spin_once(timeout_sec=0.05)
        if profiler is not None:
            profiler.disable()
            profiler.dump_stats(str(node.run_dir / f"profile-{node.node_key}.prof"))
        node.on_stop()
        code = node.exit_code
        node.finish(FAST_ACK_WAIT_S if stop["signal"] == signal.SIGTERM else ACK_WAIT_S)
    except (KeyboardInterrupt, ExternalShutdownException):
        code = 130
    except ValueError as exc:  # a bad parameter file: say which, and stop
        print(f"error: {exc}", file=sys.stderr)
        code = 2
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return code


def serve_ready(executor: SingleThreadedExecutor, most: int = 50) -> int:
    """Run what is ready in ``executor`` now (at most ``most`` callbacks), without waiting;
    returns how many ran. Everything off the sample path comes here (parameter services,
    diagnostics timers and subscriptions), several callbacks per call, so nothing backs up."""
    for ran in range(most):
        try:
            handler, _entity, _node = executor.wait_for_ready_callbacks(timeout_sec=0.0)
        except (TimeoutException, ShutdownException):
            return ran
        handler()
        if handler.exception() is not None:
            raise handler.exception()
    return most


def executor_kind() -> str:
    """GLUEPUMP_EXECUTOR: ``loop`` (default) or ``events``, ``single`` (for comparison)."""
    kind = os.environ.get("GLUEPUMP_EXECUTOR", "loop")
    if kind not in ("loop", "events", "single"):
        raise ValueError(f"GLUEPUMP_EXECUTOR must be loop, events or single, got {kind!r}")
    return kind


def make_executor():
    """``loop`` (default): each node serves its sample subscriptions and sample timer itself
    (``serve_samples``); a SingleThreadedExecutor, spun every SERVICE_PERIOD_S, serves the rest
    (parameter services, diagnostics). ``events``: rclpy's experimental EventsExecutor runs
    everything, driven by spin_once only (its spin() stalls in these wheels); ``single``: the
    SingleThreadedExecutor runs everything. bench/ measures the three."""
    if executor_kind() == "events":
        from rclpy.experimental import EventsExecutor

        return EventsExecutor()
    return SingleThreadedExecutor()


def wall_now_ns() -> int:
    return time.monotonic_ns()
