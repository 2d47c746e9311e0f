"""Is the emulator fit to train on? Two checks beyond the one-step scores.

* :func:`rules_vs_record` — today's rule control driven through the emulator over the test
  episodes, beside what the record says the same control did: energy, level mean and spread,
  alarm records. A large gap means the emulator misleads a controller trained on it.
* :func:`open_loop_drift` — the emulator and the virtual station (physics of the same station
  file) driven by the same power set-points from the same level: RMS level difference after
  20, 100, 200 steps. Only meaningful when the data came from the virtual station.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final

import numpy as np
import numpy.typing as npt
import pandas as pd

from wetwell.config import Station
from wetwell.control.base import PumpCommand
from wetwell.control.rules import RuleController
from wetwell.emulator.episodes import EpisodeBank
from wetwell.emulator.model import Emulator
from wetwell.emulator.plant import EmulatorPlant
from wetwell.errors import ModelError
from wetwell.station.plant import VirtualStation
from wetwell.station.simulate import run_closed_loop

FloatArray = npt.NDArray[np.float64]


def _stats(level_m: FloatArray, energy_kwh: float, alarm_m: float) -> dict[str, float]:
    return {
        "energy_kwh": float(energy_kwh),
        "level_mean_m": float(np.mean(level_m)),
        "level_std_m": float(np.std(level_m)),
        "alarm_records": int(np.count_nonzero(level_m > alarm_m)),
        "steps": int(level_m.size),
    }


def rules_vs_record(emulator: Emulator, bank: EpisodeBank) -> dict[str, Any]:
    """Rule control on the emulator over every episode of ``bank`` vs the record of those episodes.

    Each episode starts from its recorded level; the emulated level after step k is compared
    with the recorded level of step k+1, so both cover the same ``length − 1`` steps.
    """
    st = emulator.station
    dt_h = st.step_s / 3600.0
    emu_levels, rec_levels = [], []
    emu_energy = rec_energy = 0.0
    for s, n in zip(bank.start, bank.length, strict=True):
        rows = slice(int(s), int(s + n))
        frame = run_closed_loop(
            EmulatorPlant(emulator),
            RuleController(),
            bank.inflow_m3h[rows][:-1],
            bank.online[rows][:-1],
            float(bank.level_m[s]),
        )
        emu_levels.append(frame["level_m"].to_numpy())
        emu_energy += float(frame["energy_kwh"].sum())
        rec_levels.append(bank.level_m[rows][1:])
        rec_energy += float(bank.power_kw[rows][:-1].sum()) * dt_h
    alarm = st.levels.alarm_m
    emu = _stats(np.concatenate(emu_levels), emu_energy, alarm)
    rec = _stats(np.concatenate(rec_levels), rec_energy, alarm)
    return {
        "episodes": int(bank.n_episodes),
        "record": rec,
        "emulator": emu,
        "energy_gap_frac": (emu["energy_kwh"] - rec["energy_kwh"]) / rec["energy_kwh"]
        if rec["energy_kwh"]
        else float("nan"),
        "level_mean_gap_m": emu["level_mean_m"] - rec["level_mean_m"],
    }


def open_loop_drift(
    emulator: Emulator, bank: EpisodeBank, horizons: tuple[int, ...] = (20, 100, 200), max_windows: int = 40
) -> dict[str, Any]:
    """RMS level difference [m] between emulator and virtual station after each horizon [steps].

    Windows of ``max(horizons)`` steps tile the episodes of ``bank`` (at most ``max_windows``);
    in each, both plants start at the recorded level and receive the recorded power as power
    set-points (fraction of rated), the recorded intake and availability.
    """
    st = emulator.station
    rated = emulator.rated_kw
    span = max(horizons)
    starts = [
        int(s + k)
        for s, n in zip(bank.start, bank.length, strict=True)
        for k in range(0, int(n) - span, span)
    ]
    starts = starts[:max_windows]
    diff = np.zeros((len(starts), span))
    physics = VirtualStation(st)
    plant = EmulatorPlant(emulator)
    for w, s in enumerate(starts):
        on0 = bank.online[s]
        physics.reset(float(bank.level_m[s]), on0)
        plant.reset(float(bank.level_m[s]), on0)
        for k in range(span):
            j = s + k
            cmd = PumpCommand(power_frac=np.clip(bank.power_kw[j] / rated, 0.0, 1.0))
            a = physics.step(cmd, float(bank.inflow_m3h[j]), bank.online[j])
            b = plant.step(cmd, float(bank.inflow_m3h[j]), bank.online[j])
            diff[w, k] = b.level_m - a.level_m
    out: dict[str, Any] = {"windows": len(starts)}
    for h in horizons:
        out[f"level_rms_m_at_{h}"] = float(np.sqrt(np.mean(diff[:, h - 1] ** 2))) if starts else float("nan")
    return out


# ---------------------------------------------------------------- training envelope and fitness

#: Thresholds past which the emulator is reported unfit to train on (``emulator.json`` → ``fitness``).
FITNESS_THRESHOLDS: Final[dict[str, float]] = {
    "energy_gap_frac": 0.05,  # |rules on the emulator − record| / record energy
    "level_mean_gap_m": 0.2,  # |level mean of the rules on the emulator − record| [m]
    "drift_m_at_200": 0.5,  # open-loop level RMS difference after 200 steps [m]
    "outside_envelope_frac": 0.2,  # share of test steps with an input outside the training envelope
}


@dataclass(frozen=True)
class Envelope:
    """What the training steps covered: outflow and level ranges [m³/h, m], per pump speed range [Hz], combinations."""

    outflow_m3h: tuple[float, float]
    level_m: tuple[float, float]
    freq_hz: list[tuple[float, float]]
    combinations: list[str]

    @classmethod
    def of(cls, frame: pd.DataFrame, station: Station) -> Envelope:
        """The envelope of a grid frame's steps (canonical columns)."""
        f = _freqs(frame, station)
        run = f > 0
        freq = [
            (float(f[run[:, i], i].min()), float(f[run[:, i], i].max())) if run[:, i].any() else (0.0, 0.0)
            for i in range(station.n_pumps)
        ]
        q = frame["outflow_m3h"].to_numpy(dtype=float)
        h = frame["level_m"].to_numpy(dtype=float)
        return cls(
            outflow_m3h=(float(np.nanmin(q)), float(np.nanmax(q))),
            level_m=(float(np.nanmin(h)), float(np.nanmax(h))),
            freq_hz=freq,
            combinations=sorted(set(_combos(run))),
        )

    def outside(self, frame: pd.DataFrame, station: Station) -> dict[str, float]:
        """Share of ``frame``'s steps outside the envelope, per input and any of them [-]."""
        f = _freqs(frame, station)
        run = f > 0
        q = frame["outflow_m3h"].to_numpy(dtype=float)
        h = frame["level_m"].to_numpy(dtype=float)
        lo = np.array([a for a, _ in self.freq_hz])
        hi = np.array([b for _, b in self.freq_hz])
        out = {
            "outflow": (q < self.outflow_m3h[0]) | (q > self.outflow_m3h[1]),
            "level": (h < self.level_m[0]) | (h > self.level_m[1]),
            "speed": np.any(run & ((f < lo - 0.5) | (f > hi + 0.5)), axis=1),
            "combination": ~np.isin(np.asarray(_combos(run)), self.combinations),
        }
        share = {k: float(v.mean()) if len(v) else 0.0 for k, v in out.items()}
        share["any"] = float(np.logical_or.reduce(list(out.values())).mean()) if len(q) else 0.0
        return share

    def to_json(self) -> dict[str, Any]:
        return {
            "outflow_m3h": list(self.outflow_m3h),
            "level_m": list(self.level_m),
            "freq_hz": [list(r) for r in self.freq_hz],
            "combinations": self.combinations,
        }


