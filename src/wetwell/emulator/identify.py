"""System identification: the station's pump and rising-main physics recovered from its SCADA history.

What is fitted (the model of ``wetwell.station.hydraulics``, which the virtual station runs):

* per pump type, the H–Q curve at rated speed ``H = H0 − k q²`` with the affinity laws for
  speed (``H0 s²``), and the efficiency parabola through the best-efficiency point
  (``bep_flow_m3s``, ``bep_efficiency``; the motor and drive efficiency of the station file is
  kept, since only the product of the two is observable from electrical power);
* for the station, the rising main: static discharge elevation ``z`` and friction ``f``
  (``H_sys = z − h + f Q²``).

Only the *total* outflow is metered, so the hydraulic parameters are fitted from the
combinations that ran: for every steady step (each pump's speed and the set of running pumps
unchanged over the step before and after) the rising main's head at the metered flow and
level gives each running pump's flow at its recorded speed; the parameters minimise the
mismatch of their sum with the metered flow (an equation-error fit: explicit and smooth,
where the output-error fit through the parallel operating point stalled on the noise of its
nested solve). Different combinations of pumps separate the
pump's own curve from the main's friction (one pump: ``k + f``; n equal pumps: ``k + n² f``),
and the level, whose coefficient is known (1 m of head per m of level), separates the
shut-off head from the static elevation. Then, with the operating point fixed, each pump's
recorded electrical power gives its efficiency parameters.

Both fits are robust least squares (``scipy.optimize.least_squares``, soft-L1 loss, scale of
about two noise widths), so storms, spikes and starts the steady mask missed do not pull the
curve. Standard errors from the Gauss–Newton covariance ``σ² (JᵀJ)⁻¹`` with σ² the robust
residual variance; they are conditional on the model form and on independent residuals
(which consecutive steps are not), so read them as lower bounds.

Pump types: pumps of the same rated power and rated frequency share one curve (a station
with pumps of two sizes has two types); ``by="pump"`` fits each pump apart.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final, Literal

import numpy as np
import numpy.typing as npt
import pandas as pd
from scipy.optimize import least_squares

from wetwell.config import Station, station_from_dict
from wetwell.errors import DataError
from wetwell.station.drives import DriveSet
from wetwell.station.hydraulics import PumpSet, electrical_power_kw, operating_point

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]
GroupBy = Literal["size", "pump"]

#: A pump's speed counts as steady when its grid frequency moves less than this over three steps [Hz].
STEADY_TOL_HZ: Final = 1.0
#: Most steady steps used by the hydraulic fit (evenly thinned beyond: the fit's cost is linear in rows).
MAX_ROWS: Final = 20_000
#: Fewest steady steps with a pump running before its type can be identified.
MIN_STEPS_PER_TYPE: Final = 30
IDENTIFIED_YAML: Final = "identified.yaml"
RESIDUALS_PNG: Final = "identify_residuals.png"


def pump_types(station: Station, by: GroupBy = "size") -> tuple[list[str], npt.NDArray[np.int64]]:
    """Type names and each pump's type index: by rated power and frequency (``"size"``) or one per pump."""
    if by == "pump":
        return [p.name for p in station.pumps], np.arange(station.n_pumps)
    keys: list[tuple[float, float]] = []
    index = []
    for p in station.pumps:
        key = (p.rated_power_kw, p.drive.rated_freq_hz)
        if key not in keys:
            keys.append(key)
        index.append(keys.index(key))
    names = [f"{kw:g} kW" for kw, _ in keys]
    return names, np.asarray(index, dtype=np.int64)


@dataclass(frozen=True)
class SteadySteps:
    """Steady steps of a grid frame: speed ratios (n, P) [-], level (n,) [m], outflow (n,) [m³/h], power (n, P) [kW]."""

    speed: FloatArray
    level_m: FloatArray
    outflow_m3h: FloatArray
    power_kw: FloatArray
    freq_hz: FloatArray

    @property
    def running(self) -> BoolArray:
        return np.asarray(self.speed > 0)


