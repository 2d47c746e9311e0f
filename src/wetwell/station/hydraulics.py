"""Pumps in parallel on one rising main: curves, affinity laws, operating point, power.

Conventions: flows in [m³/s] inside this module (the hydraulic literature's unit), heads in
[m], speeds as the ratio ``s = n / n_rated`` [-], powers in [kW]. Every function is pure and
broadcasts over leading batch dimensions; the last axis of per-pump arrays is the pump.

Models
------
* Pump curve at speed ratio ``s`` (affinity laws, e.g. Gülich, *Centrifugal Pumps*, §3.4):
  ``H(q, s) = H0 s² − k q²``. Flow scales with ``s``, head with ``s²``, power with ``s³``.
* System curve of the rising main: ``H_sys(Q) = (z_discharge − h_tank) + f Q²``.
* Parallel pumps share one head: the operating point solves
  ``Σ_i q_i(H) = Q`` and ``H = H_sys(Q)`` with ``q_i(H) = sqrt(max(H0_i s_i² − H, 0) / k_i)``.
* Efficiency: a parabola through the best-efficiency point, ``η = η_bep · x (2 − x)`` with
  ``x = q / (q_bep s)``. Shaft power ``ρ g q H / η`` then reduces to
  ``ρ g H q_bep s / (η_bep (2 − x))``, finite at shut-off as a real pump's is.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Final

import numpy as np
import numpy.typing as npt

from wetwell.config import Station
from wetwell.units import GRAVITY_M_S2, WATER_DENSITY_KG_M3

FloatArray = npt.NDArray[np.float64]

#: Beyond 1.75× the best-efficiency flow the parabola is not trusted; ``2 − x`` is floored here.
_RUNOUT_FLOOR = 0.25


@dataclass(frozen=True)
class PumpSet:
    """Per-pump parameters as arrays (shape ``(n_pumps,)``), taken once from the station file."""

    shutoff_head_m: FloatArray
    k_s2_m5: FloatArray
    bep_flow_m3s: FloatArray
    bep_efficiency: FloatArray
    motor_drive_efficiency: FloatArray
    rated_power_kw: FloatArray
    discharge_elevation_m: float
    friction_s2_m5: float

    @classmethod
    def from_station(cls, station: Station) -> PumpSet:
        coeffs = np.array([p.curve.coefficients for p in station.pumps])
        return cls(
            shutoff_head_m=coeffs[:, 0],
            k_s2_m5=coeffs[:, 1],
            bep_flow_m3s=np.array([p.efficiency.bep_flow_m3s for p in station.pumps]),
            bep_efficiency=np.array([p.efficiency.bep_efficiency for p in station.pumps]),
            motor_drive_efficiency=np.array([p.motor_drive_efficiency for p in station.pumps]),
            rated_power_kw=np.array([p.rated_power_kw for p in station.pumps]),
            discharge_elevation_m=station.rising_main.discharge_elevation_m,
            friction_s2_m5=station.rising_main.friction_s2_m5,
        )


def pump_head_m(
    flow_m3s: npt.ArrayLike, speed_ratio: npt.ArrayLike, shutoff_head_m: npt.ArrayLike, k_s2_m5: npt.ArrayLike
) -> FloatArray:
    """Head [m] of a pump delivering ``flow_m3s`` at ``speed_ratio`` (affinity-scaled quadratic)."""
    q = np.asarray(flow_m3s, dtype=float)
    s = np.asarray(speed_ratio, dtype=float)
    return np.asarray(shutoff_head_m) * s**2 - np.asarray(k_s2_m5) * q**2


def pump_flow_m3s(
    head_m: npt.ArrayLike, speed_ratio: npt.ArrayLike, shutoff_head_m: npt.ArrayLike, k_s2_m5: npt.ArrayLike
) -> FloatArray:
    """Flow [m³/s] of a pump at ``speed_ratio`` against ``head_m``; 0 above its shut-off head
    (the non-return valve stays closed)."""
    s = np.asarray(speed_ratio, dtype=float)
    surplus = np.asarray(shutoff_head_m) * s**2 - np.asarray(head_m, dtype=float)
    return np.sqrt(np.maximum(surplus, 0.0) / np.asarray(k_s2_m5))


def system_head_m(
    total_flow_m3s: npt.ArrayLike, level_m: npt.ArrayLike, discharge_elevation_m: float, friction_s2_m5: float
) -> FloatArray:
    """Head [m] the rising main needs for ``total_flow_m3s`` from a tank at ``level_m``."""
    q = np.asarray(total_flow_m3s, dtype=float)
    return discharge_elevation_m - np.asarray(level_m, dtype=float) + friction_s2_m5 * q**2


def operating_point(
    speed_ratio: npt.ArrayLike,
    level_m: npt.ArrayLike,
    pumps: PumpSet,
    head_guess_m: npt.ArrayLike | None = None,
    tol_m: float = 1e-7,
    n_iter: int = 40,
) -> tuple[FloatArray, FloatArray]:
    """Common head [m] and per-pump flows [m³/s] of pumps in parallel on one rising main.

    ``speed_ratio`` has shape ``(..., n_pumps)`` (0 for a stopped pump), ``level_m`` shape
    ``(...)``. Solved by safeguarded Newton iteration on ``g(H) = H_sys(Σ q_i(H)) − H``, which
    is strictly decreasing in ``H``, so the root is unique and bracketed by
    ``[static lift, max shut-off head]``. ``head_guess_m`` (e.g. the previous step's head)
    starts Newton close to the root; the answer does not depend on it beyond ``tol_m``.
    """
    s = np.asarray(speed_ratio, dtype=float)
    level = np.asarray(level_m, dtype=float)
    if s.ndim == 1 and level.ndim == 0:
        head_1 = _operating_head_one(s.tolist(), float(level), pumps, head_guess_m, tol_m, n_iter)
        return np.asarray(head_1), pump_flow_m3s(head_1, s, pumps.shutoff_head_m, pumps.k_s2_m5)
    static = np.asarray(pumps.discharge_elevation_m - level, dtype=float)
    h_shut = pumps.shutoff_head_m * s**2  # (..., P)
    lo = np.broadcast_to(static, h_shut.shape[:-1]).copy()
    hi = np.max(h_shut, axis=-1)
    none_flows = hi <= lo
    hi = np.maximum(hi, lo)
    inv_k = 1.0 / pumps.k_s2_m5
    f = pumps.friction_s2_m5
    if head_guess_m is None:
        head = np.clip(_equivalent_pump_head(h_shut, static, pumps), lo, hi)
    else:
        head = np.clip(np.asarray(head_guess_m, dtype=float), lo, hi)
    for _ in range(n_iter):
        surplus = h_shut - head[..., None]
        q = np.sqrt(np.maximum(surplus, 0.0) * inv_k)
        total = q.sum(axis=-1)
        g = static + f * total**2 - head
        # Bracket update, then Newton; fall back to bisection when Newton leaves the bracket.
        pos = g > 0.0
        lo = np.where(pos, head, lo)
        hi = np.where(pos, hi, head)
        dq = np.where(surplus > 0.0, inv_k / np.maximum(q, 1e-12), 0.0).sum(axis=-1)
        newton = head + g / (f * total * dq + 1.0)
        new_head = np.where((newton >= lo) & (newton <= hi), newton, 0.5 * (lo + hi))
        done = new_head.size == 0 or np.abs(new_head - head).max() < tol_m
        head = new_head
        if done:
            break
    head = np.where(none_flows, static, head)
    flows = pump_flow_m3s(head[..., None], s, pumps.shutoff_head_m, pumps.k_s2_m5)
    return head, flows


def _equivalent_pump_head(h_shut_m: FloatArray, static_m: npt.ArrayLike, pumps: PumpSet) -> FloatArray:
    """A start for the operating point's Newton: the running pumps lumped into one [m].

    Pumps of shut-off heads ``a_i`` and curve coefficients ``k_i`` in parallel deliver about
    ``sqrt((ā − H) / k̄)`` with ``1/sqrt(k̄) = Σ 1/sqrt(k_i)`` and ``ā`` the mean of ``a_i``
    weighted by ``1/sqrt(k_i)``; against the system curve that is the closed form
    ``H = (k̄ H_static + f ā) / (k̄ + f)`` — exact for identical pumps at one speed.
    """
    w = np.where(h_shut_m > 0.0, 1.0 / np.sqrt(pumps.k_s2_m5), 0.0)
    w_sum = w.sum(axis=-1)
    a_bar = (w * h_shut_m).sum(axis=-1) / np.maximum(w_sum, 1e-300)
    k_bar = 1.0 / np.maximum(w_sum, 1e-150) ** 2
    f = pumps.friction_s2_m5
    return np.asarray((k_bar * static_m + f * a_bar) / (k_bar + f), dtype=float)


def _operating_head_one(
    speeds: list[float],
    level_m: float,
    pumps: PumpSet,
    head_guess_m: npt.ArrayLike | None,
    tol_m: float,
    n_iter: int,
) -> float:
    """The same safeguarded Newton as :func:`operating_point` for one station, in plain floats.

    A single station's simulation calls this ~500,000 times a year; on five-element arrays
    numpy's per-call overhead would dominate, so this path avoids it. Equality with the
    vectorised path is tested (tests/station/test_hydraulics.py).
    """
    static = pumps.discharge_elevation_m - level_m
    f = pumps.friction_s2_m5
    shut = [h0 * s * s for h0, s in zip(pumps.shutoff_head_m.tolist(), speeds, strict=True)]
    ks = pumps.k_s2_m5.tolist()
    lo, hi = static, max(shut)
    if hi <= lo:
        return static
    if head_guess_m is None:  # the running pumps lumped into one (_equivalent_pump_head)
        w = [1.0 / math.sqrt(k) if a > 0.0 else 0.0 for a, k in zip(shut, ks, strict=True)]
        w_sum = max(sum(w), 1e-150)
        a_bar = sum(wi * a for wi, a in zip(w, shut, strict=True)) / w_sum
        k_bar = 1.0 / (w_sum * w_sum)
        head = (k_bar * static + f * a_bar) / (k_bar + f)
    else:
        head = float(np.asarray(head_guess_m))
    head = min(max(head, lo), hi)
    for _ in range(n_iter):
        total = dq = 0.0
        for a, k in zip(shut, ks, strict=True):
            if a > head:
                q = math.sqrt((a - head) / k)
                total += q
                dq -= 0.5 / (k * max(q, 1e-12))
        g = static + f * total * total - head
        if abs(g) < tol_m:
            break
        if g > 0.0:
            lo = head
        else:
            hi = head
        newton = head - g / (2.0 * f * total * dq - 1.0)
        new_head = newton if lo <= newton <= hi else 0.5 * (lo + hi)
        if abs(new_head - head) < tol_m:
            return new_head
        head = new_head
    return head


def shaft_power_kw(
    flow_m3s: npt.ArrayLike, head_m: npt.ArrayLike, speed_ratio: npt.ArrayLike, pumps: PumpSet
) -> FloatArray:
    """Shaft power [kW] per pump at its operating point; 0 for a stopped pump (``s = 0``)."""
    q = np.asarray(flow_m3s, dtype=float)
    s = np.asarray(speed_ratio, dtype=float)
    h = np.asarray(head_m, dtype=float)
    q_bep_s = pumps.bep_flow_m3s * s
    x = np.divide(q, q_bep_s, out=np.zeros_like(q), where=q_bep_s > 0)
    denom = pumps.bep_efficiency * np.maximum(2.0 - x, _RUNOUT_FLOOR)
    return np.where(s > 0, WATER_DENSITY_KG_M3 * GRAVITY_M_S2 * h * q_bep_s / denom / 1000.0, 0.0)


def pump_efficiency(flow_m3s: npt.ArrayLike, speed_ratio: npt.ArrayLike, pumps: PumpSet) -> FloatArray:
    """Hydraulic efficiency [-] at the operating point (0 for a stopped pump)."""
    q = np.asarray(flow_m3s, dtype=float)
    s = np.asarray(speed_ratio, dtype=float)
    q_bep_s = pumps.bep_flow_m3s * s
    x = np.divide(q, q_bep_s, out=np.zeros_like(q), where=q_bep_s > 0)
    return np.where(s > 0, pumps.bep_efficiency * x * np.maximum(2.0 - x, _RUNOUT_FLOOR), 0.0)


def electrical_power_kw(
    flow_m3s: npt.ArrayLike, head_m: npt.ArrayLike, speed_ratio: npt.ArrayLike, pumps: PumpSet
) -> FloatArray:
    """Wire-to-water electrical power [kW] per pump: shaft power over motor+drive efficiency."""
    return shaft_power_kw(flow_m3s, head_m, speed_ratio, pumps) / pumps.motor_drive_efficiency


def speed_at_power_kw(
    power_kw: npt.ArrayLike, head_m: npt.ArrayLike, pumps: PumpSet, tol: float = 1e-6, n_iter: int = 40
) -> FloatArray:
    """Speed ratio [-] at which each pump draws ``power_kw`` (..., P) [kW] at ``head_m`` (..., 1 or P) [m].

    The inverse of :func:`electrical_power_kw` at a fixed head (power rises with speed there),
    without the drives' speed limits. With ``x = q / (q_bep s)``, ``K = k q_bep²`` and
    ``A = ρ g H q_bep / (η_bep η_md)`` the power is ``P = A s / max(2 − x, 0.25)`` and the
    pump curve gives ``s² = H / (H0 − K x²)``, so the set-point's ``x`` is the root of the quartic

        F(x) = (2 − x)² (H0 − K x²) − A² H / P² = 0,

    strictly decreasing on ``0 ≤ x ≤ min(1.75, sqrt(H0 / K))``; then ``s = P (2 − x) / A``.
    Below shut-off (``F(0) ≤ 0``: no flow) ``s = 2 P / A``; past the run-out floor (``F(1.75)
    > 0``) ``s = 0.25 P / A``. The root: Newton's method safeguarded by bisection, every element
    at once, from a start tabulated per pump (:func:`_x_table`; two or three Newton steps to
    ``tol`` in ``x``). Where the head is not positive no speed draws the
    power: ``inf``.
    """
    target = np.asarray(power_kw, dtype=float)
    h = np.asarray(head_m, dtype=float)
    if target.ndim == 1 and h.size == 1:
        return np.array(_speed_at_power_one(target.tolist(), float(h.reshape(())), pumps, tol, n_iter))
    h0, big_k = pumps.shutoff_head_m, pumps.k_s2_m5 * pumps.bep_flow_m3s**2
    a = (
        (WATER_DENSITY_KG_M3 * GRAVITY_M_S2 / 1000.0)
        * h
        * (pumps.bep_flow_m3s / (pumps.bep_efficiency * pumps.motor_drive_efficiency))
    )
    a, target = np.broadcast_arrays(a, target)
    x_run = 2.0 - _RUNOUT_FLOOR
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        c0 = a * a * h / (target * target)  # A² H / P² [m]
        # F(x) = Σ c_j x^j with c4 = −K, c3 = 4K, c2 = H0 − 4K, c1 = −4 H0, c0 = 4 H0 − A² H / P²
        c0 = 4.0 * h0 - c0
        c1, c2, c3, c4 = -4.0 * h0, h0 - 4.0 * big_k, 4.0 * big_k, -big_k
        hi = np.broadcast_to(np.minimum(x_run, np.sqrt(h0 / big_k)), a.shape)
        f_hi = (((c4 * hi + c3) * hi + c2) * hi + c1) * hi + c0
        runout = (hi >= x_run) & (f_hi > 0.0)
        inner = (c0 > 0.0) & ~runout & (a > 0.0)
        # Start: the root tabulated per pump (F depends on the pump only through K / H0).
        t_lo, dt, table = _x_table(h0, big_k)
        u = (np.sqrt(np.where(inner, 4.0 * h0 - c0, 4.0 * h0) / h0) - t_lo) / dt
        i = np.clip(u.astype(np.int64), 0, _X_TABLE_POINTS - 2)
        flat = i * h0.size + np.arange(h0.size)
        w = np.clip(u - i, 0.0, 1.0)
        x = np.where(inner, np.clip(table[flat] * (1.0 - w) + table[flat + h0.size] * w, 0.0, hi), 0.0)
        lo = np.zeros_like(x)
        hi = np.where(inner, hi, 0.0)
        for _ in range(n_iter):
            fx = (((c4 * x + c3) * x + c2) * x + c1) * x + c0
            pos = fx > 0.0
            lo = np.where(pos, x, lo)
            hi = np.where(pos, hi, x)
            newton = x - fx / (((4.0 * c4 * x + 3.0 * c3) * x + 2.0 * c2) * x + c1)
            new_x = np.where((newton >= lo) & (newton <= hi), newton, 0.5 * (lo + hi))
            done = new_x.size == 0 or np.abs(new_x - x).max() < tol
            x = new_x
            if done:
                break
        s = np.where(runout, _RUNOUT_FLOOR * target / a, target * (2.0 - x) / a)
        s = np.where(c0 <= 0.0, 2.0 * target / a, s)
    return np.where(a > 0.0, s, np.inf)


def _speed_at_power_one(
    targets_kw: list[float], head_m: float, pumps: PumpSet, tol: float, n_iter: int
) -> list[float]:
    """:func:`speed_at_power_kw` for one station (one head), in plain floats.

    As :func:`_operating_head_one`: a single plant's step calls this a few times, and on a
    handful of pumps numpy's per-call overhead would dominate. Same quartic, same start,
    same safeguarded Newton; equality with the vectorised path is tested
    (tests/station/test_hydraulics.py).
    """
    h0s, ks = pumps.shutoff_head_m, pumps.k_s2_m5 * pumps.bep_flow_m3s**2
    t_lo, dt, table = _x_table(h0s, ks)
    factor = (WATER_DENSITY_KG_M3 * GRAVITY_M_S2 / 1000.0) * head_m
    coef = (pumps.bep_flow_m3s / (pumps.bep_efficiency * pumps.motor_drive_efficiency)).tolist()
    n_p, x_run = len(targets_kw), 2.0 - _RUNOUT_FLOOR
    out = []
    for j, (target, h0, big_k) in enumerate(zip(targets_kw, h0s.tolist(), ks.tolist(), strict=True)):
        a = factor * coef[j]
        if a <= 0.0:
            out.append(math.inf)
            continue
        t2 = target * target  # 0 for a target so small that its square underflows
        if target <= 0.0 or t2 == 0.0 or 4.0 * h0 - a * a * head_m / t2 <= 0.0:
            out.append(2.0 * target / a)  # below shut-off: no flow
            continue
        c0 = 4.0 * h0 - a * a * head_m / t2
        c1, c2, c3, c4 = -4.0 * h0, h0 - 4.0 * big_k, 4.0 * big_k, -big_k
        hi = min(x_run, math.sqrt(h0 / big_k))
        if hi >= x_run and (((c4 * hi + c3) * hi + c2) * hi + c1) * hi + c0 > 0.0:
            out.append(_RUNOUT_FLOOR * target / a)
            continue
        u = (math.sqrt((4.0 * h0 - c0) / h0) - float(t_lo[j])) / float(dt[j])
        i = min(max(int(u), 0), _X_TABLE_POINTS - 2)
        w = min(max(u - i, 0.0), 1.0)
        x = min(max(float(table[i * n_p + j]) * (1.0 - w) + float(table[(i + 1) * n_p + j]) * w, 0.0), hi)
        lo = 0.0
        for _ in range(n_iter):
            fx = (((c4 * x + c3) * x + c2) * x + c1) * x + c0
            if fx > 0.0:
                lo = x
            else:
                hi = x
            newton = x - fx / (((4.0 * c4 * x + 3.0 * c3) * x + 2.0 * c2) * x + c1)
            new_x = newton if lo <= newton <= hi else 0.5 * (lo + hi)
            done = abs(new_x - x) < tol
            x = new_x
            if done:
                break
        out.append(target * (2.0 - x) / a)
    return out


_X_TABLE_POINTS: Final = 65
_X_TABLES: dict[bytes, tuple[FloatArray, FloatArray, FloatArray]] = {}


def _x_table(shutoff_head_m: FloatArray, big_k: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """The root of :func:`speed_at_power_kw`'s quartic tabulated per pump on a uniform grid.

    ``F(x) = 0`` reads ``t = (2 − x) sqrt(1 − κ x²)`` with ``t = sqrt(A² H / P² / H0)`` and
    ``κ = K / H0``: one curve per pump. Returns the grid's first ``t`` and step (P,) and ``x``
    at the grid points, flattened (G·P,) with the pump as the fast axis, so the start of every
    element is a linear interpolation without a search. Remembered per set of pump curves.
    """
    key = shutoff_head_m.tobytes() + big_k.tobytes()
    if key not in _X_TABLES:
        kappa = big_k / shutoff_head_m
        x_top = np.minimum(2.0 - _RUNOUT_FLOOR, 1.0 / np.sqrt(kappa))
        xs = np.linspace(0.0, 1.0, 4097)[:, None] * x_top  # (4097, P), t falls along it
        ts = (2.0 - xs) * np.sqrt(np.maximum(1.0 - kappa * xs**2, 0.0))
        t_lo = ts[-1]
        grid = t_lo + np.linspace(0.0, 1.0, _X_TABLE_POINTS)[:, None] * (2.0 - t_lo)
        table = np.column_stack([np.interp(grid[:, j], ts[::-1, j], xs[::-1, j]) for j in range(xs.shape[1])])
        _X_TABLES[key] = (t_lo, (2.0 - t_lo) / (_X_TABLE_POINTS - 1), table.ravel())
    return _X_TABLES[key]


def hydraulic_power_kw(flow_m3s: npt.ArrayLike, head_m: npt.ArrayLike) -> FloatArray:
    """Power delivered to the water, ρ g Q H [kW]."""
    return WATER_DENSITY_KG_M3 * GRAVITY_M_S2 * np.asarray(flow_m3s) * np.asarray(head_m) / 1000.0
