"""The one frozen-sensor rule (wetwell.data.stuck), as the ingest applies it and the service does."""

from __future__ import annotations

import numpy as np
import pytest

from wetwell.data.quality import quality_mask
from wetwell.data.stuck import StuckRule, flat_runs, meter_at_limit, near_limits, noise_sigma

RULE = StuckRule(min_s=1800.0, min_records=5, noise_frac=0.1)


def _noisy(n: int, seed: int = 0, level: float = 6.0, sd: float = 0.01) -> np.ndarray:
    return level + sd * np.random.default_rng(seed).standard_normal(n)


def test_noise_sigma_recovers_the_noise_of_white_noise() -> None:
    # Δ² of white noise with σ has variance 6σ²; the estimate divides it back out, and a smooth ramp has none.
    assert noise_sigma(_noisy(20_000, sd=0.05)) == pytest.approx(0.05, rel=0.03)
    assert noise_sigma(np.full(100, 3.0)) == 0.0
    assert noise_sigma(np.linspace(0.0, 5.0, 100)) < 1e-9


def test_a_flat_lined_level_is_stuck_only_past_the_threshold() -> None:
    t = np.arange(200) * 120.0
    v = _noisy(200)
    v[50:71] = 6.3  # 21 records = 40 min flat
    v[100:110] = 6.4  # 10 records = 18 min flat: a quiet spell, not a frozen probe
    assert np.flatnonzero(flat_runs(t, v, RULE)).tolist() == list(range(50, 71))


def test_tolerance_follows_the_noise() -> None:
    """A noisy probe that keeps jittering by a hundredth of its noise is frozen; at its noise it is not."""
    t = np.arange(300) * 120.0
    v = _noisy(300, sd=0.05)
    v[100:140] = 6.2 + 0.0005 * np.random.default_rng(3).standard_normal(40)  # 1 % of σ: frozen
    v[200:240] = 6.2 + 0.05 * np.random.default_rng(4).standard_normal(40)  # σ: alive
    assert np.flatnonzero(flat_runs(t, v, RULE)).tolist() == list(range(100, 140))


def test_a_sensor_stuck_for_most_of_the_file_is_flagged() -> None:
    """No exemption for signals that repeat often (the old rule skipped them above 50 % repeats)."""
    t = np.arange(500) * 120.0
    v = _noisy(500)
    v[50:450] = 5.5  # 80 % of the file
    assert np.flatnonzero(flat_runs(t, v, RULE)).tolist() == list(range(50, 450))


def test_two_alternating_values_are_stuck() -> None:
    t = np.arange(200) * 120.0
    v = _noisy(200)
    v[60:100] = np.where(np.arange(40) % 2 == 0, 6.30, 6.31)  # the last bit flickers
    got = np.flatnonzero(flat_runs(t, v, RULE))
    assert set(range(61, 100)) <= set(got.tolist()) <= set(range(60, 100))


def test_thresholds_scale_with_the_step() -> None:
    """At hourly steps 30 min is one record: a run must still span min_records records."""
    t = np.arange(100) * 3600.0
    v = _noisy(100)
    v[20:24] = 6.3  # 4 records = 3 h: fewer than 5 records, not stuck
    v[60:66] = 6.3  # 6 records: stuck
    assert np.flatnonzero(flat_runs(t, v, RULE)).tolist() == list(range(60, 66))


def test_a_run_at_a_declared_limit_is_not_stuck() -> None:
    t = np.arange(300) * 120.0
    q = 9000 + 300 * np.random.default_rng(5).standard_normal(300)
    q[100:160] = 14_400.0  # the inlet works' cap during a storm
    q[200:240] = 9100.0  # frozen at an ordinary value
    limit = near_limits(q, [14_400.0], 0.0)
    assert np.flatnonzero(flat_runs(t, q, RULE, at_limit=limit)).tolist() == list(range(200, 240))