def steady_steps(episodes: pd.DataFrame, station: Station) -> SteadySteps:
    """Steps where every pump's frequency (0 when stopped) is steady over the step before and after.

    Also requires at least one pump running, finite signals and a level above ``bottom_m``
    (the dry-run protection trips pumps there). ``episodes`` is a grid frame with
    ``episode_id`` and canonical columns, sorted by episode and step.
    """
    n = station.n_pumps
    f = np.column_stack([episodes[station.pump_columns(i)[1]].to_numpy(dtype=float) for i in range(n)])
    pw = np.column_stack([episodes[station.pump_columns(i)[0]].to_numpy(dtype=float) for i in range(n)])
    lvl = episodes["level_m"].to_numpy(dtype=float)
    q = episodes["outflow_m3h"].to_numpy(dtype=float)
    ep = episodes["episode_id"].to_numpy()
    rated_hz = np.array([p.drive.rated_freq_hz for p in station.pumps])
    min_hz = np.array([p.drive.min_freq_hz for p in station.pumps])
    f = np.where(np.isfinite(f), f, np.nan)
    ok = np.isfinite(f).all(axis=1) & np.isfinite(pw).all(axis=1) & np.isfinite(lvl) & np.isfinite(q)
    # A running pump at a frequency far below its drive's range is a start or stop inside the step.
    plausible = np.all((f == 0) | (f >= 0.5 * min_hz), axis=1)
    same = np.zeros(len(ep), dtype=bool)
    if len(ep) > 2:
        d_prev = np.abs(f[1:-1] - f[:-2]).max(axis=1)
        d_next = np.abs(f[2:] - f[1:-1]).max(axis=1)
        same[1:-1] = (
            (d_prev < STEADY_TOL_HZ) & (d_next < STEADY_TOL_HZ) & (ep[:-2] == ep[1:-1]) & (ep[2:] == ep[1:-1])
        )
    sel = ok & plausible & same & (f > 0).any(axis=1) & (lvl > station.levels.bottom_m) & (q > 0)
    return SteadySteps(
        speed=np.where(f[sel] > 0, f[sel] / rated_hz, 0.0),
        level_m=lvl[sel],
        outflow_m3h=q[sel],
        power_kw=pw[sel],
        freq_hz=f[sel],
    )


