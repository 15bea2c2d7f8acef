"""What every controller takes and gives, so that the node and the simulator treat them alike."""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections import deque
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from gluepump_plant.model import mv3, rows, zoh_matrices  # the one ZOH discretization

#: Terms published on controller/status, in this order. A term a controller does not have is 0.
STATUS_TERMS = ("eps", "rho", "p", "q", "z1", "z2", "z3", "alpha2", "alpha2d", "alpha2d_dot", "s")

#: Status words a controller can report (controller/status and /diagnostics).
STATUS_OK = "ok"
STATUS_ENVELOPE = "envelope_violation"  # |eps| reached the guard: bounded fallback law active
STATUS_SATURATED = "saturated"  # command clipped at its limit
STATUS_NONFINITE = "nonfinite"  # the law produced NaN/inf: safe command sent instead
STATUS_STALE = "stale"  # inputs older than allowed: safe command sent instead
#: status words in code order (the number published as ``status_code``)
STATUS_CODES = (STATUS_OK, STATUS_SATURATED, STATUS_ENVELOPE, STATUS_NONFINITE, STATUS_STALE)
CODE_OK, CODE_SATURATED, CODE_ENVELOPE, CODE_NONFINITE = 0, 1, 2, 3  # their codes (indices)


# ---- the command path as scalar functions (one implementation: the classes below call them,
# gluepump_bringup.fastloop compiles them; see gluepump_plant.model for the rules they keep)
def limit_command(u, code, previous, shaping, span, u_min, u_max, safe_u, ramp_rate):
    """``CommandLimits.apply`` on status codes: (command, code)."""
    if not math.isfinite(u):
        return safe_u, CODE_NONFINITE
    limited = code if code != CODE_OK else CODE_SATURATED
    if shaping and not math.isinf(ramp_rate):
        step = ramp_rate * span
        shaped = previous + min(max(u - previous, -step), step)
        if shaped != u:
            u, code = shaped, limited
    if u > u_max:
        return u_max, limited
    if u < u_min:
        return u_min, limited
    return u, code


def integral_step(value, ki, band, e, raw, sent, span):
    """``SeparatedIntegral.update``: the integral after this sample."""
    pushing_out = (raw > sent and e < 0) or (raw < sent and e > 0)
    if ki != 0.0 and math.isfinite(raw) and abs(e) <= band and not pushing_out:
        return value + e * span
    return value


def predict_state(power, s0, s1, s2, x0, x1, x2):
    """``StatePredictor.predict``: Ad^d x + S, S the commands in flight (``shift_commands``)."""
    a0, a1, a2 = mv3(power, x0, x1, x2)
    return a0 + s0, a1 + s1, a2 + s2


def shift_commands(ad, s0, s1, s2, b0, b1, b2, c0, c1, c2, u_new, u_old):
    """S <- Ad S + Bd u_new - Ad^d Bd u_old: the sum over the commands in flight after one more
    sample (``u_old`` the one that leaves the dead time); b = Bd, c = Ad^d Bd."""
    a0, a1, a2 = mv3(ad, s0, s1, s2)
    return a0 + b0 * u_new - c0 * u_old, a1 + b1 * u_new - c1 * u_old, a2 + b2 * u_new - c2 * u_old


class Reference(NamedTuple):
    """Desired flow yd (L/min) and its first three time derivatives, and the envelope segment
    they belong to (the fields of the setpoint topic, ``SETPOINT_NAMES``, in order).

    ``segment`` counts the setpoint changes (0: the run's start, the scenario's envelope with
    its side from e(0)); segment j >= 1 restarts the envelope at ``segment_t0`` with
    ``segment_rho0``, ``segment_nu`` and the side ``segment_side`` (-1: e < 0, the negative
    branch of eq. 13; +1 the positive). Every sample of a segment carries all of it, so a
    controller that missed the sample of the change re-arms exactly as if it had not.

    Immutable; a named tuple (not a frozen dataclass) because the setpoint makes one every
    sample and the compiled loop takes them all before it starts (a tenth of the cost)."""

    yd: float
    yd_dot: float = 0.0
    yd_ddot: float = 0.0
    yd_dddot: float = 0.0
    segment: float = 0.0
    segment_t0: float = 0.0
    segment_rho0: float = 0.0
    segment_nu: float = 0.0
    segment_side: float = 0.0

    def values(self) -> tuple[float, ...]:
        """The fields in message order (a plain tuple)."""
        return tuple(self)


