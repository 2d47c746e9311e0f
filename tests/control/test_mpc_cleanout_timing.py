"""MPC places its clean-out at the cheapest start it sees in the window (``begin_pumpdown``),
checked from the plant's own level log, the price file and the tariff's local time reckoned by
hand (zoneinfo), against MPC's own commands and cost before the change
(``data/mpc_cleanout_before.json``, :mod:`tests.control.mpc_cleanout_cases`)."""

from __future__ import annotations

import json
from datetime import timedelta
from pathlib import Path
from zoneinfo import ZoneInfo

import numpy as np
import pandas as pd
import pytest

from tests.control.mpc_cleanout_cases import (
    BEFORE,
    START,
    H,
    Night,
    day_ahead_station,
    night,
    two_rate_station,
)
from wetwell.config import Station
from wetwell.control.base import Observation
from wetwell.control.cleanout import CleanoutClock, window_steps
from wetwell.control.constrained import hold_steps
from wetwell.control.limits import violations
from wetwell.control.mpc import ModelPredictiveController, price_steps_wanted
from wetwell.evaluate.kpis import EpisodeResult, money_figures
from wetwell.station.plant import PhysicsStepModel


def _local_hour_prices(st: Station) -> dict[pd.Timestamp, float]:
    """The price file's hourly prices [EUR/kWh] by local (Lisbon) hour, read with pandas alone."""
    assert st.tariff is not None and st.tariff.series is not None
    frame = pd.read_csv(st.tariff.series.file)
    zone = ZoneInfo(st.tariff.timezone)
    return {
        pd.Timestamp(t).tz_convert(zone): p / 1000.0
        for t, p in zip(frame["timestamp"], frame["price_eur_per_mwh"], strict=True)
    }


def _reaches(r: Night) -> list[pd.Timestamp]:
    """Local end time of the first record at the clean-out level in each local window [a, b)."""
    st, c = r.station, r.station.cleanout
    assert c is not None and c.window_h is not None and st.tariff is not None
    zone = ZoneInfo(st.tariff.timezone)
    level = r.traj["level_m"].to_numpy()
    ends = [(START + timedelta(seconds=(k + 1) * st.step_s)).tz_convert(zone) for k in range(level.size)]
    out, seen = [], set()
    for k, t in enumerate(ends):
        hour = t.hour + t.minute / 60
        if (
            c.window_h[0] <= hour < c.window_h[1]
            and level[k] <= c.level_m + c.tolerance_m
            and t.date() not in seen
        ):
            seen.add(t.date())
            out.append(t)
    return out


def _result(r: Night) -> EpisodeResult:
    st = r.station
    power = r.traj[[st.pump_columns(i)[0] for i in range(st.n_pumps)]].to_numpy()
    return EpisodeResult(
        level_m=np.r_[st.levels.setpoint_m, r.traj["level_m"].to_numpy()],
        energy_kwh=r.traj["energy_kwh"].to_numpy(),
        outflow_m3h=r.traj["outflow_m3h"].to_numpy(),
        power_kw=power,
        overflow_m3=None,
        start_utc=START,
        online=np.ones(power.shape, dtype=bool),
    )


def _checks(r: Night, windows: int) -> None:
    """Every clean-out made, no motor limit broken (MPC's own commands and the plant's pumps)."""
    st = r.station
    figures = money_figures(st, [_result(r)])
    assert figures["cleanouts_missed"] == 0 and figures["cleanouts_done"] >= windows
    assert len(_reaches(r)) == windows
    online = np.ones(r.commands.shape, dtype=bool)
    assert sum(violations(st, r.commands > 0, online).values()) == 0
    running = r.traj[[st.pump_columns(i)[0] for i in range(st.n_pumps)]].to_numpy() > 0
    assert sum(violations(st, running, online).values()) == 0
    assert r.traj["level_m"].min() >= st.levels.band_low_m


@pytest.fixture(scope="module")
def before() -> dict[str, dict]:
    return json.loads(BEFORE.read_text())


@pytest.fixture(scope="module")
def day_ahead(tmp_path_factory: pytest.TempPathFactory) -> Station:
    return day_ahead_station(Path(tmp_path_factory.mktemp("prices")))


def test_the_window_s_steps_and_what_is_left_of_it(day_ahead: Station) -> None:
    assert window_steps(day_ahead) == 150  # 4 h + an hour for DST, at 2 min
    assert price_steps_wanted(day_ahead, H) == H + 150
    assert price_steps_wanted(day_ahead.model_copy(update={"cleanout": None}), H) == H
    clock = CleanoutClock(day_ahead)
    n = day_ahead.n_pumps

    def obs(utc: str) -> Observation:
        z = np.zeros(n)
        return Observation(0, 6.0, 3000.0, np.ones(n, dtype=bool), z, z, time_utc=pd.Timestamp(utc))

    # Lisbon = UTC in January: a step starting at 02:00 ends at 02:02, the last to end inside
    # [02:00, 06:00) starts at 05:56 — 118 steps after the first
    assert clock.steps_left(obs("2024-01-15 02:00Z")) == 118
    assert clock.steps_left(obs("2024-01-15 05:56Z")) == 0
    assert clock.steps_left(obs("2024-01-15 05:58Z")) == -1
    # summer (UTC+1): the window 02:00-06:00 local is 01:00-05:00 UTC
    assert clock.steps_left(obs("2024-07-15 01:00Z")) == 118
    assert clock.steps_left(obs("2024-07-15 04:58Z")) == -1
    assert (
        clock.steps_left(Observation(0, 6.0, 3000.0, np.ones(n, dtype=bool), np.zeros(n), np.zeros(n)))
        is None
    )


