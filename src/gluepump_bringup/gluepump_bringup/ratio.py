"""Ratio control: the glue flow the chips on the belt demand, shaped for the pump (ROS-free).

The setpoint node's ``ratio`` and ``recipe`` kinds (``setpoint.kind``), and the headless
simulator's, one class: ``RatioSetpoint``.

**The demand.** A chip reading w_k (kg/min dry wood, ``gluepump_plant.belt_scale``), weighed at
t_k, reaches the blender ``T`` = ``belt_scale.transport_delay`` s later and needs, there, the glue

    q_k = w_k r_k / (s_k rho)       L/min

r the recipe's ratio (resin solids per dry wood, a fraction), s the glue's solids content (a
fraction of the glue's mass), rho the glue's density (kg/L). The recipe in force when a chip
sample is weighed goes with it to the blender: a recipe change reaches the blender with the
first chips weighed after it, T later, and the glue can be shaped for it in advance like any
chip change. The glue pipe from the flowmeter to the blender is full and the glue
incompressible, so the glue the flowmeter measures reaches the blender at once; the glue demand
at the blender at time t is D(t) = q(t - T) (``Demand``: what the metrics judge the dosing by).

**The reference.** The controller's dead-time predictor makes the flow follow its reference
``lead`` = the pump's dead time later (y(t + L) ~ yd(t)), so the reference is the demand ``lead``
ahead, smoothed by a centred, symmetric kernel of width W = ``smoothing`` s over the preview the
belt gives::

    yd(t) = sum_j q_j g(t + lead - T - t_j) dt,     g(tau) = kappa(tau/W + 1/2) / W,
    kappa(s) = 140 s^3 (1 - s)^3 on [0, 1]          (integral 1; C2, kappa''' bounded)

and yd', yd'', yd''' the same sums over g', g'', g''' (exact derivatives of the smoothed
demand, not differences). It needs q up to t + lead - T + W/2, so ``lead + W/2 <= T``: the belt
must give the preview (refused otherwise). A step of the demand becomes the septic smoothstep
over W centred on the chips' arrival: the glue dosed early and the glue dosed late cancel
(the mass balance of a change is exact), the flowmeter's noise never enters, the scale's is
averaged over W, and the steepest slope is 2.1875 * step / W (``max_slope``; the pump's ramp
must allow it: ``Scenario`` warns when it does not). yd is clipped to [0, max_flow] (the
derivatives set to 0 where it is), the reason reported (``clipped``); a reference steeper than
the pump follows (``pump_rate``, the drive's ramp through the pump's gain) is reported
(``too_fast``): the controller then follows at the drive's ramp, late.

**The envelope's segments, and the moves the pump cannot follow** (with the scenario's
envelope and pump; docs/production.md section 2). The kernel's reference is computed ``back`` =
T - lead - W/2 s ahead (the newest window the readings give) and played back, so every move is
seen before the reference makes it. The loop follows its reference one ``lead`` (the pump's
dead time) late, its error then about yd(t - lead) - yd(t); a move whose error so predicted
passes ABSORB_SHARE of the current envelope (a chip step of more than ~4 %, the recipe change)
starts a segment (``Reference.segment*``, ``envelope.rearm_parameters`` for the move to the
demand's level over the kernel's width: the rule of docs/rearm.md), before the error grows. A
move of the level that the kernel would make steeper than ``pump_rate`` (the start, a
dropout's fall and restart: 0 <-> 10 L/min) is replaced by retarget's quintic to the level over
the least rise the pump follows (``PumpLimits.least_rise``), started as soon as it is seen,
retargeted from where it is while the level moves on past its target (every
MIDMOVE_RETARGET_S: a slow fill) and when it comes to rest elsewhere, then blended back into the kernel over
BLEND_S: a segment each, its reason in ``changes`` (the setpoint node logs it and shows it on
/diagnostics). A move that no rise makes followable keeps the kernel's reference, reported in
``changes_refused`` and as ``too_fast``, never silently.

**The recipe schedule** (``kind: recipe``): ``recipe.schedule.times`` with
``recipe.schedule.ratios`` (the ratio changes at those times, through the chip stream as
above), or with ``recipe.schedule.flows`` (a flow in L/min at those times, no belt scale: each
change a ``SetpointProfile.retarget`` over ``setpoint.rise`` s, lengthened to what the pump
can follow, and the controller's envelope re-arms on it: docs/rearm.md).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from gluepump_bringup.parameters import parameter_range
from gluepump_bringup.setpoint import RAMP_SHARE, PumpLimits, Quintic, Retarget, SetpointProfile, pump_from_config
from gluepump_controller.envelope import DEFAULT_REARM_GAIN, rearm_parameters
from gluepump_controller.interface import Reference, check_setpoint

RATIO_KINDS = ("ratio", "recipe")

#: a move of the reference starts an envelope segment when the loop's error over it, predicted
#: one dead time late, would pass this share of the current envelope (decision: the other half
#: is the feedback's, for the gain drift, the noise and the model's error; docs/production.md 2)
ABSORB_SHARE = 0.5
#: the demand's level to come: the mean of the last LEVEL_S s of weighed demand (decision: 50
#: readings, the scale's 1 % class averaged to 0.14 %), steady when it moved by at most
#: ABSORB_SHARE x rinf over the last LEVEL_S s
LEVEL_S = 5.0
#: a shaped move whose level is still moving on past its target (a fill slower than LEVEL_S) is
#: retargeted from where it is once it has run this long (decision: 10 s, two level windows:
#: the reference keeps moving with the chips instead of coming to rest on the level first seen)
MIDMOVE_RETARGET_S = 10.0
#: a derivative of the kernel's reference below this (L/min per s^n) is 0 to rounding: where a
#: reading enters the window its weight's derivatives vanish and the sums leave ~1e-18
DERIVATIVE_ZERO = 1e-12
#: a shaped move hands back to the kernel's reference over this many seconds (decision: a
#: quintic blend, as short as the pump's slow pole allows without a visible kink: 30 s)
BLEND_S = 30.0

#: what a recipe may be, with what it is (the ranges are the node parameters' and the schema's,
#: gluepump_common.parameters: decisions there, e.g. 2-20 % resin solids per dry wood, so that
#: 10 for 10 % is refused)
RECIPE_RANGES: dict[str, tuple[float, float, str]] = {
    name: (*parameter_range(f"setpoint.recipe.{name}"), what)  # type: ignore[misc]
    for name, what in (("ratio", "resin solids per dry wood, a fraction (0.10 = 10 %)"),
                       ("solids", "the glue's solids content, a fraction of its mass"),
                       ("density", "the glue's density, kg/L"))
}


def check_recipe(name: str, value: Any) -> float:
    """``value`` if it is a valid recipe ``name`` (ratio, solids, density), else ValueError
    naming the parameter, the range and why."""
    lo, hi, what = RECIPE_RANGES[name]
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"recipe.{name} must be a number ({what}), got {value!r}")
    if not math.isfinite(value):
        raise ValueError(f"recipe.{name} must be finite, got {value}")
    if not lo <= value <= hi:
        hint = f"; {value} looks like a percentage: {value / 100:g}" if name != "density" and value > 1 else ""
        raise ValueError(f"recipe.{name} {value} is outside [{lo}, {hi}] ({what}){hint}")
    return float(value)


def kernel(width: float, dt: float) -> np.ndarray:
    """The smoothing taps (4, N): g, g', g'', g''' at tau = -W/2 ... W/2 on the sample grid,
    g normalized to sum 1 over the taps (dt included), so a constant demand passes exactly."""
    n = round(width / dt)
    if n < 2 or n % 2 or abs(n * dt - width) > 1e-9 * max(1.0, width):
        raise ValueError(f"setpoint.recipe.smoothing: must be an even number (>= 2) of samples of {dt} s "
                         f"(a kernel centred on a sample), got {width}")
    s = np.arange(n + 1) / n  # tau/W + 1/2
    k0 = 140 * s**3 * (1 - s) ** 3
    k1 = 140 * (3 * s**2 * (1 - s) ** 3 - 3 * s**3 * (1 - s) ** 2)
    k2 = 140 * (6 * s * (1 - s) ** 3 - 18 * s**2 * (1 - s) ** 2 + 6 * s**3 * (1 - s))
    k3 = 140 * (6 * (1 - s) ** 3 - 54 * s * (1 - s) ** 2 + 54 * s**2 * (1 - s) - 6 * s**3)
    taps = np.vstack([k0 / k0.sum(), k1 * dt / width**2, k2 * dt / width**3, k3 * dt / width**4])
    taps[1:] -= taps[1:].mean(axis=1, keepdims=True)  # the derivatives of a constant: 0 exactly (the sum's rule error)
    # tap i weighs the sample at tau_i = t' - t_j; the window holds t_j oldest first (tau largest first)
    return taps[:, ::-1].copy()


@dataclass
class Recipe:
    ratio: float = 0.10
    solids: float = 0.60
    density: float = 1.25

    def __post_init__(self) -> None:
        for name in RECIPE_RANGES:
            setattr(self, name, check_recipe(name, getattr(self, name)))

    def glue(self, chips: float) -> float:
        """The glue flow (L/min) that ``chips`` kg/min of dry wood need."""
        return chips * self.ratio / (self.solids * self.density)


class RatioSetpoint:
    """Glue flow reference from the chip readings (module docstring). ``take(w)`` once per
    sample (sample k = the k-th call), before ``at(t_k)``; ``demand`` is the glue demand at
    the blender for the same sample. ``set_recipe`` changes the recipe for the chips weighed
    from now on; a refused value raises and leaves the recipe as it was."""

    def __init__(self, recipe: Recipe, dt: float, transport_delay: float, lead: float, smoothing: float,
                 max_flow: float, schedule: tuple[tuple[float, ...], tuple[float, ...]] = ((), ()),
                 pump_rate: float | None = None, share: float = 1.0, pump: PumpLimits | None = None,
                 envelope: dict[str, float] | None = None) -> None:
        self.recipe = recipe
        if not (math.isfinite(share) and 0.0 < share <= 1.0):
            raise ValueError(f"setpoint.recipe.share: must be a fraction in (0, 1] of the weighed chips, got {share}")
        #: the layer's share of the chips weighed (two layers behind one scale: the splitter's
        #: setting, a recipe number); 1.0 for a line that gets all of them (exact: w * 1.0 == w)
        self.share = float(share)
        #: the fastest flow slope the pump follows (L/min/s; Scenario.pump_rate): a reference
        #: steeper than that is reported (``too_fast``), the controller then runs at the drive's ramp
        self.pump_rate = pump_rate
        self.too_fast: str | None = None
        self.too_fast_count = 0
        self.dt = dt
        self.max_flow = max_flow
        self.taps = kernel(smoothing, dt)
        self.width = smoothing
        self.delay = round(transport_delay / dt)
        self.lead = round(lead / dt)
        if abs(self.lead * dt - lead) > 1e-9 * max(1.0, lead) or lead < 0:
            raise ValueError(f"setpoint.recipe.lead: must be a whole number (>= 0) of samples of {dt} s, got {lead}")
        half = (self.taps.shape[1] - 1) // 2
        # yd(t_k) weighs q_j for t_j in t_k + lead - T -/+ W/2: the newest needed is k - back
        self.back = self.delay - self.lead - half
        if self.back < 0:
            raise ValueError(
                f"belt_scale.transport_delay {transport_delay:g} s is shorter than setpoint.recipe.lead + "
                f"smoothing/2 = {lead + smoothing / 2:g} s: the glue cannot be shaped to arrive with the chips")
        self.times, self.ratios = schedule
        for r in self.ratios:
            check_recipe("ratio", r)
        self._next_change = 0
        # history of q (L/min), w and r: a ring of the belt's length plus half the kernel's,
        # written twice so that its last `size` entries are one contiguous view
        self.size = self.delay + 1 + half
        self._q = np.zeros(2 * self.size)
        self._w = np.zeros(2 * self.size)
        self._r = np.full(2 * self.size, recipe.ratio)
        self.k = -1
        self.clipped: str | None = None
        self.clip_count = 0
        self.demand = (0.0, 0.0, recipe.ratio)  # (glue L/min, chips kg/min, ratio) at the blender
        # the kernel's reference, computed ``back`` samples ahead (the newest window the readings
        # give) and played back: yd(t_k) is the same dot product on the same window as ever, and
        # the moves to come are seen that long in advance (the segments' and the shaping's rule)
        self._ahead_size = self.back + self.lead + 2
        self._ahead = np.zeros((self._ahead_size, 4))
        self._level_n = max(1, round(LEVEL_S / dt))
        #: the pump a shaped move must be followable by, and the envelope a segment re-arms
        #: (both None: no segment and no shaping, the kernel's reference as it is)
        self.pump = pump
        self.envelope = envelope
        self.segment = 0
        self._segment = (0.0, 0.0, 0.0, 0.0)  # t0, rho0, nu, side of the current segment (0: the scenario's)
        self.changes: list[Retarget] = []
        self._move: Quintic | None = None  # a shaped move (retarget's rule) in place of the kernel's
        self._blend: tuple[float, float] | None = None  # (start, from value): handing back to the kernel
        self._pending: str | None = None  # a move too fast for the pump that could not be shaped: why
        self._retry_t0: float | None = None  # the move whose retarget failed mid-move (retried at its end)
        #: (t, why) of each move too fast for the pump that is not shaped (a fall, which the pump
        #: coasts, or a rise no rise up to an hour fits): the kernel's reference kept, reported
        self.changes_refused: list[tuple[float, str]] = []
        self.shaped_count = 0  # samples of the reference taken from a shaped move

    @property
    def max_slope(self) -> float:
        """The steepest yd' a unit step of the demand gives, per L/min of step (1/s)."""
        return 2.1875 / self.width

    def set_recipe(self, name: str, value: Any) -> float:
        """Change ratio, solids or density for the chips weighed from the next sample on."""
        if name not in RECIPE_RANGES:
            raise ValueError(f"recipe.{name}: no such recipe parameter (known: {', '.join(RECIPE_RANGES)})")
        value = check_recipe(name, value)
        setattr(self.recipe, name, value)
        return value

    def take(self, weighed: float) -> None:
        """The chip reading of the next sample (kg/min dry wood, all the scale weighed: the
        layer's ``share`` of it is this line's)."""
        if not (math.isfinite(weighed) and weighed >= 0):
            raise ValueError(f"chip flow must be a finite flow >= 0 kg/min, got {weighed}")
        weighed = weighed * self.share
        self.k += 1
        t = self.k * self.dt
        while self._next_change < len(self.times) and self.times[self._next_change] <= t + 1e-9 * self.dt:
            self.recipe.ratio = self.ratios[self._next_change]
            self._next_change += 1
        i = self.k % self.size
        q = self.recipe.glue(weighed)
        for j in (i, i + self.size):
            self._q[j], self._w[j], self._r[j] = q, weighed, self.recipe.ratio
        # what reaches the blender now was weighed T ago (before the first reading: an empty belt)
        old = (self.k - self.delay) % self.size
        if self.k >= self.delay:
            self.demand = (float(self._q[old]), float(self._w[old]), float(self._r[old]))
        else:
            self.demand = (0.0, 0.0, float(self._r[old]))
        # the kernel's reference of sample k + back: its window ends at the reading just taken
        self._ahead[(self.k + self.back) % self._ahead_size] = self.taps.dot(self._window())

    def _ring(self) -> np.ndarray:
        """q of the last ``size`` samples, oldest first (before the first sample: 0)."""
        start = (self.k + 1) % self.size  # the oldest of the ring
        return self._q[start:start + self.size]  # oldest ... newest (sample k)

    def _window(self) -> np.ndarray:
        """q of the samples the kernel weighs for sample k + back: the newest ones, oldest first."""
        return self._ring()[self.size - self.taps.shape[1]:]

    def kernel_at(self, k: int) -> tuple[float, float, float, float]:
        """The kernel's yd..yd''' of sample k (k - back <= self.k: its window has been read; an
        index before the run's start is the empty belt's 0)."""
        if k < self.back:
            return 0.0, 0.0, 0.0, 0.0
        return tuple(float(v) for v in self._ahead[k % self._ahead_size])  # type: ignore[return-value]

    def level(self, back: int = 0) -> float:
        """The demand's level to come: the mean glue demand (L/min) of the LEVEL_S s weighed up
        to ``back`` samples ago (not yet at the blender: what the reference will move to)."""
        ring = self._ring()
        end = self.size - back
        return float(np.mean(ring[max(0, end - self._level_n):end]))

    def rho(self, t: float) -> float:
        """The current segment's envelope half-width at t."""
        env = self.envelope
        assert env is not None
        t0, rho0, nu, _ = self._segment
        if self.segment == 0:
            t0, rho0, nu = 0.0, float(env["rho0"]), float(env["nu"])
        return (rho0 - env["rinf"]) * math.exp(-nu * (t - t0)) + env["rinf"]

    def _start_segment(self, t: float, p0: float, target: float, rise_asked: float, rise: float,
                       reason: str) -> Retarget:
        """A new envelope segment at t for a move of the reference from p0 to ``target`` over
        ``rise`` s (envelope.rearm_parameters: the rule of docs/rearm.md)."""
        env = self.envelope
        assert env is not None
        rho0, nu = rearm_parameters(env["rinf"], env["nu"], target - p0, rise, self.rho(t) - env["rinf"],
                                    env.get("rearm_gain", DEFAULT_REARM_GAIN))
        side = -1 if target > p0 else 1  # e = yd(t_c) - target, as retarget's
        self.segment += 1
        self._segment = (float(t), rho0, nu, float(side))
        change = Retarget(float(target), float(t), self.segment, float(rise_asked), float(rise), rho0, nu, side, reason)
        self.changes.append(change)
        return change

    def _shape(self, t: float, now: tuple[float, float, float, float], target: float, why: str) -> bool:
        """Replace the kernel's move by one the pump follows: retarget's quintic from the reference
        as it is (``now``) to ``target`` over the least rise (PumpLimits.least_rise), a segment of
        its own. False (nothing changed) when no rise up to an hour will do."""
        assert self.pump is not None
        p0, v0, a0, _ = now
        rise = self.pump.least_rise(p0, v0, a0, target)
        if rise is None or self.pump.refusal(target):
            return False
        self._move, self._blend = Quintic(float(t), rise, p0, v0, a0, target), None
        self._start_segment(t, p0, target, self.width, rise, (
            f"shaped: {why}; the move {p0:.3f} -> {target:.3f} L/min over {rise:g} s, the least over which the "
            f"pump follows it (model inverse within {RAMP_SHARE:g} x the inverter's ramp {self.pump.ramp_rate:g}/s)"))
        return True

    def _output(self, k: int, t: float) -> tuple[float, float, float, float]:
        """The reference of sample k: the kernel's, or a shaped move's (held at its target when
        it ends away from the kernel's), or the blend from it back into the kernel's."""
        kern = self.kernel_at(k)
        if self._move is not None:
            move = self._move
            if t < move.t0 + move.rise:
                return move.at(t)
            if abs(kern[0] - move.p1) > ABSORB_SHARE * self._rinf or self.kernel_too_fast(k) is not None:
                return move.p1, 0.0, 0.0, 0.0  # at rest on its target until the next shaped move (_events)
            self._move, self._blend = None, (t, move.p1)  # done: hand back to the kernel
        if self._blend is not None:
            t0, p1 = self._blend
            if t >= t0 + BLEND_S:
                self._blend = None
                return kern
            b = Quintic(t0, BLEND_S, 0.0, 0.0, 0.0, 1.0).derivatives((t - t0) / BLEND_S)
            off = kern[0] - p1
            return (p1 + b[0] * off, b[1] * off + b[0] * kern[1],
                    b[2] * off + 2 * b[1] * kern[1] + b[0] * kern[2],
                    b[3] * off + 3 * b[2] * kern[1] + 3 * b[1] * kern[2] + b[0] * kern[3])
        return kern

    @property
    def _rinf(self) -> float:
        return float(self.envelope["rinf"]) if self.envelope is not None else 0.0

    def kernel_too_fast(self, j: int) -> str | None:
        """Why the pump cannot follow the kernel's reference at sample j (None if it can): its
        model-inverse command u_ff = (yd''' - f1 yd - f2 yd' - f3 yd'')/k outside the inverter's
        range, or moving faster than RAMP_SHARE of its ramp (its slope over one sample): the
        rule retarget's rise obeys (setpoint.PumpLimits)."""
        pump = self.pump
        if pump is None or j < 1:
            return None
        f1, f2, f3 = pump.f

        def u_ff(i: int) -> float:
            yd, d1, d2, d3 = self.kernel_at(i)
            return (d3 - f1 * yd - f2 * d1 - f3 * d2) / pump.k

        u, slope = u_ff(j), (u_ff(j) - u_ff(j - 1)) / self.dt
        if not pump.u_min - 1e-9 <= u <= pump.u_max + 1e-9:  # (the kernel: no tolerance)
            return f"its model-inverse command {u:.2f} leaves the inverter's [{pump.u_min:g}, {pump.u_max:g}]"
        if abs(slope) > RAMP_SHARE * pump.ramp_rate:
            return (f"its model-inverse command moves at {slope:+.3f}/s, more than {RAMP_SHARE:g} x the inverter's "
                    f"ramp {pump.ramp_rate:g}/s")
        return None

    def _events(self, k: int, t: float, now: tuple[float, float, float, float]) -> None:
        """The segments' rule (docs/production.md section 2), on the kernel's reference ``back``
        samples ahead (j = k + back) and the demand's level to come (``level``: weighed, not yet
        in the reference).

        - too fast: where the pump cannot follow the kernel's reference at j (``kernel_too_fast``:
          the start, a bunker dropout's fall and restart), a shaped move (``_shape``) to the
          level replaces it, started as soon as it is seen, ``back`` s before the reference
          would move; a level that comes to rest ABSORB_SHARE x rinf away from the move's target
          retargets it, and so does, every MIDMOVE_RETARGET_S, one that still moves on past it (a
          segment each); a move that ends away from the kernel's reference holds its target until then;
        - a move the envelope cannot absorb: the loop follows its reference one ``lead`` (the
          pump's dead time) late, so its error at j is about yd(j - lead) - yd(j); when that passes
          ABSORB_SHARE of the current envelope at t_j, a segment starts now for the move to the
          level (rearm_parameters, rise the kernel's width): a chip step, a recipe change.
        """
        j = k + self.back
        ahead = self.kernel_at(j)
        level = self.level()
        tol = ABSORB_SHARE * self._rinf
        steady = abs(level - self.level(self._level_n)) <= tol
        if self.pump is not None:
            move = self._move
            if move is not None:
                ended = t >= move.t0 + move.rise
                # the level at rest elsewhere, or still moving on past the target (a slow fill): retarget
                # from the reference as it is; one that no rise makes followable waits for the move's end
                moving_on = (not steady and (level - move.p1) * (move.p1 - move.p0) > 0
                             and t - move.t0 >= MIDMOVE_RETARGET_S)
                if (steady or moving_on) and abs(level - move.p1) > tol and (ended or self._retry_t0 != move.t0):
                    if not self._shape(t, now, level, f"the demand's level moved on to {level:.3f} L/min"):
                        self._retry_t0 = move.t0
                return
            why = self.kernel_too_fast(j)
            if why is not None:
                if self._pending is None:  # once per move
                    why = f"the pump cannot follow the chips' demand at t = {j * self.dt:.1f} s: {why}"
                    # the move's way: the demand's level to come against the reference now; for a move
                    # smaller than tol, the first of yd', yd'', yd''' that is not 0 to rounding (where the
                    # newest reading enters the kernel's window, yd' and yd'' are still 0: yd' ~ -1e-18)
                    gap = level - now[0]
                    rising = gap > 0 if abs(gap) > tol else next(
                        (d > 0 for d in ahead[1:] if abs(d) > DERIVATIVE_ZERO), False)
                    if rising and self._shape(t, now, level, why):
                        return
                    # a fall is not shaped: the pump's fastest fall is its coast at 0 Hz, and a reference
                    # slower than the kernel's would only dose glue onto fewer chips; nor a rise no rise fits
                    self._pending = why
                    self.changes_refused.append((float(t), why + ("" if rising else " (a fall: the kernel's "
                                                                  "reference kept, the pump coasts)")))
            else:
                self._pending = None
        if self._move is not None:
            return
        predicted = self.kernel_at(j - self.lead)[0] - ahead[0]
        if abs(predicted) > ABSORB_SHARE * self.rho(j * self.dt):
            self._start_segment(t, now[0], level, self.width, self.width, (
                f"the chips' demand moves to {level:.3f} L/min: the loop's error one dead time late would be "
                f"{abs(predicted):.3f} L/min at t = {j * self.dt:.1f} s, more than {ABSORB_SHARE:g} of the envelope"))

    def at(self, t: float) -> Reference:
        """yd and its derivatives for the sample last taken (``t`` is its time), with the envelope
        segment (a new one at each move the envelope cannot absorb: ``_events``)."""
        if self.k < 0:
            raise RuntimeError("ratio setpoint: at() before the first chip reading")
        now = self._output(self.k, t)
        if self.envelope is not None:
            self._events(self.k, t, now)
            now = self._output(self.k, t)  # a move started at t starts from now: the same values
        if self._move is not None or self._blend is not None:
            self.shaped_count += 1
        yd, d1, d2, d3 = now
        seg = (float(self.segment), *self._segment)
        if yd > self.max_flow:
            self.clipped = f"glue demand {yd:.3f} L/min above the line's max_flow {self.max_flow:g} L/min"
            self.clip_count += 1
            return Reference(self.max_flow, 0.0, 0.0, 0.0, *seg)
        if yd < 0.0:  # only rounding: the kernel and the readings are >= 0
            return Reference(0.0, 0.0, 0.0, 0.0, *seg)
        self.clipped = None
        if self.pump_rate is not None and abs(d1) > self.pump_rate:
            self.too_fast = (f"the glue demand moves at {d1:+.3f} L/min/s, faster than the pump follows "
                             f"({self.pump_rate:.3f} L/min/s: the drive's ramp)")
            self.too_fast_count += 1
        else:
            self.too_fast = None
        return Reference(yd, d1, d2, d3, *seg)


