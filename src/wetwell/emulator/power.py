"""Pump power: frequency → power learned from the SCADA history, and power set-points as drives realise them.

The outflow model takes power [kW]; today's rule control sends frequencies [Hz]. So that
any controller can drive the emulator, each pump's electrical power is learned as a small
regression on the speed ratio ``s = f / f_rated``, the level ``h`` [m] and the number of
pumps running ``m`` (they share one rising main, so more pumps mean more head per pump):

    P = c0·s³ + c1·s² + c2·s + c3 + (c4 + c5·s)·h + (c6 + c7·s)·m    [kW]

The affinity laws give P ∝ s³ at similar operating points; the other terms carry the
static head (level) and the friction of the shared main. Fitted per pump by least squares
on control-grid steps where the pump ran at a steady speed (running in the step before and
after as well, so a start or stop inside the step does not pose as a low speed).

A power set-point (fraction of rated, DIGEST §6) is realised with the semantics of the
virtual station's drives (``wetwell.station.drives``): below ``control.power_stop_frac`` the
pump is stopped; a fixed-speed pump runs at rated speed when the set-point is ≥ 0.5; a VFD
meets the set-point within its speed range, so the power it draws is the set-point clipped
to [P(s_min), P(s_max)] at the current level — a set-point of 20 % still costs the power of
minimum speed, and 100 % costs what maximum speed draws. Below ``levels.bottom_m`` the
dry-run protection trips every pump.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Final

import numpy as np
import numpy.typing as npt
import pandas as pd

from wetwell.config import Station
from wetwell.errors import DataError
from wetwell.station.drives import DriveSet, speed_from_frequency, speed_from_power
from wetwell.station.hydraulics import PumpSet, electrical_power_kw, operating_point

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]

POWER_TERMS: Final = ("s3", "s2", "s", "1", "h", "s*h", "m", "s*m")
#: A step counts as steady speed when its mean frequency is within this of the drive's range [Hz].
_FREQ_SLACK_HZ: Final = 0.25
MIN_STEADY_STEPS: Final = 30


def power_design(speed_ratio: npt.ArrayLike, level_m: npt.ArrayLike, n_running: npt.ArrayLike) -> FloatArray:
    """Regression terms (..., 8) in the order of :data:`POWER_TERMS`; broadcasts its inputs."""
    s, h, m = np.broadcast_arrays(
        np.asarray(speed_ratio, dtype=float),
        np.asarray(level_m, dtype=float),
        np.asarray(n_running, dtype=float),
    )
    return np.stack([s**3, s**2, s, np.ones_like(s), h, s * h, m, s * m], axis=-1)


@dataclass(frozen=True)
class PowerModel:
    """Per-pump power regression ``coef`` (n_pumps, 8) with the drives' limits of the station."""

    coef: FloatArray
    rated_kw: FloatArray
    min_speed: FloatArray
    max_speed: FloatArray
    stop_frac: float
    bottom_m: float
    drives: DriveSet

    @classmethod
    def from_coef(cls, station: Station, coef: npt.ArrayLike) -> PowerModel:
        c = np.asarray(coef, dtype=float)
        if c.shape != (station.n_pumps, len(POWER_TERMS)):
            raise ValueError(f"power coefficients must have shape ({station.n_pumps}, 8), got {c.shape}")
        drives = DriveSet.from_station(station)
        return cls(
            coef=c,
            rated_kw=np.array([p.rated_power_kw for p in station.pumps]),
            min_speed=np.where(drives.is_vfd, drives.min_speed_ratio, 1.0),
            max_speed=np.where(drives.is_vfd, drives.max_speed_ratio, 1.0),
            stop_frac=station.control.power_stop_frac,
            bottom_m=station.levels.bottom_m,
            drives=drives,
        )

    def _split(self, s: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """P = a + b·h + c·m at speed ratio ``s`` (broadcast against pumps): (a, b, c) [kW, kW/m, kW]."""
        c = self.coef
        a = c[:, 0] * s**3 + c[:, 1] * s**2 + c[:, 2] * s + c[:, 3]
        return a, c[:, 4] + c[:, 5] * s, c[:, 6] + c[:, 7] * s

    def power_kw(
        self, speed_ratio: npt.ArrayLike, level_m: npt.ArrayLike, n_running: npt.ArrayLike
    ) -> FloatArray:
        """Power [kW] (n, n_pumps) at speed ratios (n, n_pumps), level (n,) [m], pumps running (n,); 0 where stopped.

        The regression over :data:`POWER_TERMS`, evaluated as the cubic in speed it is at a given
        level and pump count (Horner form: it runs every emulated step).
        """
        s = np.asarray(speed_ratio, dtype=float)
        h = np.asarray(level_m, dtype=float)[..., None]
        m = np.asarray(n_running, dtype=float)[..., None]
        c = self.coef
        p = (
            ((c[:, 0] * s + c[:, 1]) * s + c[:, 2] + c[:, 5] * h + c[:, 7] * m) * s
            + c[:, 3]
            + c[:, 4] * h
            + c[:, 6] * m
        )
        return np.where(s > 0, np.maximum(p, 0.0), 0.0)

    def from_frequency(
        self, freq_hz: npt.ArrayLike, online: npt.ArrayLike, level_m: npt.ArrayLike
    ) -> FloatArray:
        """Power [kW] drawn under frequency set-points (n, n_pumps) [Hz] at level (n,) [m]."""
        s = speed_from_frequency(freq_hz, online, self.drives)
        h = np.asarray(level_m, dtype=float)
        s = np.where((h > self.bottom_m)[..., None], s, 0.0)
        return self.power_kw(s, h, (s > 0).sum(axis=-1))

    def from_setpoint(
        self, power_frac: npt.ArrayLike, online: npt.ArrayLike, level_m: npt.ArrayLike
    ) -> FloatArray:
        """Power [kW] (n, n_pumps) drawn under power set-points (n, n_pumps) [-] at level (n,) [m]."""
        p = np.clip(np.asarray(power_frac, dtype=float), 0.0, 1.0)
        h = np.asarray(level_m, dtype=float)[..., None]
        fixed = self.min_speed == self.max_speed
        run = (
            np.asarray(online, dtype=bool) & (p >= np.where(fixed, 0.5, self.stop_frac)) & (h > self.bottom_m)
        )
        m = run.sum(axis=-1, keepdims=True)
        a0, b0, c0 = self._split(self.min_speed)
        a1, b1, c1 = self._split(self.max_speed)
        lo = np.maximum(a0 + b0 * h + c0 * m, 0.0)
        hi = np.maximum(a1 + b1 * h + c1 * m, lo)
        return np.where(run, np.minimum(np.maximum(p * self.rated_kw, lo), hi), 0.0)


def steady_mask(episodes: pd.DataFrame, station: Station, i: int) -> BoolArray:
    """Steps of ``episodes`` where pump ``i`` ran at a steady speed in range, and the steps either side too."""
    _, fcol, ocol = station.pump_columns(i)
    drive = station.pumps[i].drive
    f = episodes[fcol].to_numpy(dtype=float)
    in_range = (f >= drive.min_freq_hz - _FREQ_SLACK_HZ) & (f <= drive.max_freq_hz + _FREQ_SLACK_HZ)
    in_range &= episodes[ocol].to_numpy() > 0
    ep = episodes["episode_id"].to_numpy()
    prev = np.zeros_like(in_range)
    nxt = np.zeros_like(in_range)
    prev[1:] = in_range[:-1] & (ep[1:] == ep[:-1])
    nxt[:-1] = in_range[1:] & (ep[:-1] == ep[1:])
    return np.asarray(in_range & prev & nxt)


def power_inputs(
    episodes: pd.DataFrame, station: Station
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """Speed ratio, power [kW] (n, n_pumps), level [m] and pumps running (n,) of a grid frame."""
    rated_hz = np.array([p.drive.rated_freq_hz for p in station.pumps])
    f = np.column_stack(
        [episodes[station.pump_columns(i)[1]].to_numpy(dtype=float) for i in range(station.n_pumps)]
    )
    pw = np.column_stack(
        [episodes[station.pump_columns(i)[0]].to_numpy(dtype=float) for i in range(station.n_pumps)]
    )
    running = (f > 0).sum(axis=1).astype(float)
    return f / rated_hz, pw, episodes["level_m"].to_numpy(dtype=float), running


def fit_power(
    episodes: pd.DataFrame, station: Station, source: str = "episodes"
) -> tuple[PowerModel, dict[str, float]]:
    """Fit :class:`PowerModel` per pump on the steady-speed steps of ``episodes``; also in-sample MAE [kW]."""
    s, pw, h, m = power_inputs(episodes, station)
    coef = np.zeros((station.n_pumps, len(POWER_TERMS)))
    mae = {}
    skipped = []
    for i in range(station.n_pumps):
        online_col = station.pump_columns(i)[2]
        never_online = online_col in episodes and not bool((episodes[online_col] > 0).any())
        if not station.pumps[i].available or never_online:
            skipped.append(i)  # out of service: never runs in the data, nothing to learn
            continue
        sel = steady_mask(episodes, station, i) & np.isfinite(pw[:, i]) & np.isfinite(h)
        if sel.sum() < MIN_STEADY_STEPS:
            raise DataError(
                f"{source}: pump {i + 1} ({station.pumps[i].name}) ran at a steady speed in only "
                f"{int(sel.sum())} steps (need {MIN_STEADY_STEPS}) — its frequency→power curve cannot be "
                f"learned; check pump{i + 1}_freq_hz / pump{i + 1}_power_kw, or use more history"
            )
        design = power_design(s[sel, i], h[sel], m[sel])
        # Minimum-norm least squares: a fixed-speed pump (s ≡ 1) makes the terms collinear.
        coef[i], *_ = np.linalg.lstsq(design, pw[sel, i], rcond=None)
        mae[f"pump{i + 1}_power_mae_kw"] = float(np.abs(design @ coef[i] - pw[sel, i]).mean())
    for i in skipped:
        # An out-of-service pump takes the curve of a fitted pump of the same size, if any
        # (it is offline in every episode, so the environment never runs it).
        twins = [
            j
            for j in range(station.n_pumps)
            if j not in skipped
            and station.pumps[j].rated_power_kw == station.pumps[i].rated_power_kw
            and station.pumps[j].curve == station.pumps[i].curve
        ]
        if twins:
            coef[i] = coef[twins[0]]
    return PowerModel.from_coef(station, coef), mae


def speed_for_power(
    model: PowerModel | PhysicsPowerModel, power_kw: npt.ArrayLike, level_m: npt.ArrayLike, n_iter: int = 20
) -> FloatArray:
    """Speed ratio [-] (n, n_pumps) at which each running pump draws ``power_kw`` (n, n_pumps); 0 where stopped.

    Bisection within each drive's speed range on the (monotone) power regression, written as
    the cubic in speed it is at a given level and pump count, so each round is a few array
    operations (it runs every emulated step). For the physics model: the drives' power loop
    inverted on the identified curves (:func:`wetwell.emulator.identify.physics_outflow_m3h`).
    """
    if isinstance(model, PhysicsPowerModel):
        from wetwell.emulator.identify import physics_outflow_m3h

        return physics_outflow_m3h(model.pumps, model.drives, power_kw, level_m)[1]
    p = np.asarray(power_kw, dtype=float)
    h = np.asarray(level_m, dtype=float)[..., None]
    m = (p > 0).sum(axis=-1)[..., None]
    c = model.coef
    # P(s) = c0 s³ + c1 s² + (c2 + c5 h + c7 m) s + (c3 + c4 h + c6 m), per POWER_TERMS
    a1 = c[:, 2] + c[:, 5] * h + c[:, 7] * m
    a0 = c[:, 3] + c[:, 4] * h + c[:, 6] * m - p
    lo = np.broadcast_to(model.min_speed, p.shape).copy()
    hi = np.broadcast_to(model.max_speed, p.shape).copy()
    for _ in range(n_iter):
        mid = 0.5 * (lo + hi)
        too_much = ((c[:, 0] * mid + c[:, 1]) * mid + a1) * mid + a0 > 0
        hi = np.where(too_much, mid, hi)
        lo = np.where(too_much, lo, mid)
    return np.where(p > 0, 0.5 * (lo + hi), 0.0)


#: The physics power model never reports more than this multiple of a pump's rated power [-]
#: (a motor's service factor is 1.1–1.25; beyond 1.5 the identified curve is outside its data).
POWER_CAP_FRAC: Final = 1.5


@dataclass(frozen=True)
class PhysicsPowerModel:
    """Pump power from the identified hydraulics (``wetwell.emulator.identify``), same methods as :class:`PowerModel`.

    Electrical power of each pump at the parallel operating point of the identified curves
    (affinity laws for speed, the efficiency parabola), bounded to [0, ``POWER_CAP_FRAC`` ×
    rated] — so it is finite and monotone in speed at any speed the drive can run, also where
    the history never ran it. ``drives`` carries the minimum speed the agent may use (the
    lower of the drive's minimum and the lowest steady speed in the data).
    """

    pumps: PumpSet
    drives: DriveSet
    rated_kw: FloatArray
    min_speed: FloatArray
    max_speed: FloatArray
    stop_frac: float
    bottom_m: float
    _memo: dict[tuple[bytes, bytes], tuple[FloatArray, FloatArray]] = field(
        default_factory=dict, compare=False, repr=False
    )

    @classmethod
    def build(cls, identified_station: Station, min_speed: npt.ArrayLike) -> PhysicsPowerModel:
        """From a station whose curves are the identified ones, with the agent's minimum speed ratios."""
        d = DriveSet.from_station(identified_station)
        lo = np.where(d.is_vfd, np.asarray(min_speed, dtype=float), 1.0)
        drives = DriveSet(d.rated_freq_hz, lo, d.max_speed_ratio, d.is_vfd, d.power_stop_frac)
        return cls(
            pumps=PumpSet.from_station(identified_station),
            drives=drives,
            rated_kw=np.array([p.rated_power_kw for p in identified_station.pumps]),
            min_speed=lo,
            max_speed=np.where(d.is_vfd, d.max_speed_ratio, 1.0),
            stop_frac=identified_station.control.power_stop_frac,
            bottom_m=identified_station.levels.bottom_m,
        )

    def power_at_speed(
        self, speed_ratio: npt.ArrayLike, level_m: npt.ArrayLike, head_guess_m: npt.ArrayLike | None = None
    ) -> FloatArray:
        """Power [kW] (n, P) of pumps at speed ratios (n, P) [-] (0 = stopped) at level (n,) [m].

        Remembers the speeds and the total flow of this call (:meth:`known_flow`).
        """
        s = np.asarray(speed_ratio, dtype=float)
        h = np.asarray(level_m, dtype=float)
        one = s.ndim == 2 and s.shape[0] == 1 and h.size == 1  # one station: the scalar solver
        s1, h1 = (s[0], h.reshape(())) if one else (s, h)
        head, flows = operating_point(s1, h1, self.pumps, head_guess_m)
        p = electrical_power_kw(flows, np.asarray(head)[..., None], s1, self.pumps)
        out = np.where(s1 > 0, np.clip(p, 0.0, POWER_CAP_FRAC * self.rated_kw), 0.0)
        q = np.asarray(flows).sum(axis=-1) * 3600.0
        if one:
            out, q = out[None, :], np.atleast_1d(q)
        self._memo.clear()
        self._memo[(out.tobytes(), h.tobytes())] = (s, q)
        return out

    def known_flow(self, power_kw: FloatArray, level_m: FloatArray) -> FloatArray | None:
        """Total flow [m³/h] of the last :meth:`power_at_speed` call if it drew exactly ``power_kw`` at ``level_m``.

        A step computes power from speeds and then outflow from power; this spares the outflow
        the inversion of the power loop (which would find the same speeds to ~1e-4).
        """
        hit = self._memo.get(
            (np.asarray(power_kw, dtype=float).tobytes(), np.asarray(level_m, dtype=float).tobytes())
        )
        return None if hit is None else hit[1]

    def from_frequency(
        self, freq_hz: npt.ArrayLike, online: npt.ArrayLike, level_m: npt.ArrayLike
    ) -> FloatArray:
        """Power [kW] drawn under frequency set-points (n, P) [Hz] at level (n,) [m]."""
        s = speed_from_frequency(freq_hz, online, self.drives)
        h = np.asarray(level_m, dtype=float)
        s = np.where((h > self.bottom_m)[..., None], s, 0.0)
        return self.power_at_speed(s, h)

    def from_setpoint(
        self, power_frac: npt.ArrayLike, online: npt.ArrayLike, level_m: npt.ArrayLike
    ) -> FloatArray:
        """Power [kW] (n, P) drawn under power set-points (n, P) [-]: the drives' power loop on the identified curves."""
        frac = np.clip(np.asarray(power_frac, dtype=float), 0.0, 1.0)
        h = np.asarray(level_m, dtype=float)
        on = np.asarray(online, dtype=bool) & (h > self.bottom_m)[..., None]
        one = frac.ndim == 2 and frac.shape[0] == 1 and h.size == 1  # one station: the scalar solver
        f1, on1, h1 = (frac[0], on[0], h.reshape(())) if one else (frac, on, h)
        head = np.asarray(self.pumps.discharge_elevation_m - h1, dtype=float)
        # As the virtual station's drives: meet the set-point at the static head, then at the
        # head those speeds produce; the power drawn is at the second speeds' operating point.
        speed = speed_from_power(f1, on1, head, self.drives, self.pumps)
        head, _ = operating_point(speed, h1, self.pumps)
        speed = speed_from_power(f1, on1, head, self.drives, self.pumps)
        return self.power_at_speed(speed[None, :] if one else speed, h, head)
