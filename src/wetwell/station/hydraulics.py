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
    head = 0.5 * (lo + hi) if head_guess_m is None else np.clip(np.asarray(head_guess_m, dtype=float), lo, hi)
    k = pumps.k_s2_m5
    f = pumps.friction_s2_m5
    for _ in range(n_iter):
        surplus = h_shut - head[..., None]
        active = surplus > 0.0
        q = np.sqrt(np.where(active, surplus, 0.0) / k)
        total = q.sum(axis=-1)
        g = static + f * total**2 - head
        if np.all(np.abs(g) < tol_m):
            break
        # Bracket update, then Newton; fall back to bisection when Newton leaves the bracket.
        lo = np.where(g > 0.0, head, lo)
        hi = np.where(g <= 0.0, head, hi)
        dq = np.where(active, -0.5 / (k * np.maximum(q, 1e-12)), 0.0).sum(axis=-1)
        dg = 2.0 * f * total * dq - 1.0
        newton = head - g / dg
        inside = (newton >= lo) & (newton <= hi)
        new_head = np.where(inside, newton, 0.5 * (lo + hi))
        if np.all(np.abs(new_head - head) < tol_m):
            head = new_head
            break
        head = new_head
    head = np.where(none_flows, static, head)
    flows = pump_flow_m3s(head[..., None], s, pumps.shutoff_head_m, k)
    return head, flows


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
    head = 0.5 * (lo + hi) if head_guess_m is None else min(max(float(np.asarray(head_guess_m)), lo), hi)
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


def hydraulic_power_kw(flow_m3s: npt.ArrayLike, head_m: npt.ArrayLike) -> FloatArray:
    """Power delivered to the water, ρ g Q H [kW]."""
    return WATER_DENSITY_KG_M3 * GRAVITY_M_S2 * np.asarray(flow_m3s) * np.asarray(head_m) / 1000.0
