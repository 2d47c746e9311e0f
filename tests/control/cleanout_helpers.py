"""Helpers for the supervisor's clean-out tests: a policy that holds the level high, a closed
loop on the virtual station that keeps every :class:`Decision`."""

from __future__ import annotations

import numpy as np
import pandas as pd

from wetwell.config import Station, default_station_path, load_station
from wetwell.control.base import Observation, PumpCommand
from wetwell.control.safety import Decision, SafetySupervisor
from wetwell.evaluate.kpis import EpisodeResult
from wetwell.station.intake import generate_intake
from wetwell.station.plant import VirtualStation
from wetwell.station.simulate import run_closed_loop

START = pd.Timestamp("2024-01-15", tz="UTC")  # a Monday in winter (Lisbon = UTC)


def station(name: str) -> Station:
    return load_station(default_station_path().parent / name)


class HoldHigh:
    """A policy that holds the level high and never pumps down on its own: every online VFD
    runs, at one power share rising with the level above ``target_m`` (from ``min_share``), and
    the fixed-speed pumps run above ``target_m + 0.35`` m."""

    def __init__(self, target_m: float = 6.3, gain_per_m: float = 0.8, min_share: float = 0.3) -> None:
        self.target_m, self.gain_per_m, self.min_share = target_m, gain_per_m, min_share

    def reset(self, station: Station) -> None:
        self._vfd = station.is_vfd

    def act(self, obs: Observation) -> PumpCommand:
        share = float(np.clip(0.5 + self.gain_per_m * (obs.level_m - self.target_m), self.min_share, 1.0))
        fixed = 1.0 if obs.level_m > self.target_m + 0.35 else 0.0
        return PumpCommand(power_frac=np.where(self._vfd, share, fixed) * np.asarray(obs.online, dtype=float))


class OwnCleanout(HoldHigh):
    """The same policy claiming to run its own clean-outs: a supervisor leaves it be."""

    does_cleanout = True


class JitterHigh:
    """Every online pump at one power share from the level's distance above ``target_m``, plus
    a seeded random share each step: it exercises the supervisor's paths (guard, rate limits,
    motor limits). Its decisions on a station without ``cleanout:`` are the reference of
    ``data/supervisor_no_cleanout.json`` (do not change it)."""

    def __init__(
        self, target_m: float = 6.6, gain_per_m: float = 0.6, jitter: float = 0.0, seed: int = 0
    ) -> None:
        self.target_m, self.gain_per_m, self.jitter, self.seed = target_m, gain_per_m, jitter, seed

    def reset(self, station: Station) -> None:
        self._n = station.n_pumps
        self._rng = np.random.default_rng(self.seed)

    def act(self, obs: Observation) -> PumpCommand:
        share = 0.45 + self.gain_per_m * (obs.level_m - self.target_m)
        frac = np.full(self._n, share)
        if self.jitter:
            frac = frac + self.jitter * self._rng.standard_normal(self._n)
        frac = np.where(frac < 0.25, 0.0, np.clip(frac, 0.0, 1.0))
        return PumpCommand(power_frac=frac * np.asarray(obs.online, dtype=float))


class Recorder:
    """The supervisor in a closed loop, keeping every step's Decision."""

    def __init__(self, supervisor: SafetySupervisor) -> None:
        self.supervisor = supervisor
        self.decisions: list[Decision] = []

    def reset(self, station: Station) -> None:
        self.supervisor.reset(station)
        self.decisions = []

    def act(self, obs: Observation) -> PumpCommand:
        d = self.supervisor.decide(obs)
        self.decisions.append(d)
        return d.command


def intake(st: Station, days: float, seed: int) -> np.ndarray:
    n = int(round(days * 86400 / st.step_s))
    q = generate_intake(st.virtual.intake, START.tz_localize(None), n, st.step_s, np.random.default_rng(seed))
    return q["inflow_m3h"].to_numpy()


def run(st: Station, controller, days: float = 2.0, seed: int = 3) -> pd.DataFrame:
    """``days`` of ``controller`` on the virtual station from :data:`START`, all pumps online."""
    q = intake(st, days, seed)
    return run_closed_loop(
        VirtualStation(st),
        controller,
        q,
        np.ones((q.size, st.n_pumps), dtype=bool),
        st.levels.setpoint_m,
        start_utc=START,
    )


def episode_result(st: Station, traj: pd.DataFrame) -> EpisodeResult:
    """A closed-loop run from the set-point at ``START`` as the KPIs read it (all pumps online)."""
    power = traj[[st.pump_columns(i)[0] for i in range(st.n_pumps)]].to_numpy()
    return EpisodeResult(
        level_m=np.r_[st.levels.setpoint_m, traj["level_m"].to_numpy()],
        energy_kwh=traj["energy_kwh"].to_numpy(),
        outflow_m3h=traj["outflow_m3h"].to_numpy(),
        power_kw=power,
        overflow_m3=None,
        start_utc=START,
        online=np.ones(power.shape, dtype=bool),
    )
