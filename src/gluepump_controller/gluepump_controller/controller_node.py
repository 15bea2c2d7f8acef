"""Controller node: subscribes to state, setpoint, observers/eso1 and observers/eso2;
publishes inverter/frequency_cmd and controller/status (the law's terms and a status code).

lockstep: for sample k it waits until it has all four inputs stamped t_k, then computes u[k]
and publishes it stamped t_k.
realtime: u is computed once per state sample, stamped with the state sample it used: as soon
as all four inputs of that sample are in (every node stamps on the plant's wall schedule), or,
if one is late, at the sample timer once the state is half a sample old, from the latest ones;
inputs older than ``stale_samples`` samples give the safe
command and status "stale" instead, and the law restarts (filters, observers' use) when
fresh data returns.

Every input is taken through the node base's input gate (only the line's publisher, names,
lengths, finite values, stamps on the line's time base); a setpoint that is not a flow in
[0, max_flow] is refused and the last good one kept. controller/status carries the setpoint
each command was computed with: the metrics' error is computed against it.
A setpoint of a new envelope segment (a setpoint change, docs/rearm.md) re-arms the law's
envelope (every law counts it); each re-arm is logged and shown on /diagnostics
(``envelope_rearms``, ``envelope_segment``, ``last_rearm``) and the status of every sample carries
the segment it was computed in; segment fields that cannot be an envelope are refused as a bad
setpoint ("range").
Gains (``gains.*``) can be changed at run time; a change the law refuses is returned with
its reason and the running law is untouched.
"""

from __future__ import annotations

import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState

from gluepump_common.messages import (
    COMMAND,
    ESO1,
    ESO2,
    SETPOINT,
    STATE,
    STATUS,
    MessageRefused,
    eso1_from_msg,
    eso2_from_msg,
    missed_samples,
    sample_index,
    setpoint_from_msg,
    state_from_msg,
    status_names,
)
from gluepump_common.node_base import GluepumpNode, run_node
from gluepump_common.parameters import COMMON, merged
from gluepump_common.realtime import run_start_ns
from gluepump_controller.envelope import segment_error
from gluepump_controller.interface import (
    STATUS_CODES,
    STATUS_STALE,
    STATUS_TERMS,
    ControlInput,
    ControlOutput,
    Reference,
    check_setpoint,
)
from gluepump_controller.parameters import CONTROLLER
from gluepump_controller.registry import controller_from_config
from gluepump_plant.parameters import PLANT

INPUTS = ("state", "setpoint", "eso1", "eso2")


