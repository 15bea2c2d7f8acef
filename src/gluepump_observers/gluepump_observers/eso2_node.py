"""ESO2 node (eq. 18): subscribes to state and inverter/frequency (the frequency the inverter
really applies, so a limit or a ramp does not show up as a matched disturbance), publishes
observers/eso2 = [x3h, xe2h].

lockstep: on state k publish the estimate for k; on the applied frequency for k take
(x[k], u[k]). Both come from the plant, but the estimate for a sample is published only once
every earlier sample's frequency is in.
realtime: a wall-clock timer at the sample time publishes and updates with the latest state
and command, once per state sample.
"""

from __future__ import annotations

import numpy as np
from sensor_msgs.msg import JointState

from gluepump_common.messages import (
    ESO2,
    FREQUENCY,
    STATE,
    frequency_from_msg,
    missed_samples,
    state_from_msg,
)
from gluepump_common.node_base import GluepumpNode, run_node
from gluepump_common.parameters import COMMON, merged
from gluepump_observers.eso import observers_from_config
from gluepump_observers.parameters import OBSERVERS
from gluepump_plant.parameters import PLANT


class Eso2Node(GluepumpNode):
    PATH_PRIORITY = 3
    PARAMETERS = merged(COMMON, PLANT, OBSERVERS)

    def __init__(self, params_file: str | None = None) -> None:
        super().__init__("eso2", params_file)
        _, self.eso = observers_from_config(self.config)
        self.sample_publisher(JointState, ESO2)
        self.sample_subscription(JointState, STATE, self.on_state, convert=state_from_msg)
        self.sample_subscription(JointState, FREQUENCY, self.on_frequency, convert=frequency_from_msg)
        self.states: dict[int, np.ndarray] = {}  # state samples whose applied frequency is not in yet
        self.unpublished: list[int] = []  # state samples whose estimate is not out yet
        self.latest: tuple[int, np.ndarray] | None = None
        self.latest_u = 0.0
        self.last_used: int | None = None
        self.last_measured: np.ndarray | None = None
        self.held_steps = 0
        if self.mode == "realtime":
            self.create_sample_timer(self.eso.dt, self.tick, on_samples=self.tick)  # on arrival

    def on_state(self, item: tuple[int, np.ndarray]) -> None:
        stamp, measured = item
        self.latest = (stamp, measured)
        if self.mode == "lockstep":
            self.states[stamp] = measured
            self.unpublished.append(stamp)
            self.publish_ready_estimates()

    def on_frequency(self, item: tuple[int, float]) -> None:
        stamp, u = item
        self.latest_u = u
        if self.mode == "lockstep":
            measured = self.states.pop(stamp, None)
            if measured is None:
                self.fail(f"applied frequency stamped {stamp} ns matches no state sample")
                return
            self.eso.update(measured, u)
            self.publish_ready_estimates()

    def publish_ready_estimates(self) -> None:
        while self.unpublished:
            stamp = self.unpublished[0]
            if any(earlier < stamp for earlier in self.states):
                return  # an earlier sample still waits for its applied frequency
            self.unpublished.pop(0)
            self.publish_values(ESO2, self.eso.observe(self.states[stamp]), stamp)

    def tick(self) -> None:
        if self.latest is None or self.latest[0] == self.last_used:
            return
        stamp, measured = self.latest
        if self.last_used is not None:  # samples that never reached us: held measurement and u
            missed = missed_samples(stamp - self.last_used, self.eso.dt)
            if missed:
                self.eso.update(self.last_measured, self.latest_u, steps=missed)
                self.held_steps += missed
        self.last_used = stamp
        self.publish_values(ESO2, self.eso.observe(measured), stamp)
        self.await_next(stamp)
        self.eso.update(measured, self.latest_u)
        self.last_measured = measured

    def report(self) -> dict:
        out = super().report()
        out["held_steps"] = self.held_steps  # realtime: observer steps on a held measurement
        return out


def main(args: list[str] | None = None) -> int:
    return run_node(Eso2Node, args)


if __name__ == "__main__":
    raise SystemExit(main())