@dataclass(frozen=True)
class ControlInput:
    """Everything a controller may use at one sample."""

    t: float
    measured: np.ndarray  # [x1, x2, x3]
    ref: Reference
    eso1: np.ndarray  # [x1h, x2h, xe1h]
    eso2: np.ndarray  # [x3h, xe2h]
    #: samples since the law's last update (realtime: > 1 when samples never reached the
    #: controller); filters and integrators advance that many samples on these held inputs
    steps: int = 1


@dataclass
class ControlOutput:
    u: float
    status: str = STATUS_OK
    terms: dict[str, float] = field(default_factory=dict)

    def term_values(self) -> list[float]:
        """The STATUS_TERMS in order, every one finite."""
        return [finite_or_zero(self.terms.get(name, 0.0)) for name in STATUS_TERMS]


def inputs_finite(inp: ControlInput) -> bool:
    """Whether every input is finite. Fast path: a finite sum means no NaN or inf (both
    propagate); only an overflowing sum of finite values needs the element-wise check."""
    r = inp.ref
    # Python float sums: inf - inf gives nan without numpy's RuntimeWarning
    total = sum(inp.measured.tolist()) + sum(inp.eso1.tolist()) + sum(inp.eso2.tolist())
    total += inp.t + r.yd + r.yd_dot + r.yd_ddot + r.yd_dddot
    if math.isfinite(total):
        return True
    values = [*inp.measured, *inp.eso1, *inp.eso2, inp.t, r.yd, r.yd_dot, r.yd_ddot, r.yd_dddot]
    return all(math.isfinite(v) for v in values)


def finite_or_zero(value: float) -> float:
    return float(value) if math.isfinite(value) else 0.0


@dataclass
class CommandLimits:
    """Where a command must lie. The paper's ideal actuator still gets a finite guard.

    ``ramp_rate`` (units of u per second; inf = none): the command filter of an actuator-aware
    law. The controller then sends only what the inverter can apply, with the inverter's own
    formula (gluepump_plant.inverter.Inverter)::

        u[k] = clip(u[k-1] + clip(u_law[k] - u[k-1], -r n dt, r n dt), u_min, u_max)

    (n = samples since the last command), so the command equals the applied frequency and a
    law with memory (PID integral, ADRC observer) sees the actuator it really drives. A sample
    where the filter changed the law's command reports ``saturated``, as a clipped one does.
    """

    u_min: float = -1e9
    u_max: float = 1e9
    safe_u: float = 0.0
    ramp_rate: float = math.inf

    def __post_init__(self) -> None:
        if not (math.isfinite(self.u_min) and math.isfinite(self.u_max) and self.u_min < self.u_max):
            raise ValueError(f"command limits must be finite with u_min < u_max, got {self.u_min}, {self.u_max}")
        if not self.u_min <= self.safe_u <= self.u_max:
            raise ValueError(f"safe command {self.safe_u} is outside [{self.u_min}, {self.u_max}]")
        if not self.ramp_rate > 0:
            raise ValueError(f"command ramp rate must be positive, got {self.ramp_rate}")

    @property
    def at_rest(self) -> float:
        """The command of an inverter at rest (0, inside the limits): the filter's start."""
        return min(max(0.0, self.u_min), self.u_max)

    def apply(self, u: float, status: str, previous: float | None = None, span: float = 0.0) -> tuple[float, str]:
        """A finite command inside the limits (and, with a ramp rate, within ``ramp_rate *
        span`` seconds of ``previous``), and the status that says what was done."""
        u, code = limit_command(u, STATUS_CODES.index(status), 0.0 if previous is None else previous,
                                previous is not None, span, self.u_min, self.u_max, self.safe_u, self.ramp_rate)
        return u, STATUS_CODES[code]