@dataclass(frozen=True)
class Identified:
    """Identified parameters: per type ``shutoff_head_m``, ``k_s2_m5``, ``bep_flow_m3s``, ``bep_efficiency``;
    the main's ``discharge_elevation_m``, ``friction_s2_m5``; standard errors ``*_se`` alike."""

    type_names: list[str]
    pump_type: npt.NDArray[np.int64]
    shutoff_head_m: FloatArray
    k_s2_m5: FloatArray
    bep_flow_m3s: FloatArray
    bep_efficiency: FloatArray
    discharge_elevation_m: float
    friction_s2_m5: float
    se: dict[str, Any]
    steady_steps: int
    outflow_mae_m3h: float
    power_mae_kw: FloatArray
    min_freq_data_hz: FloatArray
    combinations: dict[str, int] = field(default_factory=dict)

    def station(self, station: Station) -> Station:
        """``station`` with its pump curves, efficiencies and rising main replaced by the identified ones."""
        data = station.model_dump(mode="json")
        for i, pump in enumerate(data["pumps"]):
            t = int(self.pump_type[i])
            pump["curve"] = {
                "shutoff_head_m": float(self.shutoff_head_m[t]),
                "k_s2_m5": float(self.k_s2_m5[t]),
            }
            pump["efficiency"] = {
                **pump["efficiency"],
                "bep_flow_m3s": float(self.bep_flow_m3s[t]),
                "bep_efficiency": float(min(self.bep_efficiency[t], 1.0)),
            }
        data["rising_main"] = {
            "discharge_elevation_m": float(self.discharge_elevation_m),
            "friction_s2_m5": float(max(self.friction_s2_m5, 0.0)),
        }
        return station_from_dict(data, "<identified>")

    def to_json(self) -> dict[str, Any]:
        return {
            "types": self.type_names,
            "pump_type": self.pump_type.tolist(),
            "shutoff_head_m": self.shutoff_head_m.tolist(),
            "k_s2_m5": self.k_s2_m5.tolist(),
            "bep_flow_m3s": self.bep_flow_m3s.tolist(),
            "bep_efficiency": self.bep_efficiency.tolist(),
            "discharge_elevation_m": self.discharge_elevation_m,
            "friction_s2_m5": self.friction_s2_m5,
            "se": self.se,
            "steady_steps": self.steady_steps,
            "outflow_mae_m3h": self.outflow_mae_m3h,
            "power_mae_kw": self.power_mae_kw.tolist(),
            "min_freq_data_hz": self.min_freq_data_hz.tolist(),
            "combinations": self.combinations,
        }

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> Identified:
        return cls(
            type_names=list(d["types"]),
            pump_type=np.asarray(d["pump_type"], dtype=np.int64),
            shutoff_head_m=np.asarray(d["shutoff_head_m"], dtype=float),
            k_s2_m5=np.asarray(d["k_s2_m5"], dtype=float),
            bep_flow_m3s=np.asarray(d["bep_flow_m3s"], dtype=float),
            bep_efficiency=np.asarray(d["bep_efficiency"], dtype=float),
            discharge_elevation_m=float(d["discharge_elevation_m"]),
            friction_s2_m5=float(d["friction_s2_m5"]),
            se=dict(d["se"]),
            steady_steps=int(d["steady_steps"]),
            outflow_mae_m3h=float(d["outflow_mae_m3h"]),
            power_mae_kw=np.asarray(d["power_mae_kw"], dtype=float),
            min_freq_data_hz=np.asarray(d["min_freq_data_hz"], dtype=float),
            combinations=dict(d.get("combinations", {})),
        )


def _pumpset(
    base: PumpSet, pump_type: npt.NDArray[np.int64], h0: FloatArray, k: FloatArray, z: float, f: float
) -> PumpSet:
    return PumpSet(
        shutoff_head_m=h0[pump_type],
        k_s2_m5=k[pump_type],
        bep_flow_m3s=base.bep_flow_m3s,
        bep_efficiency=base.bep_efficiency,
        motor_drive_efficiency=base.motor_drive_efficiency,
        rated_power_kw=base.rated_power_kw,
        discharge_elevation_m=z,
        friction_s2_m5=f,
    )


def _se(res: Any) -> FloatArray:
    """Standard errors of a ``least_squares`` result: sqrt(diag(σ² (JᵀJ)⁻¹)), σ² = 2·cost / (m − n)."""
    m, n = res.jac.shape
    sigma2 = 2.0 * res.cost / max(m - n, 1)
    cov = np.linalg.pinv(res.jac.T @ res.jac) * sigma2
    return np.sqrt(np.maximum(np.diag(cov), 0.0))


