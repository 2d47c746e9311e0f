"""Hydraulics against independent references: affinity laws, a hand-solved operating point, scipy."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import brentq

from wetwell.station.hydraulics import (
    PumpSet,
    electrical_power_kw,
    hydraulic_power_kw,
    operating_point,
    pump_efficiency,
    pump_flow_m3s,
    pump_head_m,
    shaft_power_kw,
)


@pytest.fixture()
def pumps(station):
    return PumpSet.from_station(station)


def test_affinity_laws_flow_head_power(pumps):
    """Along a parabola of similar points Q ∝ s, H ∝ s², P ∝ s³ (affinity laws)."""
    q1, h1 = 0.7, float(pump_head_m(0.7, 1.0, pumps.shutoff_head_m[0], pumps.k_s2_m5[0]))
    for s in (0.7, 0.85, 0.95):
        h_s = float(pump_head_m(q1 * s, s, pumps.shutoff_head_m[0], pumps.k_s2_m5[0]))
        assert h_s == pytest.approx(h1 * s**2, rel=1e-12)
        p1 = shaft_power_kw(np.full(5, q1), h1, np.ones(5), pumps)[0]
        ps = shaft_power_kw(np.full(5, q1 * s), h1 * s**2, np.full(5, s), pumps)[0]
        assert ps == pytest.approx(p1 * s**3, rel=1e-12)
        eta1 = pump_efficiency(np.full(5, q1), np.ones(5), pumps)[0]
        etas = pump_efficiency(np.full(5, q1 * s), np.full(5, s), pumps)[0]
        assert etas == pytest.approx(eta1, rel=1e-12)


def test_efficiency_peaks_at_bep_and_power_is_consistent(pumps):
    q_bep = pumps.bep_flow_m3s[0]
    flows = np.linspace(0.1, 1.6, 151)
    eta = pump_efficiency(flows[:, None] * np.ones(5), np.ones(5), pumps)[:, 0]
    assert flows[np.argmax(eta)] == pytest.approx(q_bep, abs=0.011)
    assert eta.max() == pytest.approx(pumps.bep_efficiency[0], rel=1e-3)
    # shaft power = ρ g Q H / η wherever the parabola is used unfloored
    h = 8.0
    q = np.full(5, 0.6)
    expected = hydraulic_power_kw(q, h) / pump_efficiency(q, np.ones(5), pumps)
    np.testing.assert_allclose(shaft_power_kw(q, h, np.ones(5), pumps), expected, rtol=1e-12)
    np.testing.assert_allclose(
        electrical_power_kw(q, h, np.ones(5), pumps), expected / pumps.motor_drive_efficiency, rtol=1e-12
    )


def test_operating_point_identical_pumps_matches_hand_solution(pumps):
    """n identical pumps at speed s: H0 s² − k (Q/n)² = (z − h) + f Q²  ⇒  Q in closed form."""
    h0, k = pumps.shutoff_head_m[0], pumps.k_s2_m5[0]
    z, f = pumps.discharge_elevation_m, pumps.friction_s2_m5
    for n, s, level in [(1, 1.0, 6.0), (2, 0.9, 5.5), (4, 0.8, 7.0), (3, 1.0, 3.0)]:
        speeds = np.zeros(5)
        speeds[:n] = s
        head, flows = operating_point(speeds, level, pumps)
        q_total = np.sqrt((h0 * s**2 - (z - level)) / (k / n**2 + f))
        assert flows.sum() == pytest.approx(q_total, rel=1e-9)
        assert head == pytest.approx(z - level + f * q_total**2, rel=1e-9)
        np.testing.assert_allclose(flows[:n], q_total / n, rtol=1e-9)
        assert np.all(flows[n:] == 0)


def test_operating_point_mixed_speeds_matches_brentq(pumps):
    speeds = np.array([1.0, 0.92, 0.78, 0.0, 1.0])
    level = 6.3
    head, flows = operating_point(speeds, level, pumps)

    def residual(h):
        q = pump_flow_m3s(h, speeds, pumps.shutoff_head_m, pumps.k_s2_m5).sum()
        return pumps.discharge_elevation_m - level + pumps.friction_s2_m5 * q**2 - h

    h_ref = brentq(residual, pumps.discharge_elevation_m - level, pumps.shutoff_head_m.max(), xtol=1e-13)
    assert head == pytest.approx(h_ref, abs=1e-7)
    # Each running pump sits on its own curve at the common head.
    for i in np.flatnonzero(speeds > 0):
        if flows[i] > 0:
            assert pump_head_m(
                flows[i], speeds[i], pumps.shutoff_head_m[i], pumps.k_s2_m5[i]
            ) == pytest.approx(head, abs=1e-7)


def test_operating_point_batched_equals_loop(pumps):
    rng = np.random.default_rng(3)
    speeds = rng.uniform(0.6, 1.0, size=(64, 5)) * (rng.random((64, 5)) < 0.7)
    levels = rng.uniform(2.5, 8.0, size=64)
    head, flows = operating_point(speeds, levels, pumps)
    for b in range(64):
        hb, fb = operating_point(speeds[b], levels[b], pumps)
        assert head[b] == pytest.approx(float(hb), abs=1e-7)
        np.testing.assert_allclose(flows[b], fb, atol=1e-7)


def test_pump_below_static_lift_delivers_nothing(pumps):
    speeds = np.array([0.7, 0.0, 0.0, 0.0, 0.0])
    # shut-off head at s=0.7 is 11·0.49 = 5.39 m; static lift from 3 m is 7 m
    head, flows = operating_point(speeds, 3.0, pumps)
    assert flows.sum() == 0.0 and head == pytest.approx(7.0)


def test_energy_sensitivity_to_level_matches_paper(station, pumps):
    """+0.5 m of level at 6,000 m³/h costs ≈10 % less energy (paper: +0.53 m → −9.95 %)."""

    def kwh_per_m3(level):
        # two pumps sharing 6,000 m³/h at a common speed: find it by bisection on flow
        target = 6000 / 3600
        s = brentq(
            lambda s: operating_point(np.array([s, s, 0, 0, 0]), level, pumps)[1].sum() - target, 0.5, 1.0
        )
        head, flows = operating_point(np.array([s, s, 0, 0, 0]), level, pumps)
        p = electrical_power_kw(flows, head, np.array([s, s, 0, 0, 0]), pumps).sum()
        return p / 6000

    e6, e65 = kwh_per_m3(6.0), kwh_per_m3(6.5)
    assert 0.018 <= e6 <= 0.028
    assert -0.14 < (e65 - e6) / e6 < -0.07
