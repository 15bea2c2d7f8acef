"""Plant node: the simulated glue pump, inverter and flowmeter (gluepump_plant.line).

Publishes flow, state, inverter/frequency (the frequency the inverter model really applied)
and plant/truth, and in lockstep mode /clock; subscribes to inverter/frequency_cmd.

lockstep: waits until every node of the line reports ready on /diagnostics, then for each
sample k publishes /clock = t_k, flow and state stamped t_k, waits for the command stamped
t_k, applies it, publishes plant/truth for k, and moves on. If the command does not come
within ``lockstep_timeout`` wall seconds it stops with an error naming the sample.

realtime: the line advances on the wall clock (gluepump_common.realtime.WallSchedule): sample
k is taken at t0 + k * dt and stamped with it, t0 on the start grid. When sample k comes due
the plant applies the latest command to finish sample k - 1 and publishes sample k. A plant
that runs late (a loaded CPU, a stalled process) steps every sample it was late for, in
order, with the command it holds, and counts each one stepped a whole period or more after
its time as an overrun (report, /diagnostics); the clock is never slowed. The physics keeps
to time and its record stays complete (plant/truth and inverter/frequency carry every sample
index); flow and state are sent for the newest due sample only (``take_sample``). Reports the
period jitter, the sensor-to-command latency (from publishing state k to receiving the
command for k), commands missed, overruns and the clock drift. A command watchdog: when no
command has come for ``watchdog_timeout`` s, the inverter is driven to the safe command
(``actuator.safe_command``, through its ramp) until commands return. Publishing never waits
on a reader (keep-last writers; a SIGSTOPped reader cannot stall this loop:
test_realtime.py).
"""

from __future__ import annotations

import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import JointState

from gluepump_common.messages import (
    CLOCK,
    COMMAND,
    DIAGNOSTICS,
    FLOW,
    FREQUENCY,
    NODES,
    PRODUCTION_NODES,
    STATE,
    TRUTH,
    MessageRefused,
    command_from_msg,
    sample_index,
    sample_stamp_ns,
)
from gluepump_common.node_base import GluepumpNode, run_node
from gluepump_common.parameters import COMMON, merged
from gluepump_common.realtime import WallSchedule, clock_drift_s
from gluepump_plant.line import line_from_config
from gluepump_plant.parameters import PLANT

STARTUP_TIMEOUT_S = 60.0
STARTUP_COMMAND_GRACE_S = 1.0  # realtime: how long the first command may take once running


def percentiles(values: list[float]) -> dict[str, float | None]:
    if not values:
        return {"p50": None, "p99": None, "max": None}
    arr = np.asarray(values)
    return {"p50": float(np.percentile(arr, 50)), "p99": float(np.percentile(arr, 99)), "max": float(arr.max())}


