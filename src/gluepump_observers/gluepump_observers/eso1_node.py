"""ESO1 node (eq. 17): subscribes to state, publishes observers/eso1 = [x1h, x2h, xe1h].

lockstep: for each state sample k, publish the estimate for k, then take the measurement.
realtime: a wall-clock timer at the sample time does the same with the latest state, once
per state sample (a tick without a new sample has nothing new to tell).
"""

from __future__ import annotations

import numpy as np
from sensor_msgs.msg import JointState

from gluepump_common.messages import ESO1, STATE, missed_samples, state_from_msg
from gluepump_common.node_base import GluepumpNode, run_node
from gluepump_common.parameters import COMMON, merged
from gluepump_observers.eso import observers_from_config
from gluepump_observers.parameters import OBSERVERS
from gluepump_plant.parameters import PLANT


class Eso1Node(GluepumpNode):
    PATH_PRIORITY = 3
    PARAMETERS = merged(COMMON, PLANT, OBSERVERS)

    def __init__(self, params_file: str | None = None) -> None:
        super().__init__("eso1", params_file)
        self.eso, _ = observers_from_config(self.config)
        self.sample_publisher(JointState, ESO1)
        self.sample_subscription(JointState, STATE, self.on_state, convert=state_from_msg)
        self.latest: tuple[int, np.ndarray] | None = None
        self.last_used: int | None = None
        self.last_measured: np.ndarray | None = None
        self.held_steps = 0
        if self.mode == "realtime":
            self.create_sample_timer(self.eso.dt, self.tick, on_samples=self.tick)  # on arrival

    def on_state(self, item: tuple[int, np.ndarray]) -> None:
        self.latest = item
        if self.mode == "lockstep":
            self.tick()

    def tick(self) -> None:
        if self.latest is None or self.latest[0] == self.last_used:
            return
        stamp, measured = self.latest
        if self.last_used is not None:  # samples that never reached us: held last measurement
            missed = missed_samples(stamp - self.last_used, self.eso.dt)
            if missed:
                self.eso.update(self.last_measured, steps=missed)
                self.held_steps += missed
        self.last_used = stamp
        self.publish_values(ESO1, self.eso.observe(measured), stamp)
        self.await_next(stamp)
        self.eso.update(measured)
        self.last_measured = measured

    def report(self) -> dict:
        out = super().report()
        out["held_steps"] = self.held_steps  # realtime: observer steps on a held measurement
        return out


def main(args: list[str] | None = None) -> int:
    return run_node(Eso1Node, args)


if __name__ == "__main__":
    raise SystemExit(main())