def _start_values(steps: SteadySteps, ptype: npt.NDArray[np.int64], n_types: int) -> FloatArray:
    """Start of the hydraulic fit: linear least squares on the steps where the running pumps share one type and speed.

    There each of the n running pumps delivers Q/n, so the balance of heads
    ``H0 s² − k (Q/n)² = z − h + f Q²`` is linear in (H0, k, z, f). Returned as the fit's
    parameter vector ``[z, ln f, ln(H0 − z)…, ln k…]``; types with no such step start from
    the others' mean.
    """
    run = steps.running
    n = run.sum(axis=1)
    q = steps.outflow_m3h / 3600.0
    s_run = np.where(run, steps.speed, np.nan)
    same_speed = (np.nanmax(s_run, axis=1) - np.nanmin(s_run, axis=1)) < 0.01
    t_run = np.where(run, ptype[None, :], -1)
    t_row = t_run.max(axis=1)
    same_type = np.all((t_run == -1) | (t_run == t_row[:, None]), axis=1)
    sel = same_speed & same_type
    s = np.nanmax(s_run, axis=1)
    cols = []
    for t in range(n_types):
        on = sel & (t_row == t)
        cols += [np.where(on, s**2, 0.0), np.where(on, -((q / n) ** 2), 0.0)]
    design = np.column_stack([*cols, -np.ones_like(q), -(q**2)])[sel]
    coef, *_ = np.linalg.lstsq(design, -steps.level_m[sel], rcond=None)
    h0, k = coef[0 : 2 * n_types : 2], coef[1 : 2 * n_types : 2]
    z, f = float(coef[-2]), float(coef[-1])
    seen = np.array([np.any(sel & (t_row == t)) for t in range(n_types)])
    good = seen & (k > 0) & (h0 > z)
    if not good.any():  # nothing usable: a generic start (shut-off 30 % above the lift)
        z = float(np.median(steps.level_m)) + 5.0
        q_one = float(np.median(q / np.maximum(n, 1)))
        h0, k, good = (
            np.full(n_types, 1.3 * z),
            np.full(n_types, 0.3 * z / max(q_one, 1e-3) ** 2),
            np.ones(n_types, bool),
        )
    h0 = np.where(good, h0, h0[good].mean())
    k = np.where(good, k, k[good].mean())
    f = max(f, 1e-3 * float(k.mean()))
    return np.concatenate([[z, np.log(f)], np.log(h0 - z), np.log(k)])