class ControllerNode(GluepumpNode):
    PATH_PRIORITY = 2
    PARAMETERS = merged(COMMON, PLANT, CONTROLLER)

    def __init__(self, params_file: str | None = None) -> None:
        super().__init__("controller", params_file)
        self.law = controller_from_config(self.config)
        self.dt = self.law.dt
        self.max_flow = float(self.config.get("max_flow", 50.0))
        self.rinf = float(self.config["envelope"]["rinf"])  # a re-armed segment must lie above it
        self.stale_samples = int(self.config.get("stale_samples", 20))
        self.sample_publisher(JointState, COMMAND)
        self.sample_publisher(JointState, STATUS, names=status_names(STATUS_TERMS))
        self.sample_subscription(JointState, STATE, lambda item: self.on_input("state", item), convert=state_from_msg)
        self.sample_subscription(JointState, SETPOINT, self.on_setpoint, convert=setpoint_from_msg)
        self.sample_subscription(JointState, ESO1, lambda item: self.on_input("eso1", item), convert=eso1_from_msg)
        self.sample_subscription(JointState, ESO2, lambda item: self.on_input("eso2", item), convert=eso2_from_msg)
        self.pending: dict[int, dict[str, np.ndarray]] = {}
        self.latest: dict[str, tuple[int, np.ndarray, float]] = {}
        self.last_ref: np.ndarray | None = None
        self.last_ref_key: bytes | None = None  # its bytes: a repeated setpoint is not checked again
        self.t0_ns: int | None = None
        self.stale = False
        self.last_used: int | None = None
        self.status_counts: dict[str, int] = {}
        if self.mode == "realtime":
            self.create_sample_timer(self.dt, self.tick, on_samples=self.tick_if_complete)

    # ---- inputs -----------------------------------------------------------------------
    def on_setpoint(self, item: tuple[int, np.ndarray]) -> None:
        """A setpoint the input gate took (from the line's setpoint node, finite, on time).
        A flow outside [0, max_flow] is refused ("range") and the last good one used for this
        sample, so a lockstep sample is never left without its setpoint."""
        stamp, ref = item
        key = ref.tobytes()
        if key != self.last_ref_key:  # the same values as the last good setpoint pass the same checks
            try:
                check_setpoint(float(ref[0]), self.max_flow)
                bad = segment_error(*(float(v) for v in ref[4:9]), self.rinf)
                if bad:
                    raise ValueError(bad)
            except ValueError as exc:
                self.refuse(SETPOINT, MessageRefused("range", f"{exc}; keeping {self.last_ref}"))
                if self.last_ref is None:
                    return
                ref = self.last_ref
                key = ref.tobytes()
        self.last_ref, self.last_ref_key = ref, key
        self.on_input("setpoint", (stamp, ref))

    @property
    def refused_setpoints(self) -> int:
        return sum(n for (topic, _), n in self.refusals.items() if topic == SETPOINT)

    def refuse(self, topic: str, exc: MessageRefused) -> None:
        super().refuse(topic, exc)
        if topic == SETPOINT:
            self.diag_values["refused_setpoints"] = str(self.refused_setpoints)

    def on_input(self, kind: str, item: tuple[int, np.ndarray]) -> None:
        stamp, values = item
        if kind == "state" and self.t0_ns is None:
            # realtime: the run's t0 on the start grid, as the setpoint node finds it, so that a
            # segment's start (segment_t0, on the setpoint node's clock) means the same instant here
            self.t0_ns = run_start_ns(stamp, self.dt) if self.mode == "realtime" else stamp
        self.latest[kind] = (stamp, values, time.monotonic())
        if self.mode != "lockstep":
            return
        slot = self.pending.setdefault(stamp, {})
        slot[kind] = values
        if len(slot) == len(INPUTS):
            del self.pending[stamp]
            self.control(stamp, slot)

    # ---- the law ----------------------------------------------------------------------
    def control(self, stamp: int, inputs: dict[str, np.ndarray], steps: int = 1) -> None:
        t = sample_index(stamp - (self.t0_ns or 0), self.dt) * self.dt
        ref = Reference(*(float(v) for v in inputs["setpoint"]))
        rearms = self.law.rearms
        out = self.law.update(ControlInput(t, inputs["state"], ref, inputs["eso1"], inputs["eso2"], steps=steps))
        if self.law.rearms != rearms:
            self.report_rearm(t, ref)
        self.send(stamp, out, inputs["setpoint"])

    def report_rearm(self, t: float, ref: Reference) -> None:
        """A setpoint change re-armed the envelope: log it, show it on /diagnostics."""
        text = (f"envelope re-armed at t = {t:.3f} s: segment {ref.segment:g} from t = {ref.segment_t0:.3f} s, "
                f"rho0 {ref.segment_rho0:.4g}, nu {ref.segment_nu:.4g} 1/s, side {'-' if ref.segment_side < 0 else '+'}"
                f"; yd now {ref.yd:g} L/min")
        self.get_logger().info(text)
        self.diag_values["envelope_rearms"] = str(self.law.rearms)
        self.diag_values["envelope_segment"] = f"{ref.segment:g}"
        self.diag_values["last_rearm"] = text
        self.publish_diagnostics()

    def send(self, stamp: int, out: ControlOutput, ref: np.ndarray) -> None:
        """Publish the command and the status, which carries ``ref``, the setpoint used."""
        self.publish_values(COMMAND, (out.u,), stamp)
        self.await_next(stamp)
        code = STATUS_CODES.index(out.status)
        self.publish_values(STATUS, [*out.term_values(), float(code), *ref.tolist()], stamp)
        self.status_counts[out.status] = self.status_counts.get(out.status, 0) + 1
        if out.status not in ("ok", "saturated"):
            self.set_status(DiagnosticStatus.WARN, out.status)
        elif self.diag_message not in ("ready", "starting", "running"):
            self.set_status(DiagnosticStatus.OK, "running")

    def inputs_complete(self) -> bool:
        """All four inputs carry the newest state sample's stamp."""
        stamp = self.latest["state"][0]
        return all(self.latest[kind][0] == stamp for kind in INPUTS)

    def tick_if_complete(self) -> None:
        if len(self.latest) == len(INPUTS) and self.inputs_complete():
            self.tick()

    def tick(self) -> None:
        if len(self.latest) < len(INPUTS):
            return
        now = time.monotonic()
        if not self.inputs_complete() and now - self.latest["state"][2] < 0.5 * self.dt:
            return  # the estimates of this sample are on their way
        limit = self.stale_samples * self.dt
        oldest = max(now - received for _, _, received in self.latest.values())
        stamp = self.latest["state"][0]
        if oldest > limit:
            if not self.stale:
                self.get_logger().warning(f"inputs {oldest * 1e3:.1f} ms old: sending the safe command")
            self.stale = True
            self.send(stamp, ControlOutput(u=self.law.limits.safe_u, status=STATUS_STALE), self.latest["setpoint"][1])
            return
        if self.stale:  # fresh data again: restart the law so nothing jumps
            self.law.reset()
            self.stale = False
            self.last_used = None  # a restarted law does not step through the stale gap
            self.get_logger().info("inputs fresh again: law restarted")
        if stamp == self.last_used:
            return  # no new state sample since the last command
        # samples that never reached the controller: its filters advance through them
        steps = 1 if self.last_used is None else 1 + missed_samples(stamp - self.last_used, self.dt)
        self.last_used = stamp
        self.control(stamp, {k: v for k, (_, v, _) in self.latest.items()}, steps)

    # ---- run-time changes -------------------------------------------------------------
    def validate_parameters(self, params: list[Parameter]) -> str | None:
        gains = dict(self.config["gains"])
        for p in params:
            if not p.name.startswith("gains."):
                return f"{p.name}: cannot change at run time"
            gains[p.name.split(".", 1)[1]] = p.value
        if not hasattr(self.law, "set_gains"):
            return f"controller {self.config['controller']} does not take gain changes at run time"
        try:
            controller_from_config({**self.config, "gains": gains})  # the constructor validates
        except ValueError as exc:
            return str(exc)
        self.law.set_gains(**{k: v for k, v in gains.items() if isinstance(v, (float, str))})  # str: filter_scheme
        self.config["gains"] = gains
        self.get_logger().info(f"gains changed: {gains}")
        return None

    def report(self) -> dict:
        out = super().report()
        out["status_counts"] = self.status_counts
        out["envelope_rearms"] = self.law.rearms
        out["refused_setpoints"] = self.refused_setpoints  # (all inputs: "refused", by topic and reason)
        return out


def main(args: list[str] | None = None) -> int:
    return run_node(ControllerNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
