"""The outflow limit (``outflow_max_m3h``) kept by the rules and the supervisor, checked from the log.

The reckoning the tests judge by is independent of :class:`~wetwell.control.outflow.OutflowCap`:
the virtual station's own integration of each step (its substeps, its drives' power loop) gives
the outflow the plant delivered, and the command log gives which pumps a minimum run held.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from tests.control.cleanout_helpers import Recorder
from wetwell.config import Station, default_station_path, load_station
from wetwell.control.base import Controller, Observation, PumpCommand
from wetwell.control.rules import RuleController
from wetwell.control.safety import SafetyLimits, SafetySupervisor
from wetwell.station.hydraulics import PumpSet, operating_point
from wetwell.station.intake import generate_intake
from wetwell.station.plant import VirtualStation
from wetwell.station.simulate import run_closed_loop

CAP_M3H = 11000.0  # below the day's peak intake (11,900 m³/h) and the rules' uncapped peak outflow


def _station(cap: float | None = CAP_M3H, limits: bool = True) -> Station:
    st = load_station(default_station_path().parent / ("default_motors.yaml" if limits else "default.yaml"))
    return st.model_copy(update={"outflow_max_m3h": cap})


def _run(
    st: Station, controller: Controller, days: float = 1.0, seed: int = 3
) -> tuple[pd.DataFrame, np.ndarray]:
    n = int(days * 86400 / st.step_s)
    start = pd.Timestamp("2024-01-15")
    q = generate_intake(st.virtual.intake, start, n, st.step_s, np.random.default_rng(seed))["inflow_m3h"]
    traj = run_closed_loop(
        VirtualStation(st),
        controller,
        q.to_numpy(),
        np.ones((n, st.n_pumps), dtype=bool),
        st.levels.setpoint_m,
        start_utc=start.tz_localize("UTC"),
    )
    level_start = np.r_[st.levels.setpoint_m, traj["level_m"].to_numpy()[:-1]]
    return traj, level_start


def _held_by_min_run(st: Station, traj: pd.DataFrame) -> np.ndarray:
    """(N,) steps at which every running pump had run less than its minimum (from the power log)."""
    power = traj[[st.pump_columns(i)[0] for i in range(st.n_pumps)]].to_numpy()
    run = power > 0
    min_run = np.array([p.limits.min_run_s for p in st.pumps]) / st.step_s
    held = np.zeros(len(traj), dtype=bool)
    age = np.zeros(st.n_pumps)
    for k in range(len(traj)):
        # the run's length before step k (steps), as the limiter counts it
        if k > 0:
            age = np.where(run[k - 1], age + 1, 0)
        running_before = run[k - 1] if k > 0 else np.zeros(st.n_pumps, dtype=bool)
        held[k] = bool(running_before.any()) and bool(np.all(age[running_before] < min_run[running_before]))
    return held


def _vfds_at_minimum(st: Station, traj: pd.DataFrame) -> np.ndarray:
    """(N,) steps at which every running variable-speed pump was commanded at its minimum frequency."""
    cmd = traj[[f"pump{i + 1}_command" for i in range(st.n_pumps)]].to_numpy()
    vfd = st.is_vfd
    f_min = np.array([p.drive.min_freq_hz for p in st.pumps])
    on = (cmd > 0) & vfd[None, :]
    return np.all(~on | (cmd <= f_min[None, :] + 1e-6), axis=1)


def test_the_rules_keep_the_outflow_under_the_cap_below_the_alarm() -> None:
    free, _ = _run(_station(cap=None), RuleController())
    assert free["outflow_m3h"].max() > CAP_M3H * 1.05, (
        "without the cap the rules exceed it: the test can fail"
    )

    st = _station()
    traj, level_start = _run(st, RuleController())
    out = traj["outflow_m3h"].to_numpy()
    capped_zone = level_start < st.levels.alarm_m
    above = capped_zone & (out > CAP_M3H + 1e-9)
    # The only exception: all at their minimum and nothing allowed to stop (motor limits beat the cap).
    excused = _vfds_at_minimum(st, traj) & _held_by_min_run(st, traj)
    assert not np.any(above & ~excused), np.flatnonzero(above & ~excused)[:10]
    assert np.count_nonzero(above) <= 0.01 * len(traj)
    # The cap binds: many steps within 1 % under it (the rules pump at the plant's limit), and
    # above the alarm the cap is lifted (overflow protection first) on this stormy day.
    assert np.count_nonzero(capped_zone & (out > 0.99 * CAP_M3H)) > 20
    assert np.any(~capped_zone & (out > CAP_M3H)), "above the alarm the pumps may exceed the cap"


def test_the_commanded_frequencies_reckoned_by_hand_stay_under_the_cap() -> None:
    """The rules' logged frequencies, put through the pump curves at the step's start level."""
    st = _station()
    traj, level_start = _run(st, RuleController(), days=0.5)
    pumps = PumpSet.from_station(st)
    cmd = traj[[f"pump{i + 1}_command" for i in range(st.n_pumps)]].to_numpy()
    rated = np.array([p.drive.rated_freq_hz for p in st.pumps])
    excused = _vfds_at_minimum(st, traj) & _held_by_min_run(st, traj)
    checked = 0
    for k in np.flatnonzero((level_start < st.levels.alarm_m) & ~excused):
        speed = np.where(cmd[k] > 0, np.where(st.is_vfd, cmd[k] / rated, 1.0), 0.0)
        _, flows = operating_point(speed, float(level_start[k]), pumps)
        assert flows.sum() * 3600.0 <= CAP_M3H + 1e-6, k
        checked += 1
    assert checked > 100


class FullPower:
    """A policy that runs every pump flat out (power set-points of 1)."""

    def reset(self, station: Station) -> None:
        self.n = station.n_pumps

    def act(self, obs: Observation) -> PumpCommand:
        return PumpCommand(power_frac=np.ones(self.n))


@pytest.mark.parametrize("limits", [True, False], ids=["motor_limits", "no_motor_limits"])
def test_the_supervisor_cuts_a_policy_to_the_cap_and_names_it(limits: bool) -> None:
    st = _station(limits=limits)
    raw, _ = _run(st, FullPower(), days=0.5)
    assert raw["outflow_m3h"].max() > CAP_M3H * 1.2  # flat out, the policy breaks the limit
    rec = Recorder(SafetySupervisor(FullPower(), RuleController(), SafetyLimits()))
    traj, level_start = _run(st, rec, days=0.5)
    out = traj["outflow_m3h"].to_numpy()
    zone = level_start < st.levels.alarm_m
    above = zone & (out > CAP_M3H + 1e-9)
    excused = _held_by_min_run(st, traj) if limits else np.zeros(len(traj), dtype=bool)
    assert not np.any(above & ~excused), np.flatnonzero(above & ~excused)[:10]
    named = [i for i, d in enumerate(rec.decisions) if any(x.startswith("outflow_max:") for x in d.limited)]
    assert len(named) > 20
    # a named cut is a step whose policy (not the fallback) command was cut, below the alarm
    assert all(zone[i] for i in named)
    # each name gives the reckoned outflow before the cut, above the cap
    first = next(x for x in rec.decisions[named[0]].limited if x.startswith("outflow_max:"))
    before = float(first.split(":")[1].split(">")[0])
    assert before > CAP_M3H


def test_the_cap_on_the_fifteen_minute_tunnel() -> None:
    """The tunnel: a 15-min step (the level moves further within a step), pumps of two sizes."""
    cap = 20000.0  # between the tunnel's 95th percentile of intake and its rules' peak outflow
    st = load_station(default_station_path().parent / "tunnel.yaml")
    free, _ = _run(st, RuleController(), days=3.0)
    assert free["outflow_m3h"].max() > cap * 1.2
    st = st.model_copy(update={"outflow_max_m3h": cap})
    traj, level_start = _run(st, RuleController(), days=3.0)
    out = traj["outflow_m3h"].to_numpy()
    zone = level_start < st.levels.alarm_m
    assert not np.any(zone & (out > cap + 1e-9)), np.flatnonzero(zone & (out > cap + 1e-9))
    assert np.count_nonzero(zone & (out > 0.98 * cap)) >= 3
