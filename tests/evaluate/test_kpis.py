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


def test_saving_captured_and_quartiles():
    assert saving_captured(90.0, 100.0, 80.0) == pytest.approx(0.5)
    assert saving_captured(100.0, 100.0, 100.0) is None
    q = quartiles([1, 2, 3, 4, 5])
    assert (q["q25"], q["q50"], q["q75"]) == (2.0, 3.0, 4.0)
