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