def test_the_pump_down_time_is_the_physics_at_full_power(day_ahead: Station) -> None:
    """:meth:`pumpdown_steps` against a hand-stepped tank: every pump at its fullest, the
    forecast's highest row as the intake."""
    mpc = ModelPredictiveController(PhysicsStepModel(day_ahead), limits_station=day_ahead)
    mpc.reset(day_ahead)
    n = day_ahead.n_pumps
    fc = np.array([np.full(H, 2000.0), np.full(H, 3000.0), np.full(H, 4000.0)])
    obs = Observation(0, 6.0, 3500.0, np.ones(n, dtype=bool), np.zeros(n), np.zeros(n), forecast_m3h=fc)
    steps = mpc.pumpdown_steps(obs, 200)
    assert steps is not None
    # by hand: the physics' outflow with every pump at rated power, level by level
    model = PhysicsStepModel(day_ahead)
    level, k = 6.0, 0
    c = day_ahead.cleanout
    assert c is not None
    while level > c.level_m + c.tolerance_m - mpc.dp.level_step_m and k < 200:
        q, _ = model.outflow_power(np.array([level]), np.ones((1, n)), np.ones(n, dtype=bool))
        q_in = 3500.0 if k == 0 else 4000.0
        level = float(model.next_level(np.array([[level]]), q_in, q)[0, 0])
        k += 1
    assert abs(steps - k) <= 1  # the plan's tables interpolate the 5-cm grid
    assert mpc.pumpdown_steps(obs, steps - 2) is None


def test_with_the_window_s_prices_it_pumps_down_in_the_cheapest_hour(day_ahead: Station, before) -> None:
    hourly = _local_hour_prices(day_ahead)
    c = day_ahead.cleanout
    assert c is not None and c.window_h is not None
    window = [t for t in hourly if t.date() == pd.Timestamp("2024-01-15").date() and 2 <= t.hour < 6]
    cheapest = min(window, key=lambda t: hourly[t])
    assert cheapest.hour == 4 and hourly[cheapest] < 0.8 * hourly[window[0]]  # not the first hour
    r = night(day_ahead, prices_ahead=price_steps_wanted(day_ahead, H))
    _checks(r, windows=1)
    (reach,) = _reaches(r)
    assert cheapest <= reach < cheapest + pd.Timedelta(hours=1)
    # the pump-down: the level falls from at least 1 m above the clean-out level to it inside the
    # cheap hour (it did not start in the dearer hours before)
    level = r.traj["level_m"].to_numpy()
    zone = ZoneInfo("Europe/Lisbon")
    end_local = [
        (START + timedelta(seconds=(k + 1) * day_ahead.step_s)).tz_convert(zone) for k in range(level.size)
    ]
    at_hour = next(k for k, t in enumerate(end_local) if t >= cheapest)
    assert level[at_hour] >= c.level_m + 1.0
    # before, it pumped down at the window's opening; now it costs less, on the same night
    old = before["day_ahead"]
    assert r.cost < old["cost"]
    print(f"day-ahead night: {r.cost:.2f} EUR against {old['cost']:.2f} before; reached {reach}")


def test_with_only_the_plan_s_prices_it_is_the_mpc_of_before(day_ahead: Station, before) -> None:
    """Seeing no start beyond its plan, it begins when the clean-out falls due: move for move the
    MPC of before the change."""
    r = night(day_ahead)
    np.testing.assert_allclose(r.commands, np.array(before["day_ahead"]["commands"]), rtol=0, atol=1e-12)
    assert _reaches(r)[0].hour == 2


def test_a_flat_night_rate_keeps_the_clean_out_where_it_was(before) -> None:
    """The two-rate tariff prices the whole window at the night rate: no later start is cheaper,
    so with the window's prices in view it begins when due, as before, and costs the same."""
    st = two_rate_station()
    r = night(st, prices_ahead=price_steps_wanted(st, H))
    _checks(r, windows=1)
    old = before["two_rate"]
    np.testing.assert_allclose(r.commands, np.array(old["commands"]), rtol=0, atol=1e-12)
    assert r.cost == pytest.approx(old["cost"], rel=1e-12)


def test_at_a_15_min_step_every_clean_out_is_made(tmp_path: Path) -> None:
    """``control.step_s: 900``: the limits hold no combination longer than a step (hold 1), MPC
    still plans the clean-outs itself (the constrained DP with a hold of one step; its 21-step
    plan spans the whole window, so the deadline is the window's close): two nights, each
    clean-out inside its window, no limit broken."""
    st = day_ahead_station(tmp_path, step_s=900.0)
    assert hold_steps(st) == 1
    assert ModelPredictiveController(PhysicsStepModel(st), limits_station=st).does_cleanout
    r = night(st, prices_ahead=price_steps_wanted(st, H), hours=33.0)
    _checks(r, windows=2)
