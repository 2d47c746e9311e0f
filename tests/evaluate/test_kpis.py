"""The evaluation figures against hand-counted examples."""

from __future__ import annotations

import numpy as np
import pytest

from wetwell.evaluate.kpis import (
    EpisodeResult,
    alarm_events,
    figures,
    pump_starts,
    quartiles,
    saving_captured,
)


def test_alarm_events_count_entries_and_a_start_above():
    assert alarm_events([6.0, 7.3, 7.4, 7.0, 7.25, 6.0], 7.2) == 2
    assert alarm_events([7.3, 7.0, 7.3], 7.2) == 2  # the start above counts as an entry
    assert alarm_events([], 7.2) == 0


def test_pump_starts():
    p = np.array([[0, 0], [50, 0], [50, 40], [0, 40], [60, 40]], dtype=float)
    assert pump_starts(p) == 3


def test_figures_by_hand(station):
    step_h = station.step_s / 3600
    ep = EpisodeResult(
        level_m=np.array([7.3, 7.1, 8.0, 6.0]),
        energy_kwh=np.array([2.0, 3.0, 1.0]),
        outflow_m3h=np.array([100.0, 200.0, 300.0]),
        power_kw=np.array([[1, 0, 0, 0, 0], [1, 1, 0, 0, 0], [0, 1, 0, 0, 0]], dtype=float),
        overflow_m3=np.array([0.0, 5.0, 0.0]),
    )
    f = figures(station, [ep])
    assert f["alarm_records"] == 2 and f["alarm_events"] == 2 and f["unavoidable_alarms"] == 1
    assert f["overflow_records"] == 1 and f["overflow_m3"] == 5.0
    assert f["energy_mwh"] == pytest.approx(0.006)
    assert f["kwh_per_m3"] == pytest.approx(6.0 / (600 * step_h))
    assert f["level_mean_m"] == pytest.approx(7.1)
    assert f["starts_per_day"] == pytest.approx(1 / (3 * step_h / 24))
    assert f["dry_records"] == 0 and f["fallback_steps"] is None and f["takeovers_per_day"] is None
    # The tank (600 m², prismatic) ends 1.3 m lower than it started: 780 m³ pumped ahead.
    assert f["stored_change_m3"] == pytest.approx(-780.0)
    assert f["energy_corrected_mwh"] == pytest.approx((6.0 - 780.0 * f["kwh_per_m3"]) / 1000)


def test_dry_running_and_takeovers_by_hand(station):
    step_h = station.step_s / 3600
    lo = station.levels.band_low_m
    ep = EpisodeResult(
        level_m=np.array([lo + 0.1, lo - 0.1, lo - 0.2, lo + 0.1, lo - 0.1]),
        energy_kwh=np.ones(4),
        outflow_m3h=np.full(4, 100.0),
        power_kw=np.zeros((4, station.n_pumps)),
        overflow_m3=None,
        fallback=np.array([True, False, True, True]),
    )
    f = figures(station, [ep])
    assert f["dry_records"] == 3 and f["dry_events"] == 2
    assert f["fallback_steps"] == 3
    assert f["takeovers_per_day"] == pytest.approx(2 / (4 * step_h / 24))
    # No water left over: the corrected energy equals the raw one.
    ep2 = EpisodeResult(ep.level_m[[0, 1, 0]], np.ones(2), np.full(2, 100.0), np.zeros((2, 5)), None)
    f2 = figures(station, [ep2])
    assert f2["stored_change_m3"] == 0 and f2["energy_corrected_mwh"] == f2["energy_mwh"]


def test_saving_captured_and_quartiles():
    assert saving_captured(90.0, 100.0, 80.0) == pytest.approx(0.5)
    assert saving_captured(100.0, 100.0, 100.0) is None
    q = quartiles([1, 2, 3, 4, 5])
    assert (q["q25"], q["q50"], q["q75"]) == (2.0, 3.0, 4.0)


def test_money_figures_by_hand(station):
    from wetwell.config import load_station
    from wetwell.evaluate.kpis import MONEY_FIGURES, money_figures

    motors = load_station("stations/default_motors.yaml")
    dt_s = motors.step_s
    # P1 runs steps 1-5 (10 min), rests 6-8 (6 min), runs 9-10 (4 min); P2 runs 0-1 (cut by the start).
    run = np.zeros((12, 5), dtype=bool)
    run[1:6, 0] = True
    run[9:11, 0] = True
    run[0:2, 1] = True
    power = run * 100.0
    level = np.r_[6.0, np.linspace(5.0, 3.5, 6), np.linspace(4.0, 6.0, 6)]  # reaches 3.5 m once
    ep = EpisodeResult(
        level_m=level,
        energy_kwh=power.sum(axis=1) * dt_s / 3600,
        outflow_m3h=np.full(12, 1000.0),
        power_kw=power,
        overflow_m3=None,
        price_per_kwh=np.r_[np.full(6, 0.08), np.full(6, 0.16)],
    )
    f = money_figures(motors, [ep])
    assert set(f) == set(MONEY_FIGURES)
    e = ep.energy_kwh
    assert f["cost"] == pytest.approx(0.08 * e[:6].sum() + 0.16 * e[6:].sum())
    assert f["cost_per_m3"] == pytest.approx(f["cost"] / (12 * 1000.0 * dt_s / 3600))
    days = 12 * dt_s / 86400
    assert f["starts_per_pump_day_max"] == pytest.approx(2 / days)  # P1 started at steps 1 and 9
    assert f["starts_per_pump_day_mean"] == pytest.approx(2 / days / 5)
    assert f["worst_hour_starts"] == 2
    assert f["shortest_run_s"] == 2 * dt_s and f["shortest_rest_s"] == 3 * dt_s
    # P1-P4 are one type (7 steps vs 2 vs 0 vs 0), P5 alone: spread 7 steps.
    assert f["run_hour_spread_h"] == pytest.approx(7 * dt_s / 3600)
    assert f["cleanouts_done"] == 1 and f["cleanouts_missed"] == 0
    # Limits 600 s: P1's restart after a 360-s rest and its 240-s second run break one each; its
    # first run of 600 s, P2's stop (its start lies before the log) and the starts per hour do not.
    assert f["limit_violations"] == 2
    assert f["outflow_limit_steps"] is None
    plain = money_figures(
        station, [EpisodeResult(ep.level_m, ep.energy_kwh, ep.outflow_m3h, ep.power_kw, None)]
    )
    assert plain["cost"] is None and plain["cleanouts_done"] is None and plain["limit_violations"] == 0


def test_cleanouts_missed_counts_whole_periods_without_one():
    from wetwell.config import load_station
    from wetwell.evaluate.kpis import money_figures

    motors = load_station("stations/default_motors.yaml")
    n = int(3 * 86400 / motors.step_s)  # three days, never below 3.5 m
    ep = EpisodeResult(np.full(n + 1, 6.0), np.zeros(n), np.zeros(n), np.zeros((n, 5)), None)
    f = money_figures(motors, [ep])
    assert f["cleanouts_done"] == 0 and f["cleanouts_missed"] == 3