class PlantNode(GluepumpNode):
    PATH_PRIORITY = 4
    LOOP_PRIORITY = 1
    PARAMETERS = merged(COMMON, PLANT)

    def __init__(self, params_file: str | None = None) -> None:
        super().__init__("plant", params_file)
        self.line = line_from_config(self.config)
        self.dt = self.line.dt
        self.samples = round(float(self.config["duration"]) / self.dt)
        self.timeout = float(self.config.get("lockstep_timeout", 10.0))
        self.sample_publisher(JointState, FLOW)
        self.sample_publisher(JointState, STATE)
        self.sample_publisher(JointState, TRUTH)
        self.sample_publisher(JointState, FREQUENCY)
        if self.mode == "lockstep":
            self.sample_publisher(ClockMsg, CLOCK)
        self.sample_subscription(JointState, COMMAND, self.on_command, convert=command_from_msg)
        self.create_subscription(
            DiagnosticArray, DIAGNOSTICS, self.on_diagnostics,
            QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE),
        )
        self.peers = {n for n in NODES if n != "plant"} | ({"recorder"} if self.record else set())
        if self.config.get("weighs_chips", False):  # a line with a belt scale: the scale takes /clock too
            self.peers |= set(PRODUCTION_NODES)
        self.ready_peers: set[str] = set()
        self.started = False
        self.start_wall = time.monotonic()
        self.t0_ns = 0
        self.last_progress = time.monotonic()
        # realtime: the command watchdog is the inverter's (gluepump_plant.inverter, rule 3)
        self.inverter = self.line.actuator
        act = self.config.get("actuator", {})
        self.inverter.set_watchdog(float(act.get("watchdog_timeout", 0.5)), float(act.get("safe_command", 0.0)),
                                   startup_grace=STARTUP_COMMAND_GRACE_S)
        self.pending_truth: tuple[list[float], int] | None = None  # plant/truth of the last sample applied
        self.pending_flow: tuple[list[float], int] | None = None  # flow of the newest sample, not yet sent
        self.sent_wall: dict[int, float] = {}
        self.latencies_ms: list[float] = []
        self.commands_missed = 0  # samples sent whose command never came (the newer one came first)
        self.tick_walls: list[float] = []
        self.schedule = WallSchedule(self.dt)
        self.first_sample_wall: float | None = None
        self.last_sample_wall = 0.0
        self.last_sample_k = 0
        if self.mode == "lockstep":
            self.create_timer(0.05, self.lockstep_watchdog, clock=self._wall)
        else:
            # one step before the clock starts: the first computes the plant's ZOH matrices
            # (scipy's expm, up to ~1 s on a loaded machine: hundreds of overruns at 1 kHz)
            self.line.advance(self.line.actuator.applied)
            self.line.reset()  # (the inverter's watchdog settings stay)
            self.create_sample_timer(self.dt, self.realtime_tick, next_due=self.next_due)

    # ---- shared -----------------------------------------------------------------------
    def on_diagnostics(self, msg: DiagnosticArray) -> None:
        prefix = self.get_namespace().rstrip("/") + "/"
        # two layers behind one belt scale: the scale is the lines' shared node, under their parent
        shared = self.shared_namespace.rstrip("/") + "/" if self.shared_namespace else None
        for status in msg.status:
            if status.message != "ready":
                continue
            if status.name.startswith(prefix):
                self.ready_peers.add(status.name[len(prefix):])
            elif shared and status.name.startswith(shared) and status.name[len(shared):] in PRODUCTION_NODES:
                self.ready_peers.add(status.name[len(shared):])

    def graph_ready(self) -> bool:
        if self.started:
            return True
        if time.monotonic() - self.start_wall > STARTUP_TIMEOUT_S:
            missing = sorted(self.peers - self.ready_peers)
            self.fail(f"the line did not come up within {STARTUP_TIMEOUT_S:.0f} s; not ready: {missing}")
            return False
        return self.peers <= self.ready_peers and self.ready()

    def stamp_ns(self, k: int) -> int:
        return self.t0_ns + sample_stamp_ns(k, self.dt)

    def next_due(self) -> float | None:
        """Realtime: when the next sample is due (None before the start: poll every period)."""
        return self.schedule.due_time(self.line.k + 1) if self.first_sample_wall is not None else (
            self.schedule.due_time(0) if self.started else None)

    def publish_sample(self) -> None:
        """Sample k: /clock (lockstep) and state first, what the next command waits for; then
        flow and the truth of sample k - 1, which only the recorder reads (``publish_off_path``:
        at once in lockstep, after the command in realtime; each publish costs the plant's loop
        ~50 us of CPU with its readers matched: bench/results.md section 6)."""
        sample = self.line.sample()
        stamp = self.stamp_ns(sample.k)
        if self.mode == "lockstep":
            self.publish_clock(stamp)
        measured = sample.measured.tolist()
        # the latency is counted from before the publish: with the readers at a higher priority
        # (PATH_PRIORITY) the publish returns only after they have run
        self.sent_wall[sample.k] = time.monotonic()
        self.publish_values(STATE, measured, stamp)
        self.last_progress = time.monotonic()
        self.pending_flow = (measured[:1], stamp)
        if self.mode == "lockstep":
            self.publish_off_path()

    def publish_off_path(self) -> None:
        """Flow and the truth of the sample before: only the recorder (and a user's echo)
        read them. Realtime: once the sample's command is in (or at the next sample), so
        that the plant's loop does no work between the state and the command, while the
        observers and the controller run (PATH_PRIORITY)."""
        if self.pending_flow is not None:
            values, stamp = self.pending_flow
            self.pending_flow = None
            self.publish_values(FLOW, values, stamp)
        self.publish_truth()

    def apply(self, u: float) -> None:
        """Advance the line with u and publish the frequency applied in the sample just
        finished (ESO2 waits for it); its truth follows the next sample's state
        (``publish_truth``)."""
        self.publish_off_path()  # what a sample whose command never came still holds
        sample = self.line.sample()
        applied = self.line.advance(u)
        stamp = self.stamp_ns(sample.k)
        self.publish_values(FREQUENCY, (applied,), stamp)
        self.pending_truth = ([*sample.true_state.tolist(), sample.xe1, sample.xe2, sample.d1, sample.d2, applied],
                              stamp)
        if self.line.k >= self.samples:
            self.publish_off_path()
            self.get_logger().info(f"run complete: {self.samples} samples")
            self.set_status(DiagnosticStatus.OK, "done")
            self.done = True

    def publish_truth(self) -> None:
        if self.pending_truth is not None:
            values, stamp = self.pending_truth
            self.pending_truth = None
            self.publish_values(TRUTH, values, stamp)

    def on_command(self, item: tuple[int, float]) -> None:
        """A command the input gate took (a malformed or foreign one never comes here: to the
        plant it is a missing command, and the watchdog decides)."""
        stamp, u = item
        k = sample_index(stamp - self.t0_ns, self.dt)
        if k in self.sent_wall:
            now = time.monotonic()
            self.latencies_ms.append((now - self.sent_wall.pop(k)) * 1e3)
            while self.sent_wall and next(iter(self.sent_wall)) < k:  # older ones: never answered
                del self.sent_wall[next(iter(self.sent_wall))]
                self.commands_missed += 1
        if self.mode == "realtime":
            # the watchdog hears the controller as of the sample it answered, not as of when the
            # plant took it: a command queued before a stall (of the controller, or of this loop)
            # and taken after it must not keep the inverter running through the stall
            self.inverter.command(u, max(self.inverter.command_time, min(time.monotonic(), self.schedule.due_time(k))))
            self.await_next(stamp)  # the next sample: its tick, then its command
            self.publish_off_path()
        else:
            if not self.done and k == self.line.k:
                self.apply(u)
                if not self.done:
                    self.publish_sample()

    def refuse(self, topic: str, exc: MessageRefused) -> None:
        super().refuse(topic, exc)
        if topic == COMMAND:
            self.diag_values["refused_commands"] = str(self.refused_commands)

    @property
    def refused_commands(self) -> int:
        return sum(n for (topic, _), n in self.refusals.items() if topic == COMMAND)

    # ---- lockstep ---------------------------------------------------------------------
    def lockstep_watchdog(self) -> None:
        if self.done:
            return
        if not self.started:
            if self.graph_ready():
                self.started = True
                self.set_status(DiagnosticStatus.OK, "running")
                self.get_logger().info(f"all nodes ready; running {self.samples} samples in lockstep")
                self.publish_sample()
            return
        waited = time.monotonic() - self.last_progress
        if waited > self.timeout:
            self.fail(f"no command for sample {self.line.k} (t = {self.line.t:.4f} s) within {self.timeout:g} s")

    # ---- realtime ---------------------------------------------------------------------
    def realtime_tick(self) -> None:
        """Take every sample whose time has come: sample k at t0 + k * dt on the wall clock."""
        if self.done:
            return
        now = time.monotonic()
        if not self.started:
            if not self.graph_ready():
                return
            self.started = True
            self.t0_ns = self.schedule.start()
            self.inverter.start_watchdog(self.schedule.due_time(0))
            self.set_status(DiagnosticStatus.OK, "running")
            self.get_logger().info(f"all nodes ready; running {self.samples} samples in realtime "
                                   f"(t0 = {self.t0_ns} ns, {self.schedule.due_time(0) - now:.3f} s from now)")
            return  # sample 0 is taken at its time
        due = self.schedule.due_index(now)
        if due < 0:
            return
        stepped = 0
        if self.first_sample_wall is None:  # sample 0
            self.first_sample_wall = now
            self.take_sample(now, publish=due == 0)
            stepped = 1
        while self.line.k < due:  # every sample that came due since, with the command held now
            self.apply(self.realtime_command(now))
            if self.done:
                return
            self.take_sample(now, publish=self.line.k == due)
            stepped += 1
        if stepped:
            self.tick_walls.append(now)

    def take_sample(self, now: float, publish: bool = True) -> None:
        """Sample k: flow and state go out for the newest due sample only; one the plant was a
        period or more late for is stepped (its truth and applied frequency are published by
        ``apply``) and counted as an overrun, but its measurement, which no node could have
        acted on in time, is not sent: a plant that fell behind catches up with half the
        messages, instead of a burst that starves its readers and the recorder further."""
        self.schedule.count_if_late(self.line.k, now)
        if publish:
            self.publish_sample()
            self.last_sample_wall, self.last_sample_k = now, self.line.k
        else:
            self.publish_truth()
        if self.schedule.overruns:
            self.diag_values["overruns"] = str(self.schedule.overruns)

    def realtime_command(self, now: float) -> float:
        """The latest command, or the safe one while the inverter's command watchdog is tripped."""
        was_tripped = self.inverter.tripped
        u = self.inverter.select(now)
        if u is None:
            return self.inverter.applied  # before the first command: hold the initial output
        if was_tripped and not self.inverter.tripped:
            self.set_status(DiagnosticStatus.OK, "running")
        elif self.inverter.tripped and not was_tripped:
            self.diag_values["watchdog_trips"] = str(self.inverter.trips)
            msg = (f"command watchdog: no command for {self.inverter.silent(now):.3f} s; "
                   f"driving the inverter to {self.inverter.safe_command:g}")
            self.get_logger().warning(msg)
            self.set_status(DiagnosticStatus.WARN, msg)
        return u

    def publish_diagnostics(self) -> None:
        """/diagnostics (and the bringup's progress line) with the sample reached and, in
        realtime, the commands missed so far (the newest sample's may still be on its way)."""
        if self.started:
            self.diag_values["sample"] = str(self.line.k)
            if self.mode == "realtime":
                self.diag_values["commands_missed"] = str(self.commands_missed + max(0, len(self.sent_wall) - 1)
                                                          + self.schedule.overruns)
        super().publish_diagnostics()

    def report(self) -> dict:
        out = super().report()
        out["samples"] = self.line.k
        out["refused_commands"] = self.refused_commands
        out["watchdog_trips"] = self.inverter.trips
        out["timing"] = {"sensor_to_command_latency_ms": percentiles(self.latencies_ms)}
        if self.mode == "realtime":
            periods = np.diff(self.tick_walls) * 1e3 if len(self.tick_walls) > 1 else np.array([])
            sample_times = [0.0, self.last_sample_k * self.dt] if self.first_sample_wall is not None else []
            walls = [self.first_sample_wall, self.last_sample_wall] if sample_times else []
            out["timing"].update(
                period_ms=percentiles(list(periods)),
                period_jitter_ms=percentiles(list(np.abs(periods - self.dt * 1e3))),
                # samples without a fresh command: sent and never answered, or stepped late
                # (overruns: their measurement was never sent)
                commands_missed=self.commands_missed + len(self.sent_wall) + self.schedule.overruns,
                overruns=self.schedule.overruns,
                clock_drift_s=clock_drift_s(sample_times, walls),
            )
        return out


def main(args: list[str] | None = None) -> int:
    return run_node(PlantNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