class StatePredictor:
    """The state one dead time ahead, for a pump whose flow answers the applied frequency
    L = d dt later (a predictor for input delay, the state-space Smith predictor)::

        x[k+d] = Ad^d x[k] + sum_{j=0}^{d-1} Ad^(d-1-j) Bd u[k-d+j]

    with the nominal model's exact zero-order-hold matrices (x' = A x + B u) and the d commands
    already sent but not yet felt by the pump. The sum S[k] over the commands in flight is kept
    by its recursion S[k+1] = Ad S[k] + Bd u[k] - Ad^d Bd u[k-d] (``shift_commands``: O(1) per
    sample instead of a product with d columns). A law fed x[k+d] sees its own command act at
    once, as on a plant without the delay. Exact for the nominal model, a measured x[k] and a
    command that is applied as sent (``actuator.shape_command``).
    """

    def __init__(self, a: np.ndarray, b: np.ndarray, dt: float, dead_time: float, u0: float = 0.0) -> None:
        d = round(dead_time / dt)
        if d < 1 or abs(d * dt - dead_time) > 1e-9 * max(1.0, dead_time):
            raise ValueError(f"dead-time predictor: dead time {dead_time} s must be a whole number (>= 1) of "
                             f"samples of {dt} s")
        ad, bd = zoh_matrices(a, b, dt)
        self.samples = d
        self._power = np.linalg.matrix_power(ad, d)
        self._gains = np.column_stack([np.linalg.matrix_power(ad, d - 1 - j).dot(bd) for j in range(d)])
        # what the step functions take: Ad, Ad^d (rows), Bd and Ad^d Bd (tuples)
        self.ad_rows, self.power_rows = rows(ad), rows(self._power)
        self.bd = tuple(bd.ravel().tolist())
        self.power_bd = tuple(self._power.dot(bd).ravel().tolist())
        self.u0 = u0
        self.reset()

    def reset(self) -> None:
        """The pump at rest: the commands in flight are all u0."""
        self._sent: deque[float] = deque([self.u0] * self.samples, maxlen=self.samples)
        self.in_flight = tuple(self._gains.dot(np.full(self.samples, self.u0)).tolist())  # S

    def predict(self, x: np.ndarray) -> np.ndarray:
        x0, x1, x2 = x.tolist()
        return np.array(predict_state(self.power_rows, *self.in_flight, x0, x1, x2))

    def push(self, u: float, steps: int = 1) -> None:
        """The command just sent (held ``steps`` samples)."""
        for _ in range(steps):
            self.in_flight = shift_commands(self.ad_rows, *self.in_flight, *self.bd, *self.power_bd, u,
                                            self._sent[0])
            self._sent.append(u)


class SeparatedIntegral:
    """Integral action with separation and anti-windup, for a law that has none (the SMDSC laws)::

        u -= ki * I,   I += (y - yd) n dt   only while |y - yd| <= band (the approach from rest
                                             would wind I up), and not while the command was
                                             limited and the error pushes further out

    (the PID's conditional integration). The error is the measured one, not a prediction.
    """

    def __init__(self, ki: float = 0.0, band: float = math.inf, name: str = "controller") -> None:
        if not ki >= 0:
            raise ValueError(f"{name}: ki must be >= 0, got {ki}")
        if not band > 0:
            raise ValueError(f"{name}: ki_band must be positive, got {band}")
        self.ki, self.band = ki, band
        self.value = 0.0

    def reset(self) -> None:
        self.value = 0.0

    @property
    def term(self) -> float:
        return self.ki * self.value

    def update(self, e: float, raw: float, sent: float, span: float) -> None:
        self.value = integral_step(self.value, self.ki, self.band, e, raw, sent, span)