def identify(
    episodes: pd.DataFrame, station: Station, *, by: GroupBy = "size", source: str = "episodes"
) -> Identified:
    """Fit the pump curves, efficiencies and rising main of ``station`` from a grid frame (one split).

    ``episodes``: grid rows with ``episode_id`` and canonical columns (the training episodes).
    The station file's curves and rising main are not used, not even as start values: the fit
    starts from values derived from the data, so what it reports is the data's.
    """
    steps = steady_steps(episodes.sort_values(["episode_id", "step"]), station)
    names, ptype = pump_types(station, by)
    n_types = len(names)
    for t, name in enumerate(names):
        got = int(steps.running[:, ptype == t].any(axis=1).sum())
        if got < MIN_STEPS_PER_TYPE:
            raise DataError(
                f"{source}: pump type {name!r} ran at a steady speed in {got} steps (need {MIN_STEPS_PER_TYPE}); "
                "its curve cannot be identified — use more history or check the pumpN_freq_hz columns"
            )
    if len(steps.level_m) > MAX_ROWS:
        keep = np.linspace(0, len(steps.level_m) - 1, MAX_ROWS).astype(int)
        steps = SteadySteps(
            *(getattr(steps, a)[keep] for a in ("speed", "level_m", "outflow_m3h", "power_kw", "freq_hz"))
        )
    run = steps.running
    base = PumpSet.from_station(station)
    q_meas = steps.outflow_m3h / 3600.0  # [m³/s]
    scale_q = max(0.02 * float(np.median(q_meas)), 1e-4)  # ~ the flow meter's noise width

    # Parameters in log space for the positive ones (shut-off excess over z, k, f) keep the search physical.
    x0 = _start_values(steps, ptype, n_types)

    def unpack(x: FloatArray) -> tuple[float, float, FloatArray, FloatArray]:
        z = float(x[0])
        return z, float(np.exp(x[1])), z + np.exp(x[2 : 2 + n_types]), np.exp(x[2 + n_types :])

    def resid(x: FloatArray) -> FloatArray:
        # Equation error: the main's head at the metered flow, then each running pump's flow at
        # that head; their sum against the meter. Smooth and explicit (no nested operating-point
        # solve, whose tolerance would make finite differences noisy).
        z, f, h0, k = unpack(x)
        head = z - steps.level_m + f * q_meas**2
        surplus = h0[ptype] * steps.speed**2 - head[:, None]
        q_i = np.sqrt(np.maximum(surplus, 0.0) / k[ptype]) * run
        return np.asarray((q_i.sum(axis=-1) - q_meas) / scale_q)

    # A narrow history (few combinations, a short range of flows) leaves the static head, the
    # friction and the shut-off heads nearly collinear, and the fit can stall far from the data
    # (the tunnel station with its storms cut, docs/emulator.md). So it also starts from the
    # data's start with the friction a tenth and ten times as large, and keeps the best fit.
    fits = []
    for df in (0.0, np.log(0.1), np.log(10.0)):
        start = x0.copy()
        start[1] += df
        fits.append(least_squares(resid, start, loss="soft_l1", f_scale=2.0, max_nfev=500))
    hyd = min(fits, key=lambda r: float(r.cost))
    z, f, h0, k = unpack(hyd.x)
    se_x = _se(hyd)
    # Back to natural units by the delta method.
    se = {
        "discharge_elevation_m": float(se_x[0]),
        "friction_s2_m5": float(f * se_x[1]),
        "shutoff_head_m": [float(np.hypot(se_x[0], (h0[t] - z) * se_x[2 + t])) for t in range(n_types)],
        "k_s2_m5": [float(k[t] * se_x[2 + n_types + t]) for t in range(n_types)],
    }
    pumps = _pumpset(base, ptype, h0, k, z, f)
    head, flows = operating_point(steps.speed, steps.level_m, pumps)
    q_mae = float(np.abs(flows.sum(axis=-1) - q_meas).mean() * 3600.0)

    # Efficiency per type from each running pump's electrical power at the identified operating point.
    qbep = np.zeros(n_types)
    eta = np.zeros(n_types)
    se_q: list[float] = []
    se_eta: list[float] = []
    se["bep_flow_m3s"], se["bep_efficiency"] = se_q, se_eta
    power_mae = np.full(station.n_pumps, np.nan)
    for t in range(n_types):
        cols = np.flatnonzero(ptype == t)
        r, c = np.nonzero(run[:, cols])
        c = cols[c]
        q_i, s_i, h_i, p_i = flows[r, c], steps.speed[r, c], head[r], steps.power_kw[r, c]
        q_typ = max(float(np.median(q_i / s_i)), 1e-3 * float(np.median(q_meas)), 1e-6)
        scale_p = max(0.02 * float(np.median(p_i)), 0.1)
        md = base.motor_drive_efficiency[c]

        def resid_p(x: FloatArray, q_i=q_i, s_i=s_i, h_i=h_i, p_i=p_i, md=md, scale_p=scale_p) -> FloatArray:
            ps = PumpSet(
                shutoff_head_m=np.zeros(1),
                k_s2_m5=np.ones(1),
                bep_flow_m3s=np.array([np.exp(x[0])]),
                bep_efficiency=np.array([np.exp(x[1])]),
                motor_drive_efficiency=md,
                rated_power_kw=np.ones(1),
                discharge_elevation_m=0.0,
                friction_s2_m5=0.0,
            )
            return np.asarray((electrical_power_kw(q_i, h_i, s_i, ps) - p_i) / scale_p)

        # Bounded: with the floor of the efficiency parabola only q_bep / η is seen, and the two
        # would drift together (an efficiency of 0 or 3); η within [0.2, 0.95], q_bep within
        # 1/5 … 5 times the pumps' typical flow at rated speed.
        bounds = (np.log([0.2 * q_typ, 0.2]), np.log([5.0 * q_typ, 0.95]))
        eff = least_squares(
            resid_p, np.log([q_typ, 0.7]), loss="soft_l1", f_scale=2.0, max_nfev=200, bounds=bounds
        )
        qbep[t], eta[t] = np.exp(eff.x)
        se_e = _se(eff)
        se_q.append(float(qbep[t] * se_e[0]))
        se_eta.append(float(eta[t] * se_e[1]))
    fitted = PumpSet(
        shutoff_head_m=pumps.shutoff_head_m,
        k_s2_m5=pumps.k_s2_m5,
        bep_flow_m3s=qbep[ptype],
        bep_efficiency=eta[ptype],
        motor_drive_efficiency=base.motor_drive_efficiency,
        rated_power_kw=base.rated_power_kw,
        discharge_elevation_m=z,
        friction_s2_m5=f,
    )
    p_pred = electrical_power_kw(flows, head[:, None], steps.speed, fitted)
    for i in range(station.n_pumps):
        on = run[:, i]
        if on.any():
            power_mae[i] = float(np.abs(p_pred[on, i] - steps.power_kw[on, i]).mean())
    min_freq = np.array(
        [
            float(steps.freq_hz[run[:, i], i].min()) if run[:, i].any() else np.nan
            for i in range(station.n_pumps)
        ]
    )
    combos: dict[str, int] = {}
    for key, count in zip(*np.unique(run.astype(int), axis=0, return_counts=True), strict=True):
        combos["".join(map(str, key))] = int(count)
    return Identified(
        type_names=names,
        pump_type=ptype,
        shutoff_head_m=h0,
        k_s2_m5=k,
        bep_flow_m3s=qbep,
        bep_efficiency=eta,
        discharge_elevation_m=z,
        friction_s2_m5=f,
        se=se,
        steady_steps=int(len(steps.level_m)),
        outflow_mae_m3h=q_mae,
        power_mae_kw=power_mae,
        min_freq_data_hz=min_freq,
        combinations=combos,
    )