class FlowSchedule(SetpointProfile):
    """``kind: recipe`` with ``flows``: the flows played at their times, each through
    ``retarget`` (a smooth step of ``rise`` s from the current reference)."""

    def __init__(self, times: tuple[float, ...], flows: tuple[float, ...], rise: float, max_flow: float,
                 initial: float = 0.0, pump: PumpLimits | None = None,
                 envelope: dict[str, float] | None = None) -> None:
        super().__init__(kind="constant", value=initial, max_flow=max_flow, rise=rise, pump=pump, envelope=envelope)
        for f in flows:
            check_setpoint(f, max_flow, name="setpoint.recipe.schedule.flows")
        self.times, self.flows = times, flows
        self._next_change = 0

    def at(self, t: float) -> Reference:
        while self._next_change < len(self.times) and self.times[self._next_change] <= t + 1e-9:
            i = self._next_change
            self._next_change += 1  # before retarget, which reads the reference through at()
            self.retarget(self.flows[i], self.times[i], self.rise)
        return super().at(t)


def _schedule(cfg: dict[str, Any]) -> tuple[tuple[float, ...], dict[str, tuple[float, ...]]]:
    sched = (cfg.get("recipe", {}) or {}).get("schedule", {}) or {}
    times = tuple(float(v) for v in sched.get("times", ()))
    lists = {k: tuple(float(v) for v in sched[k]) for k in ("ratios", "flows") if k in sched}
    if len(lists) != 1:
        raise ValueError("setpoint.recipe.schedule: give exactly one of ratios or flows, with times")
    (name, values), = lists.items()
    if len(values) != len(times):
        raise ValueError(f"setpoint.recipe.schedule: {len(times)} times for {len(values)} {name}")
    if any(b < a for a, b in itertools.pairwise(times)):
        raise ValueError(f"setpoint.recipe.schedule.times: must not decrease, got {list(times)}")
    return times, lists


