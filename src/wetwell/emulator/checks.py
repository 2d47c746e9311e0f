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
from pathlib import Path
from typing import Any, Final

import numpy as np
import numpy.typing as npt
import pandas as pd

from wetwell.control.base import PumpCommand
from wetwell.control.rules import RuleController
from wetwell.emulator.envelope import Envelope as Envelope  # re-exported: the fitness checks use it
from wetwell.emulator.envelope import frame_freqs, shares
from wetwell.emulator.episodes import EpisodeBank
from wetwell.emulator.model import Emulator
from wetwell.emulator.plant import EmulatorPlant
from wetwell.emulator.power import speed_for_power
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


def envelope_masks(
    emulator: Emulator,
    level_m: npt.ArrayLike,
    power_kw: npt.ArrayLike,
    outflow_m3h: npt.ArrayLike | None = None,
    freq_hz: npt.ArrayLike | None = None,
) -> dict[str, npt.NDArray[np.bool_]]:
    """Per visited step (n,): whether each input lies outside ``emulator``'s training envelope, and ``any``.

    A step is the emulator's input state: the level at its start ``level_m`` (n,) [m], the
    power each pump drew ``power_kw`` (n, n_pumps) [kW], the outflow ``outflow_m3h`` (n,)
    [m³/h] (default: the emulator's own for that power and level) and the frequencies
    ``freq_hz`` (n, n_pumps) [Hz] (default: the speed at which the emulator's power model
    draws that power). Raises :class:`ModelError` for an emulator saved without an envelope.
    """
    env = emulator.envelope
    if env is None:
        raise ModelError(
            f"emulator of {emulator.station.name!r} has no training envelope (fitted before issue 15); "
            "refit it with `wetwell emulator fit`"
        )
    h = np.asarray(level_m, dtype=float).reshape(-1)
    p = np.asarray(power_kw, dtype=float).reshape(h.size, -1)
    q = emulator.outflow_m3h(p, h) if outflow_m3h is None else np.asarray(outflow_m3h, dtype=float)
    if freq_hz is None:
        f = speed_for_power(emulator.power, p, h) * emulator.power.drives.rated_freq_hz
    else:
        f = np.asarray(freq_hz, dtype=float)
    return env.masks(f, h, q)


def envelope_share(
    emulator: Emulator,
    level_m: npt.ArrayLike,
    power_kw: npt.ArrayLike,
    outflow_m3h: npt.ArrayLike | None = None,
    freq_hz: npt.ArrayLike | None = None,
) -> dict[str, float]:
    """Share [-] of the steps an emulator run visited outside its training envelope: per input, ``any``, ``steps``.

    Arguments as :func:`envelope_masks`. For a ``run_closed_loop`` frame on the emulator use
    :func:`run_envelope_share`; for training, :class:`EnvelopeWatch`.
    """
    return shares(envelope_masks(emulator, level_m, power_kw, outflow_m3h, freq_hz))


def run_envelope_share(emulator: Emulator, frame: pd.DataFrame, initial_level_m: float) -> dict[str, float]:
    """:func:`envelope_share` of one ``run_closed_loop`` frame on ``emulator`` (an evaluation scenario's episode).

    The frame's rows hold the end-of-step level, so a step's level is the row before's (the
    first step's: ``initial_level_m``); power, frequency and outflow are the step's own.
    """
    st = emulator.station
    level_end = frame["level_m"].to_numpy(dtype=float)
    level = np.concatenate([[float(initial_level_m)], level_end[:-1]])
    power = frame[[st.pump_columns(i)[0] for i in range(st.n_pumps)]].to_numpy(dtype=float)
    return envelope_share(
        emulator, level, power, frame["outflow_m3h"].to_numpy(dtype=float), frame_freqs(frame, st)
    )


class EnvelopeWatch:
    """A batched training environment that also counts the steps it visits outside the emulator's envelope.

    Wraps a :class:`wetwell.emulator.env.BatchedWetWellEnv` (same ``BatchedEnv`` contract:
    every call and attribute is the wrapped env's) and, every ``every``-th step, checks each
    slot's step — the level at its start, the power drawn, the outflow — against the
    training envelope (:func:`envelope_masks`; the speeds cost one inversion of the power
    loop, hence the sampling). :meth:`share` gives the shares so far: what ``wetwell train``
    reports for the training episodes.
    """

    def __init__(self, env: Any, every: int = 10) -> None:
        if every < 1:
            raise ValueError(f"every must be at least 1, got {every}")
        self.env, self.every = env, every
        self.emulator: Emulator = env.core.emulator
        self._counts: dict[str, int] = {}
        self._steps = self._checked = 0

    def __getattr__(self, name: str) -> Any:
        if name == "env" or name.startswith("__"):  # not yet set (unpickling): no recursion
            raise AttributeError(name)
        return getattr(self.env, name)

    def step(self, action: npt.NDArray[np.floating]) -> Any:
        check = self._steps % self.every == 0
        level = self.env.core.level_m.copy() if check else None
        out = self.env.step(action)
        self._steps += 1
        if level is not None:
            info = out[4]
            # The power drawn this step, from the observation reached before any auto-reset
            # (a restarted slot's set-points are cleared in the core).
            setpoint = np.asarray(info["final_obs"], dtype=float)[:, self.env.layout.slices["setpoint"]]
            power = setpoint * self.emulator.rated_kw
            m = envelope_masks(self.emulator, level, power, info["outflow_m3h"])
            for k, v in m.items():
                self._counts[k] = self._counts.get(k, 0) + int(np.count_nonzero(v))
            self._checked += len(level)
        return out

    def share(self) -> dict[str, float]:
        """Share [-] of the checked slot-steps outside the envelope, per input and ``any``; ``steps`` checked."""
        n = self._checked
        out: dict[str, float] = {k: (c / n if n else 0.0) for k, c in self._counts.items()}
        out["steps"] = n
        return out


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
