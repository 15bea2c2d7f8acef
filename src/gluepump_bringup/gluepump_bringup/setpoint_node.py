"""Setpoint node: publishes the scenario's desired flow yd(t) and its derivatives on setpoint.

lockstep: one setpoint per /clock tick, stamped with it. realtime: the plant's wall schedule
(gluepump_common.realtime): the first state sample gives the run's t0 (on the start grid, so
any of the first samples gives the same one), and from then on the setpoint for sample k is
published at t0 + k * dt, stamped with it, the very instant the plant takes sample k: both
stamp on one time base. After that first sample the node stops taking state, so the line's
busiest topic has one reader fewer. The parameter ``setpoint.value`` changes
the setpoint at run time through ``SetpointProfile.retarget`` (a shaped move the pump can
follow, and a new envelope segment carried with every setpoint after it; docs/rearm.md); a value
that is not a finite flow in [0, setpoint.max_flow], or one the pump cannot hold, is refused with
the reason and the old setpoint stays. Every change (scheduled or set) is logged and reported on
/diagnostics (``setpoint_changes``, ``last_change``: the segment, its rise and envelope, and why
the rise was lengthened if it was).

Ratio control (``setpoint.kind`` ``ratio``, or ``recipe`` with ratios; gluepump_bringup.ratio;
its envelope segments and shaped moves are reported as changes are, a move too fast for the pump
that is not shaped as ``not_shaped`` with the reason):
the node takes the belt scale's chip flow (``belt_scale/mass_flow``, through the input gate) and
publishes the glue reference it gives, and ``setpoint/demand`` (the glue demand at the blender,
the weighed chips arriving there and their recipe ratio: what the production metrics judge the
dosing by). lockstep: sample k of the scale's stream is sample k of the setpoint (no /clock
needed: the scale is on it). realtime: each sample of the wall schedule takes the newest reading
(held when one is late). ``setpoint.recipe.ratio`` and ``setpoint.recipe.solids`` are run-time
settable (for the chips weighed from then on); a value outside its range is refused with the
reason and the recipe stays; ``setpoint.value`` is refused (the chips set the flow). A reference
clipped at ``setpoint.max_flow`` is reported on /diagnostics (WARN, ``clipped``) while it lasts.
"""

from __future__ import annotations

import time

from diagnostic_msgs.msg import DiagnosticStatus
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import JointState

from gluepump_bringup.parameters import ALL
from gluepump_bringup.ratio import RATIO_KINDS, RatioSetpoint, check_recipe, ratio_setpoint_from_config
from gluepump_bringup.setpoint import setpoint_from_config
from gluepump_common.messages import (
    BELT_SCALE,
    CLOCK,
    DEMAND,
    SETPOINT,
    STATE,
    belt_scale_from_msg,
    clock_from_msg,
    sample_index,
    sample_stamp_ns,
    state_from_msg,
)
from gluepump_common.node_base import GluepumpNode, run_node
from gluepump_common.realtime import WallSchedule, run_start_ns
from gluepump_controller.interface import check_setpoint