def station_section_yaml(ident: Identified, station: Station, source: str) -> str:
    """The identified parameters as a station-file section (``pumps:`` curves and efficiencies, ``rising_main:``).

    Values carry their standard errors as comments; paste into the station file to replace
    datasheet values, or diff against them.
    """
    se = ident.se
    lines = [
        f"# Identified from {source} ({ident.steady_steps} steady steps) by `wetwell emulator identify`.",
        f"# Pump types: {', '.join(ident.type_names)}; ± one standard error (a lower bound: residuals",
        "# of consecutive steps are correlated). motor_drive_efficiency is the station file's.",
        "rising_main:",
        f"  discharge_elevation_m: {ident.discharge_elevation_m:.4g}   # ± {se['discharge_elevation_m']:.2g}",
        f"  friction_s2_m5: {ident.friction_s2_m5:.4g}   # ± {se['friction_s2_m5']:.2g}",
        "pumps:",
    ]
    for i, pump in enumerate(station.pumps):
        t = int(ident.pump_type[i])
        lines += [
            f"  - name: {pump.name}   # type {ident.type_names[t]}",
            f"    curve: {{shutoff_head_m: {ident.shutoff_head_m[t]:.4g}, k_s2_m5: {ident.k_s2_m5[t]:.4g}}}"
            f"   # ± {se['shutoff_head_m'][t]:.2g}, ± {se['k_s2_m5'][t]:.2g}",
            f"    efficiency: {{bep_flow_m3s: {ident.bep_flow_m3s[t]:.4g}, bep_efficiency: {ident.bep_efficiency[t]:.4g}}}"
            f"   # ± {se['bep_flow_m3s'][t]:.2g}, ± {se['bep_efficiency'][t]:.2g}",
        ]
    return "\n".join(lines) + "\n"


