"""Is the emulator fit to train on? Two checks beyond the one-step scores.

* :func:`rules_vs_record` — today's rule control driven through the emulator over the test
  episodes, beside what the record says the same control did: energy, level mean and spread,
  alarm records. A large gap means the emulator misleads a controller trained on it.
* :func:`open_loop_drift` — the emulator and the virtual station (physics of the same station
  file) driven by the same power set-points from the same level: RMS level difference after
  20, 100, 200 steps. Only meaningful when the data came from the virtual station.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

from wetwell.control.base import PumpCommand
from wetwell.control.rules import RuleController
from wetwell.emulator.episodes import EpisodeBank
from wetwell.emulator.model import Emulator
from wetwell.emulator.plant import EmulatorPlant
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
