"""Quality checks: physical ranges from the station, frozen sensors, spikes, unit mistakes."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from wetwell.data.quality import (
    QualityRules,
    check_level_unit,
    physical_ranges,
    quality_mask,
    spike_mask,
)
from wetwell.data.source import Source
from wetwell.errors import DataError

SRC = Source("scada.csv", "csv")


def test_ranges_follow_the_station(station):
    r = physical_ranges(station)
    assert r["level_m"] == (0.0, pytest.approx(8.0 * 1.25))
    # Run-out flow of a pump: H = H0 - k q² = 0 at q = sqrt(H0 / k) [m³/s]; all pumps, twice that.
    runout = sum(np.sqrt(p.curve.shutoff_head_m / p.curve.k_s2_m5) for p in station.pumps) * 3600
    assert r["inflow_m3h"][1] == pytest.approx(2 * runout)
    assert r["pump1_power_kw"] == (0.0, pytest.approx(1.2 * 110))
    assert r["pump5_freq_hz"] == (0.0, pytest.approx(1.1 * 50))


def _noisy(n, seed=0, level=6.0, sd=0.01):
    return level + sd * np.random.default_rng(seed).standard_normal(n)


# The frozen-sensor rule has its own tests: tests/data/test_stuck.py.


def test_a_spike_is_masked_and_a_step_change_is_not():
    t = np.arange(300) * 120.0
    v = _noisy(300)
    v[100] += 1.5  # out and straight back
    v[200:] += 1.5  # a real step: stays up
    mask = spike_mask(t, v, 8.0)
    assert np.flatnonzero(mask).tolist() == [100]


def test_counts_partition_the_records_and_negative_flows_are_out_of_range(station):
    n = 400
    t = np.arange(n) * 120.0
    inflow = 7000 + 200 * np.random.default_rng(2).standard_normal(n)
    inflow[10:15] = -50.0  # negative: out of range
    inflow[20] = np.nan  # empty cell
    inflow[30] = np.nan  # text cell
    inflow[200] = 30000.0  # spike
    inflow[300:330] = 7100.0  # stuck for an hour
    bad_text = np.zeros(n, dtype=bool)
    bad_text[30] = True
    cleaned, report = quality_mask(
        t, {"inflow_m3h": inflow}, {"inflow_m3h": bad_text}, {"inflow_m3h": ("Q_in", "l/s")}, station
    )
    q = report["inflow_m3h"]
    assert (q.missing, q.unparsable, q.out_of_range, q.stuck, q.spikes) == (1, 1, 5, 30, 1)
    assert q.valid == n - 38 == int(np.isfinite(cleaned["inflow_m3h"]).sum())
    assert np.isnan(cleaned["inflow_m3h"][[10, 20, 30, 200, 300]]).all()


@settings(max_examples=60, deadline=None)
@given(st.lists(st.one_of(st.floats(-100, 100), st.just(float("nan"))), min_size=1, max_size=200))
def test_classes_always_partition_the_records(station, values):
    v = np.array(values)
    t = np.arange(v.size) * 60.0
    text = np.zeros(v.size, dtype=bool)
    _, report = quality_mask(t, {"level_m": v}, {"level_m": text}, {"level_m": ("L", "m")}, station)
    q = report["level_m"]
    assert q.missing + q.unparsable + q.out_of_range + q.stuck + q.spikes + q.valid == v.size


def test_a_level_in_cm_stops_with_the_fix(station):
    level = _noisy(2000)
    level[1040:1352] = _noisy(312, seed=3, level=620.0, sd=5.0)  # a stretch recorded in cm
    positions = np.arange(2000)
    with pytest.raises(DataError) as err:
        check_level_unit(level, positions, station, SRC, "m")
    msg = str(err.value)
    assert "312 values above 24 m" in msg and "scada.csv lines 1042-1353" in msg
    assert "set scada.columns.level_m.unit: cm" in msg


def test_a_few_equal_sentinels_are_left_to_the_range_check(station):
    level = _noisy(100)
    level[[5, 50, 70]] = 9999.0
    check_level_unit(level, np.arange(100), station, SRC, "m")  # no error: masked out of range later


def test_a_level_declared_in_cm_that_is_in_metres_stops(station):
    with pytest.raises(DataError, match="is the column in m"):
        check_level_unit(_noisy(100) * 0.01, np.arange(100), station, SRC, "cm", QualityRules())


def test_spike_size_is_set_in_the_station_file(station, station_with):
    t = np.arange(300) * 120.0
    v = _noisy(300)
    v[150] += 0.5  # 50 σ of the noise: out and straight back
    sources = {"level_m": ("L", "m")}
    _, default = quality_mask(t, {"level_m": v}, {}, sources, station)
    assert default["level_m"].spikes == 1
    lenient = station_with({"spike_z": 1000.0})
    assert QualityRules.from_station(lenient).spike_z == 1000.0
    _, report = quality_mask(t, {"level_m": v}, {}, sources, lenient)
    assert report["level_m"].spikes == 0