def physics_outflow_m3h(
    pumps: PumpSet, drives: DriveSet, power_kw: npt.ArrayLike, level_m: npt.ArrayLike, rounds: int = 3
) -> tuple[FloatArray, FloatArray]:
    """Total outflow [m³/h] (n,) and speeds (n, P) of pumps drawing ``power_kw`` (n, P) [kW] at ``level_m`` (n,) [m].

    The inverse of the drive's power loop: the speed at which each running pump draws its
    power at the common head, refined ``rounds`` times against the operating point (the head
    depends on every pump's flow). Speeds stay within the drives' ranges. A pump counts as
    running above ``ACTIVE_FRAC`` of rated power (``wetwell.emulator.outflow``).
    """
    from wetwell.emulator.outflow import ACTIVE_FRAC
    from wetwell.station.drives import speed_from_power

    p = np.asarray(power_kw, dtype=float)
    h = np.asarray(level_m, dtype=float)
    if p.ndim == 2 and p.shape[0] == 1 and h.size == 1:  # one station (a plant's step): the scalar solver
        q1, s1 = physics_outflow_m3h(pumps, drives, p[0], h.reshape(()), rounds)
        return np.atleast_1d(q1), s1[None, :]
    active = p > ACTIVE_FRAC * pumps.rated_power_kw
    # Fixed-speed pumps run at rated speed whatever they draw; VFDs never stop on a small draw.
    frac = np.where(active, np.where(drives.is_vfd, np.maximum(p / pumps.rated_power_kw, 1e-9), 1.0), 0.0)
    loop = DriveSet(drives.rated_freq_hz, drives.min_speed_ratio, drives.max_speed_ratio, drives.is_vfd, 0.0)
    head = np.asarray(pumps.discharge_elevation_m - h, dtype=float)
    speed = np.zeros_like(p)
    for _ in range(rounds):
        speed = speed_from_power(np.minimum(frac, 1.0), active, head, loop, pumps)
        head, _ = operating_point(speed, h, pumps, head)
    _, flows = operating_point(speed, h, pumps, head)
    return np.asarray(flows.sum(axis=-1) * 3600.0), speed


def write_identified(ident: Identified, station: Station, out_dir: str | Path, source: str) -> Path:
    """Write ``identified.yaml`` into ``out_dir``; returns its path."""
    path = Path(out_dir) / IDENTIFIED_YAML
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(station_section_yaml(ident, station, source))
    return path


def plot_residuals(ident: Identified, station: Station, episodes: pd.DataFrame, path: Path) -> None:
    """Residuals of the identified physics on steady steps: outflow vs metered flow, power vs speed per pump."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    steps = steady_steps(episodes.sort_values(["episode_id", "step"]), station)
    ps = PumpSet.from_station(ident.station(station))
    head, flows = operating_point(steps.speed, steps.level_m, ps)
    p_pred = electrical_power_kw(flows, head[:, None], steps.speed, ps)
    fig, axes = plt.subplots(1, 2, figsize=(12, 4))
    q = steps.outflow_m3h
    axes[0].scatter(q, flows.sum(axis=-1) * 3600.0 - q, s=2, c=steps.running.sum(axis=1), cmap="viridis")
    axes[0].axhline(0, c="k", lw=0.8)
    axes[0].set_xlabel("metered outflow [m³/h]")
    axes[0].set_ylabel("identified − metered [m³/h]")
    axes[0].set_title("outflow (colour: pumps running)")
    for i in range(station.n_pumps):
        on = steps.running[:, i]
        axes[1].scatter(
            steps.freq_hz[on, i], p_pred[on, i] - steps.power_kw[on, i], s=2, label=station.pumps[i].name
        )
    axes[1].axhline(0, c="k", lw=0.8)
    axes[1].set_xlabel("frequency [Hz]")
    axes[1].set_ylabel("identified − metered power [kW]")
    axes[1].set_title("power per pump")
    axes[1].legend(markerscale=4, fontsize=7, loc="upper right")
    fig.suptitle(f"{station.name}: identified physics on the training episodes' steady steps")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
