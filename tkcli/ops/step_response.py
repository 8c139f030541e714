"""A step response: what the gains predict, and what the samples show (DESIGN §14).

The prediction is the second-order response of the joint's model in impedance mode:
J·θ̈ + (Kd + b)·θ̇ + Kp·θ = Kp·θ_ref, so ωn = √(Kp/J) and ζ = (Kd + b) / (2·√(Kp·J)).
It is exact for a linear joint (no Coulomb friction, no load, τ_sat not reached) and
approximate otherwise; :class:`Prediction` says which, and why.

The measured metrics use the usual definitions, on the response normalised by its final
value (the mean of the last tenth of the window): rise time 10-90 %, overshoot above the
final value, settling time into the 2 % band and staying there; steady-state error is the
commanded step minus the final displacement. Crossings are interpolated between samples,
and the peak by a parabola through the three samples around it, so 500 Hz sampling
resolves them to a small fraction of a sample period.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from tkcli.device.physics import JointPhysics

BAND = 0.02  # settling band, fraction of the final value
MIN_OVERSHOOT = 0.002  # below this the overshoot says nothing about ζ and ωn


@dataclass(frozen=True)
class Prediction:
    omega_n: float  # rad/s
    zeta: float
    rise_time_s: float | None
    overshoot: float  # fraction of the step (0.163 = 16.3 %)
    settling_time_s: float | None
    peak_time_s: float | None
    peak_torque_nm: float
    approximate: bool
    reasons: tuple[str, ...]  # why the prediction is approximate

    @property
    def underdamped(self) -> bool:
        return self.zeta < 1.0


@dataclass(frozen=True)
class Metrics:
    rise_time_s: float | None
    overshoot: float  # fraction of the final value
    peak_time_s: float | None
    settling_time_s: float | None  # None: not settled within the window
    final_rad: float  # the displacement it settled at
    steady_state_error_rad: float  # commanded step minus the final displacement
    peak_torque_nm: float
    tau_sat_hit: bool
    omega_n: float | None  # measured (from the overshoot and its time), rad/s
    zeta: float | None


# -- the analytic response -------------------------------------------------------------------


def unit_step(omega_n: float, zeta: float) -> Callable[[float], float]:
    """y(t) of ÿ + 2ζωn·ẏ + ωn²·y = ωn² from rest: the response to a unit step."""
    w = omega_n
    if zeta < 1.0:
        wd = w * math.sqrt(1.0 - zeta * zeta)
        k = zeta / math.sqrt(1.0 - zeta * zeta)
        return lambda t: 1.0 - math.exp(-zeta * w * t) * (math.cos(wd * t) + k * math.sin(wd * t))
    if zeta == 1.0:
        return lambda t: 1.0 - math.exp(-w * t) * (1.0 + w * t)
    r = math.sqrt(zeta * zeta - 1.0)
    s1, s2 = -w * (zeta - r), -w * (zeta + r)
    return lambda t: 1.0 - (s2 * math.exp(s1 * t) - s1 * math.exp(s2 * t)) / (s2 - s1)


def _bisect(f: Callable[[float], float], lo: float, hi: float, n: int = 60) -> float:
    """A root of f in [lo, hi] where f changes sign."""
    flo = f(lo)
    for _ in range(n):
        mid = 0.5 * (lo + hi)
        fm = f(mid)
        if (fm > 0) == (flo > 0):
            lo, flo = mid, fm
        else:
            hi = mid
    return 0.5 * (lo + hi)


def analytic(omega_n: float, zeta: float) -> tuple[float, float, float | None, float]:
    """(rise time 10-90 %, overshoot, peak time, settling time 2 %) of the unit step."""
    y = unit_step(omega_n, zeta)
    if zeta < 1.0:
        wd = omega_n * math.sqrt(1.0 - zeta * zeta)
        tp = math.pi / wd
        overshoot = math.exp(-zeta * math.pi / math.sqrt(1.0 - zeta * zeta))
        rise = _bisect(lambda t: y(t) - 0.9, 0.0, tp) - _bisect(lambda t: y(t) - 0.1, 0.0, tp)
        # the error's extrema are at k·π/ωd, decaying: the last one outside the band,
        # then its way down into the band before the next zero of the error
        k = 1
        while abs(y((k + 1) * tp) - 1.0) > BAND:
            k += 1
        if abs(y(k * tp) - 1.0) <= BAND:
            k = 0
        start = k * tp
        phi = math.atan2(zeta, math.sqrt(1.0 - zeta * zeta))
        zero = next(z for z in ((j * math.pi + math.pi / 2 + phi) / wd for j in range(k + 2))
                    if z > start)
        settle = _bisect(lambda t: abs(y(t) - 1.0) - BAND, start, zero)
        return rise, overshoot, tp, settle
    hi = 1.0 / omega_n
    while y(hi) < 1.0 - BAND:
        hi *= 2.0
    rise = _bisect(lambda t: y(t) - 0.9, 0.0, hi) - _bisect(lambda t: y(t) - 0.1, 0.0, hi)
    return rise, 0.0, None, _bisect(lambda t: y(t) - (1.0 - BAND), 0.0, hi)


def predict(jp: JointPhysics, kp: float, kd: float, step: float, tau_sat: float,
            holding_torque: float = 0.0) -> Prediction:
    """What Kp and Kd predict for a step of ``step`` rad on this joint."""
    wn = jp.natural_frequency(kp)
    zeta = jp.damping_ratio(kp, kd)
    reasons = list(jp.nonlinear_reasons())
    if abs(holding_torque) > max(0.01 * jp.rated_torque, 2 * jp.coulomb):
        reasons.append(f"a load of {holding_torque:.3g} Nm held before the step")
    if wn <= 0:
        return Prediction(0.0, math.inf, None, 0.0, None, None, 0.0, True,
                          (*reasons, "Kp = 0: no stiffness, no step response"))
    rise, overshoot, tp, settle = analytic(wn, zeta)
    peak = _peak_torque(wn, zeta, kp, kd, step, settle)
    if peak > tau_sat * (1 + 1e-6):
        reasons.append(f"τ_sat {tau_sat:g} Nm below the {peak:.3g} Nm the step needs")
    return Prediction(wn, zeta, rise, overshoot, settle, tp, peak, bool(reasons),
                      tuple(reasons))


def _peak_torque(wn: float, zeta: float, kp: float, kd: float, step: float,
                 horizon: float) -> float:
    """The largest |Kp·(θ_ref − θ) − Kd·θ̇| along the linear response."""
    y = unit_step(wn, zeta)
    n = 2000
    dt = max(horizon, 1e-6) * 1.5 / n
    peak = kp * abs(step)  # at t = 0+
    prev = 0.0
    for i in range(1, n + 1):
        t = i * dt
        cur = y(t)
        tau = kp * step * (1.0 - cur) - kd * step * (cur - prev) / dt
        peak = max(peak, abs(tau))
        prev = cur
    return peak


# -- the measured response -------------------------------------------------------------------


def _crossing(ts: Sequence[float], ys: Sequence[float], level: float) -> float | None:
    """The first time y reaches ``level`` (linear between samples)."""
    for i in range(1, len(ys)):
        if ys[i] >= level > ys[i - 1] or (ys[i - 1] < level and ys[i] >= level):
            frac = (level - ys[i - 1]) / (ys[i] - ys[i - 1])
            return ts[i - 1] + frac * (ts[i] - ts[i - 1])
    return None


def _parabola_peak(ts: Sequence[float], ys: Sequence[float], i: int) -> tuple[float, float]:
    """The vertex of the parabola through samples i-1, i, i+1 (uneven spacing allowed)."""
    if i <= 0 or i >= len(ys) - 1:
        return ts[i], ys[i]
    (t0, t1, t2), (y0, y1, y2) = ts[i - 1:i + 2], ys[i - 1:i + 2]
    d = (t0 - t1) * (t0 - t2) * (t1 - t2)
    if d == 0:
        return t1, y1
    a = (t2 * (y1 - y0) + t1 * (y0 - y2) + t0 * (y2 - y1)) / d
    b = (t2 * t2 * (y0 - y1) + t1 * t1 * (y2 - y0) + t0 * t0 * (y1 - y2)) / d
    if a >= 0:
        return t1, y1
    tv = -b / (2 * a)
    if not t0 <= tv <= t2:
        return t1, y1
    c = y0 - a * t0 * t0 - b * t0
    # a parabola through a peak rises above its highest sample by less than half the
    # fall to the lower neighbour; more means an ill-placed time stamp: not believed
    excess = min(a * tv * tv + b * tv + c - y1, (y1 - min(y0, y2)) / 2)
    return tv, y1 + max(0.0, excess)


def measure(ts: Sequence[float], thetas: Sequence[float], torques: Sequence[float],
            start: float, step: float, tau_sat: float, torque_resolution: float = 0.0,
            position_resolution: float = 0.0) -> Metrics:
    """The metrics of one step: samples ``ts`` (s since the step), angles, torques; the
    resolutions (one count of the encoder, of 0x6077) keep quantisation from reading as
    overshoot or as τ_sat reached."""
    n = len(ts)
    disp = [th - start for th in thetas]
    tail = disp[max(0, n - max(1, n // 10)):]
    final = sum(tail) / len(tail) if tail else 0.0
    peak_torque = max((abs(t) for t in torques), default=0.0)
    hit = peak_torque >= tau_sat - max(torque_resolution, 0.005 * tau_sat)
    if n < 3 or abs(final) < 1e-9 or step == 0:
        return Metrics(None, 0.0, None, None, final, step - final, peak_torque, hit, None, None)
    ys = [d / final for d in disp]
    t10, t90 = _crossing(ts, ys, 0.1), _crossing(ts, ys, 0.9)
    rise = t90 - t10 if t10 is not None and t90 is not None else None
    i_max = max(range(n), key=lambda i: ys[i])
    tp, y_peak = _parabola_peak(ts, ys, i_max)
    overshoot = y_peak - 1.0
    if overshoot <= 2 * position_resolution / abs(final):
        overshoot = 0.0
    settle: float | None = None
    outside = [i for i in range(n) if abs(ys[i] - 1.0) > BAND]
    if not outside:
        settle = 0.0
    elif outside[-1] < n - 1:
        i = outside[-1]
        e0, e1 = abs(ys[i] - 1.0), abs(ys[i + 1] - 1.0)
        frac = (e0 - BAND) / (e0 - e1) if e0 != e1 else 0.0
        settle = ts[i] + frac * (ts[i + 1] - ts[i])
    wn = zeta = None
    if overshoot > MIN_OVERSHOOT and tp > 0:
        lo = math.log(overshoot)
        zeta = -lo / math.sqrt(math.pi ** 2 + lo * lo)
        wn = math.pi / tp / math.sqrt(1.0 - zeta * zeta)
    return Metrics(rise, overshoot, tp if overshoot > 0 else None, settle, final,
                   step - final, peak_torque, hit, wn, zeta)