def ratio_setpoint_from_config(cfg: dict[str, Any]) -> RatioSetpoint | FlowSchedule:
    """The ``ratio``/``recipe`` setpoint of a node config: ``sample_time``, ``setpoint`` (the
    scenario's section) and ``belt`` (``transport_delay``, from the scenario's belt_scale)."""
    sp = cfg["setpoint"]
    dt = float(cfg["sample_time"])
    max_flow = float(sp.get("max_flow", 50.0))
    rc = sp.get("recipe", {}) or {}
    times: tuple[float, ...] = ()
    lists: dict[str, tuple[float, ...]] = {}
    if sp["kind"] == "recipe":
        times, lists = _schedule(sp)
        if "flows" in lists:
            env = cfg.get("envelope")
            return FlowSchedule(times, lists["flows"], float(sp.get("rise", 30.0)), max_flow,
                                float(sp.get("initial", 0.0)), pump_from_config(cfg),
                                None if env is None else {k: float(v) for k, v in env.items()})
    if "belt" not in cfg:
        raise ValueError(f"setpoint.kind {sp['kind']}: the scenario needs a belt_scale section (the chip flow)")
    recipe = Recipe(**{k: rc[k] for k in RECIPE_RANGES if k in rc})
    rate = cfg.get("pump_rate")
    env = cfg.get("envelope")
    return RatioSetpoint(recipe, dt, float(cfg["belt"]["transport_delay"]), float(rc.get("lead", 0.0)),
                         float(rc.get("smoothing", 60.0)), max_flow, (times, lists.get("ratios", ())),
                         None if rate is None else float(rate), float(rc.get("share", 1.0)),
                         pump_from_config(cfg), None if env is None else {k: float(v) for k, v in env.items()})