def _freqs(frame: pd.DataFrame, station: Station) -> FloatArray:
    cols = [station.pump_columns(i)[1] for i in range(station.n_pumps)]
    return np.nan_to_num(frame[cols].to_numpy(dtype=float))


def _combos(run: npt.NDArray[np.bool_]) -> list[str]:
    """Each row's running pumps as a string of 0/1 (pump order of the station file)."""
    return ["".join("1" if r else "0" for r in row) for row in run]


def fitness(scores: dict[str, Any], thresholds: dict[str, float] | None = None) -> dict[str, Any]:
    """The fitness checks of an emulator's scores: each value, its threshold, ``ok``; ``fit`` when all pass.

    Checks that have no value in ``scores`` (e.g. no drift run) are listed with ``value: null``
    and do not fail. A residual booster that collapsed to one leaf fails ``outflow_booster``.
    """
    th = {**FITNESS_THRESHOLDS, **(thresholds or {})}
    rv = scores.get("rules_vs_record") or {}
    drift = scores.get("open_loop_drift") or {}
    env = scores.get("outside_envelope") or {}
    values = {
        "energy_gap_frac": abs(rv["energy_gap_frac"]) if "energy_gap_frac" in rv else None,
        "level_mean_gap_m": abs(rv["level_mean_gap_m"]) if "level_mean_gap_m" in rv else None,
        "drift_m_at_200": drift.get("level_rms_m_at_200"),
        "outside_envelope_frac": env.get("any"),
    }
    checks = []
    for name, value in values.items():
        ok = value is None or not np.isfinite(value) or value <= th[name]
        checks.append({"check": name, "value": value, "threshold": th[name], "ok": bool(ok)})
    one = bool(scores.get("outflow_booster_one_leaf", False))
    checks.append(
        {
            "check": "outflow_booster",
            "value": "one leaf" if one else "splits",
            "threshold": None,
            "ok": not one,
        }
    )
    return {"fit": all(c["ok"] for c in checks), "checks": checks}


def unfit_message(fit: dict[str, Any]) -> str:
    """One line per failed check, for the CLI's warning."""
    lines = []
    for c in fit["checks"]:
        if not c["ok"]:
            v = c["value"]
            shown = f"{v:.3g}" if isinstance(v, float) else str(v)
            lines.append(f"{c['check']} = {shown} (threshold {c['threshold']})")
    return "; ".join(lines)


def require_fit(model_dir: str | Path, accept_unfit: bool = False) -> dict[str, Any] | None:
    """Refuse an emulator whose ``emulator.json`` says it is not fit, unless ``accept_unfit``.

    Returns the fitness section (``None`` for an emulator fitted before the checks existed,
    which passes: there is nothing to judge it by). Raises :class:`ModelError` naming the
    failed checks and the way out.
    """
    path = Path(model_dir) / "emulator.json"
    if not path.is_file():
        return None
    try:
        scores = json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise ModelError(f"{path}: not valid JSON ({err}); refit the emulator") from None
    fit = scores.get("fitness")
    if fit is None or fit.get("fit", True) or accept_unfit:
        return fit
    raise ModelError(
        f"{path}: the emulator is not fit to train on ({unfit_message(fit)}); refit it on more or better "
        "history (`wetwell emulator fit`), or pass --accept-unfit to train on it anyway"
    )