class SetpointNode(GluepumpNode):
    PATH_PRIORITY = 1
    PARAMETERS = ALL

    def __init__(self, params_file: str | None = None) -> None:
        super().__init__("setpoint", params_file)
        if self.config["setpoint"]["kind"] in RATIO_KINDS:
            self.profile = ratio_setpoint_from_config(self.config)
        else:
            self.profile = setpoint_from_config(self.config)
        self.ratio = isinstance(self.profile, RatioSetpoint)
        self.dt = float(self.config["sample_time"])
        self.sample_publisher(JointState, SETPOINT)
        self.t0_ns: int | None = None
        self.k = 0
        self.last_emitted: int | None = None
        self.schedule = WallSchedule(self.dt)
        self.weighed = 0.0  # the newest chip reading (realtime holds it for a late one)
        if self.ratio:
            self.sample_publisher(JointState, DEMAND)
            self.sample_subscription(JointState, BELT_SCALE, self.on_scale, convert=belt_scale_from_msg)
            self.show_recipe()
        if self.mode == "lockstep" and self.ratio:
            pass  # the scale's samples are the clock
        elif self.mode == "lockstep":
            self.sample_subscription(ClockMsg, CLOCK, self.on_clock, convert=clock_from_msg)
        else:
            self.state_sub = self.sample_subscription(JointState, STATE, self.on_state, convert=state_from_msg)
            self.create_sample_timer(self.dt, self.tick, next_due=self.next_due)

    def next_due(self) -> float | None:
        if self.t0_ns is None:
            return None
        return self.schedule.due_time(0 if self.last_emitted is None else self.last_emitted + 1)

    def time_of(self, stamp_ns: int) -> float:
        return sample_index(stamp_ns - (self.t0_ns or 0), self.dt) * self.dt

    def emit(self, stamp_ns: int) -> None:
        if self.ratio:
            self.profile.take(self.weighed)
        seen = len(getattr(self.profile, "changes", ()))
        unshaped = len(getattr(self.profile, "changes_refused", ()))
        ref = self.profile.at(self.time_of(stamp_ns))
        if len(getattr(self.profile, "changes", ())) != seen:  # a scheduled change (or a ratio line's segment)
            self.report_change(self.profile.changes[-1])
        if len(getattr(self.profile, "changes_refused", ())) != unshaped:  # a move too fast, not shaped: said
            t, why = self.profile.changes_refused[-1]
            self.get_logger().warning(f"t = {t:.3f} s: {why}")
            self.diag_values["not_shaped"] = why
            self.diag_values["not_shaped_moves"] = str(len(self.profile.changes_refused))
        self.publish_values(SETPOINT, ref.values(), stamp_ns)
        if self.ratio:
            self.publish_values(DEMAND, self.profile.demand, stamp_ns)
            self.show_clip()

    def report_change(self, change) -> None:
        """Log a change of target and show it on /diagnostics."""
        self.get_logger().info(change.describe())
        self.diag_values["setpoint_changes"] = str(len(self.profile.changes))
        self.diag_values["last_change"] = change.describe()
        self.publish_diagnostics()

    def on_scale(self, item: tuple[int, float]) -> None:
        """A chip reading: lockstep, it is the sample to answer; realtime, the newest one."""
        stamp, self.weighed = item
        if self.mode == "lockstep":
            self.t0_ns = 0
            self.k = sample_index(stamp, self.dt)
            self.emit(stamp)

    def show_recipe(self) -> None:
        r = self.profile.recipe
        self.diag_values["recipe"] = f"ratio {r.ratio:g}, solids {r.solids:g}, density {r.density:g} kg/L"

    def show_clip(self) -> None:
        """While the reference is clipped at max_flow: WARN with the reason; cleared after."""
        if self.profile.too_fast:
            self.diag_values["too_fast"] = self.profile.too_fast
        self.diag_values["too_fast_samples"] = str(self.profile.too_fast_count)
        clipped = self.profile.clipped
        if clipped:
            self.diag_values["clipped"] = clipped
            self.diag_values["clipped_samples"] = str(self.profile.clip_count)
            self.set_status(DiagnosticStatus.WARN, "glue demand clipped at max_flow")
        elif self.diag_level == DiagnosticStatus.WARN:
            self.diag_values.pop("clipped", None)
            self.set_status(DiagnosticStatus.OK, "ready")
    def on_clock(self, item: tuple[int, None]) -> None:
        stamp = item[0]
        self.t0_ns = 0
        self.k = sample_index(stamp, self.dt)
        self.emit(stamp)

    def on_state(self, item: tuple[int, object]) -> None:
        if self.t0_ns is None:  # the run's t0, from any of its first samples
            self.t0_ns = run_start_ns(item[0], self.dt)
            self.schedule.follow(self.t0_ns)
            self.stop_taking(self.state_sub)

    def tick(self) -> None:
        if self.t0_ns is None:
            return
        k = self.schedule.due_index(time.monotonic())
        if k < 0:
            return
        first = 0 if self.last_emitted is None else self.last_emitted + 1
        if self.ratio:  # one chip sample per setpoint sample: those the node was late for hold the reading
            for _ in range(first, k):
                self.profile.take(self.weighed)
        self.k = k
        if self.k != self.last_emitted:
            self.last_emitted = self.k
            self.emit(self.t0_ns + sample_stamp_ns(self.k, self.dt))

    def validate_parameters(self, params: list[Parameter]) -> str | None:
        if self.ratio:  # check all first: a set of changes is taken whole or not at all
            for p in params:
                if p.name == "setpoint.value":
                    return ("setpoint.value: the glue flow follows the chips (setpoint.kind "
                            f"{self.config['setpoint']['kind']}); change setpoint.recipe.ratio or .solids")
                if p.name not in ("setpoint.recipe.ratio", "setpoint.recipe.solids"):
                    return f"{p.name}: cannot change at run time"
                check_recipe(p.name.rsplit(".", 1)[1], p.value)
            for p in params:
                value = self.profile.set_recipe(p.name.rsplit(".", 1)[1], p.value)
                self.get_logger().info(f"{p.name} changed to {value} at t = {self.k * self.dt:.3f} s "
                                       f"(for the chips weighed from now on)")
            self.show_recipe()
            return None
        for p in params:
            if p.name != "setpoint.value":
                return f"{p.name}: cannot change at run time"
            try:
                value = check_setpoint(p.value, self.profile.max_flow)
                self.report_change(self.profile.retarget(value, self.k * self.dt))
            except ValueError as exc:
                return str(exc)
        return None


def main(args: list[str] | None = None) -> int:
    return run_node(SetpointNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