def test_meter_at_limit_needs_level_and_outflow_moving() -> None:
    n = 200
    t = np.arange(n) * 120.0
    q = 9000 + 300 * np.random.default_rng(6).standard_normal(n)
    q[50:100] = 12_000.0  # a meter pinned at an undeclared range end
    q[150:190] = 8000.0  # the whole RTU frozen: level and outflow frozen too
    level = 6.0 + 0.3 * np.sin(np.arange(n) / 10.0)
    outflow = 9000 + 500 * np.cos(np.arange(n) / 8.0)
    level[150:190], outflow[150:190] = level[150], outflow[150]
    stuck = flat_runs(t, q, RULE)
    meter = meter_at_limit(stuck, level, outflow, RULE)
    assert np.flatnonzero(meter).tolist() == list(range(50, 100))
    assert np.flatnonzero(stuck & ~meter).tolist() == list(range(150, 190))


def test_ingest_quality_counts_limits_apart_from_stuck(station) -> None:
    """In the ingest's check: the intake at the cap and at a meter limit stay valid; a frozen one is masked."""
    n = 600
    t = np.arange(n) * 120.0
    rng = np.random.default_rng(7)
    cap = station.virtual.intake.max_m3h
    inflow = 8000 + 300 * rng.standard_normal(n)
    inflow[100:150] = cap  # storm at the cap: true
    inflow[300:340] = 8100.0  # frozen while everything else froze too
    level = 6.0 + 0.3 * np.sin(np.arange(n) / 10.0)
    outflow = 8000 + 400 * np.cos(np.arange(n) / 9.0)
    level[300:340], outflow[300:340] = level[300], outflow[300]
    outflow[400:450] = 0.0  # every pump off: no flow is true
    values = {"level_m": level, "inflow_m3h": inflow, "outflow_m3h": outflow}
    for i in range(station.n_pumps):
        p = 60 + rng.standard_normal(n)
        p[400:450] = 0.0
        values[station.pump_columns(i)[0]] = p
    sources = {k: (k, "") for k in values}
    cleaned, report = quality_mask(t, values, {}, sources, station)
    # A live record next to a frozen run may fall within the two-value tolerance: ±1 at the edge.
    assert 40 <= report["inflow_m3h"].stuck <= 41 and np.isnan(cleaned["inflow_m3h"][300:340]).all()
    assert report["inflow_m3h"].at_limit == 50 and np.isfinite(cleaned["inflow_m3h"][100:150]).all()
    assert report["outflow_m3h"].at_limit == 50 and 40 <= report["outflow_m3h"].stuck <= 41
    assert report["pump1_power_kw"].stuck == 0 and report["pump1_power_kw"].at_limit == 50


def _flat_runs_by_loop(t: np.ndarray, v: np.ndarray, rule: StuckRule, tol: float) -> np.ndarray:
    """The rule read literally, record by record: the reference for the vectorised one."""
    idx = [i for i in range(v.size) if np.isfinite(v[i])]
    out = np.zeros(v.size, dtype=bool)
    k = 0
    while k < len(idx):
        end = k
        while end + 1 < len(idx) and (
            abs(v[idx[end + 1]] - v[idx[end]]) <= tol
            or (end >= k + 1 and abs(v[idx[end + 1]] - v[idx[end - 1]]) <= tol)
            or (end == k and k >= 1 and abs(v[idx[end + 1]] - v[idx[k - 1]]) <= tol)
        ):
            end += 1
        run = [idx[j] for j in range(k, end + 1)]
        vals = v[run]
        one = vals.max() - vals.min() <= 2 * tol + 1e-12 * max(1.0, abs(vals.max()))
        two = all((lambda x: x.size == 0 or x.max() - x.min() <= 2 * tol + 1e-12)(vals[p::2]) for p in (0, 1))
        if t[run[-1]] - t[run[0]] >= rule.min_s and len(run) >= rule.min_records and (one or two):
            out[run] = True
        k = end + 1
    return out


@pytest.mark.parametrize("seed", range(40))
def test_flat_runs_agrees_with_the_rule_read_record_by_record(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n = int(rng.integers(2, 120))
    v = rng.choice([5.0, 5.01, 5.02, 6.0], size=n) + np.where(rng.random(n) < 0.5, 0.0, rng.random(n))
    v[rng.random(n) < 0.1] = np.nan
    t = np.cumsum(rng.choice([60.0, 120.0, 600.0], size=n))
    rule = StuckRule(min_s=600.0, min_records=int(rng.integers(2, 6)), noise_frac=0.1)
    tol = float(rng.choice([0.0, 0.005, 0.02]))
    np.testing.assert_array_equal(flat_runs(t, v, rule, tol), _flat_runs_by_loop(t, v, rule, tol))