class Controller(ABC):
    """Base of every controller: explicit dt, ``reset()``, ``update(inp) -> ControlOutput``."""

    name = "controller"
    #: Whether the law uses the two ESOs (nodes still run them; the law may ignore them).
    uses_observers = False

    def __init__(self, dt: float, limits: CommandLimits) -> None:
        if not dt > 0:
            raise ValueError(f"sample time must be positive, got {dt}")
        self.dt = dt
        self.limits = limits
        self.last_u = limits.at_rest  # the command filter's state (limits.ramp_rate)
        #: the dead-time predictor (None: the law sees the measured state)
        self.predictor: StatePredictor | None = None
        #: integral action of a law that has none (its ``_law`` subtracts ``integral_action.term``)
        self.integral_action = SeparatedIntegral()
        #: the envelope segment of the last reference (Reference.segment) and the re-arms taken
        self.segment = 0
        self.rearms = 0
        #: samples the separated integral's reference lags (``ki_delayed``: the predictor's dead
        #: time, so that it integrates y(t) - yd(t - L), the error a law one dead time late can
        #: remove, not the lag it cannot; 0: y(t) - yd(t))
        self.integral_delay = 0
        self._yd_history: deque[float] = deque()

    @abstractmethod
    def reset(self) -> None:
        """Forget all internal state (filters, integrators, envelope side); every override
        calls ``super().reset()``, which puts the command filter (and the predictor) back at rest."""
        self.last_u = self.limits.at_rest
        if getattr(self, "predictor", None) is not None:
            self.predictor.reset()
        if hasattr(self, "integral_action"):
            self.integral_action.reset()
        if hasattr(self, "_yd_history"):
            self._yd_history.clear()

    def predicted(self, inp: ControlInput, finite: bool | None = None) -> ControlInput:
        """The input with the measured state one dead time ahead (``predictor``), else as is
        (``finite``: ``inputs_finite(inp)``, when the caller has it)."""
        if self.predictor is None or not (inputs_finite(inp) if finite is None else finite):
            return inp
        # built directly: dataclasses.replace costs twice as much on the sample path
        return ControlInput(inp.t, self.predictor.predict(inp.measured), inp.ref, inp.eso1, inp.eso2, inp.steps)

    def update(self, inp: ControlInput) -> ControlOutput:
        """One sample. Non-finite inputs give the safe command and leave the law's state
        (filters, integrators, observers) untouched, so one bad sample cannot latch it."""
        given = inputs_finite(inp)  # once per sample: the predictor, the law and the integral share it
        predicted = self.predicted(inp, given)
        # the rest was checked with the input; a prediction can still overflow
        usable = given and (predicted is inp or all(map(math.isfinite, predicted.measured.tolist())))
        out = self._update(predicted, usable)
        self._integrate(inp, out, finite=given)
        return out

    def follow_segment(self, ref: Reference) -> None:
        """A reference of another envelope segment (a setpoint change): re-arm. Once per new
        segment, however many were missed in between (each reference carries its whole segment).
        A law with an envelope restarts it (``rearm``); every law counts it."""
        self.segment = int(ref.segment)
        if self.segment > 0:
            self.rearm(ref)
            self.rearms += 1

    def rearm(self, ref: Reference) -> None:
        """Restart the law's envelope on ``ref``'s segment (a law without one has nothing to do)."""
        return None

    def _integrate(self, inp: ControlInput, out: ControlOutput, finite: bool | None = None) -> None:
        """Advance ``integral_action`` on the measured (not predicted) error of ``inp``
        (``finite``: ``inputs_finite(inp)``, when the caller has it)."""
        if (self.integral_action.ki and "u_raw" in out.terms and np.ndim(out.u) == 0
                and (inputs_finite(inp) if finite is None else finite)):
            yd = inp.ref.yd
            if self.integral_delay:  # the reference one dead time back (before the run's start: the first)
                self._yd_history.extend([yd] * inp.steps)
                while len(self._yd_history) > self.integral_delay + 1:
                    self._yd_history.popleft()
                yd = self._yd_history[0]
            e = float(inp.measured[0]) - yd
            self.integral_action.update(e, out.terms["u_raw"], out.u, self.dt * inp.steps)

    def _update(self, inp: ControlInput, finite: bool | None = None) -> ControlOutput:
        """``update`` on an input already predicted (every law's path: a new segment re-arms
        here; ``finite``: ``inputs_finite(inp)``, when the caller has it)."""
        if inp.ref.segment != self.segment:
            self.follow_segment(inp.ref)
        if not (inputs_finite(inp) if finite is None else finite):
            out = ControlOutput(u=self.limits.safe_u, status=STATUS_NONFINITE)
        else:
            u, status, terms = self._law(inp)
            u, status = self.limits.apply(u, status, self.last_u, self.dt * inp.steps)
            if status != STATUS_NONFINITE:
                self.last_u = u
            out = ControlOutput(u=u, status=status, terms=terms)
        if self.predictor is not None:
            self.predictor.push(self.last_u, inp.steps)  # what the inverter holds
        return out

    @abstractmethod
    def _law(self, inp: ControlInput) -> tuple[float, str, dict[str, float]]:
        """The raw command, a status word and the law's terms for plotting."""


def check_setpoint(value: float, max_flow: float, name: str = "setpoint") -> float:
    """The setpoint if it is a finite flow in [0, max_flow]; otherwise ValueError with the reason."""
    if not isinstance(value, (int, float)) or isinstance(value, bool):
        raise ValueError(f"{name} must be a number, got {value!r}")
    if not math.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value}")
    if value < 0:
        raise ValueError(f"{name} must be >= 0 L/min, got {value}")
    if value > max_flow:
        raise ValueError(f"{name} {value} L/min is above the line's maximum {max_flow} L/min")
    return float(value)
