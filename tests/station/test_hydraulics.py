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
    speed_at_power_kw,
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


def _power_at(speed, head, pumps):
    q = pump_flow_m3s(head, speed, pumps.shutoff_head_m, pumps.k_s2_m5)
    return electrical_power_kw(q, head, speed, pumps)


@pytest.mark.parametrize("name", ["default", "tunnel"])
def test_speed_at_power_inverts_the_power_curve(name):
    """The speed found draws the power asked for at that head, to 1e-9 — below shut-off, near it,
    around the best-efficiency point and past the run-out floor alike; brentq agrees."""
    from wetwell.config import default_station_path, load_station

    pumps = PumpSet.from_station(load_station(default_station_path().parent / f"{name}.yaml"))
    rng = np.random.default_rng(7)
    n, n_p = 2000, pumps.rated_power_kw.size
    head = rng.uniform(0.5, 1.2, (n, 1)) * pumps.shutoff_head_m.min()
    target = rng.uniform(0.0, 1.4, (n, n_p)) * pumps.rated_power_kw
    target[:40] = 1e-3 * pumps.rated_power_kw  # deadheaded: no flow, power linear in speed
    target[40:80] = 8.0 * pumps.rated_power_kw  # far past the run-out floor
    s = speed_at_power_kw(target, head, pumps)
    assert np.all(np.isfinite(s)) and np.all(s > 0)
    np.testing.assert_allclose(_power_at(s, head, pumps), target, rtol=1e-9)
    regimes = pump_flow_m3s(head, s, pumps.shutoff_head_m, pumps.k_s2_m5) / (pumps.bep_flow_m3s * s)
    assert (regimes == 0).any() and ((regimes > 0.5) & (regimes < 1.5)).mean() > 0.3
    # Run-out (x > 1.75) exists only for curves that reach it before H0 − k q² hits zero.
    reach = pumps.shutoff_head_m / (pumps.k_s2_m5 * pumps.bep_flow_m3s**2) > 1.75**2
    assert (regimes[:, reach] > 1.75).any() or not reach.any()
    for r, c in [(100, 0), (500, n_p - 1), (7, 1)]:
        ref = brentq(
            lambda x, r=r, c=c: _power_at(np.full(n_p, x), head[r], pumps)[c] - target[r, c],
            1e-6,
            20.0,
            xtol=1e-14,
        )
        assert s[r, c] == pytest.approx(ref, rel=1e-9)


def test_speed_at_power_one_station_equals_the_batch(pumps):
    """The plain-float path of one station (one head) gives the vectorised answer."""
    rng = np.random.default_rng(5)
    head = rng.uniform(2.0, 12.0, 300)
    target = rng.uniform(0.0, 1.5, (300, 5)) * pumps.rated_power_kw
    batch = speed_at_power_kw(target, head[:, None], pumps)
    one = np.array([speed_at_power_kw(target[r], head[r], pumps) for r in range(300)])
    np.testing.assert_allclose(one, batch, rtol=1e-10, atol=1e-12)


def test_speed_at_power_without_head_is_infinite(pumps):
    """Where the tank stands above the discharge (no head) no speed draws a positive power."""
    assert np.all(np.isinf(speed_at_power_kw(np.full(5, 50.0), -0.5, pumps)))


def test_operating_point_start_does_not_change_the_answer(pumps):
    """The lumped-pump start (no guess) and a guess at either end of the bracket give one root."""
    rng = np.random.default_rng(11)
    speeds = rng.uniform(0.65, 1.0, size=(256, 5)) * (rng.random((256, 5)) < 0.7)
    levels = rng.uniform(0.5, 8.0, size=256)
    static = pumps.discharge_elevation_m - levels
    h_none, q_none = operating_point(speeds, levels, pumps)
    for guess in (static, np.full(256, pumps.shutoff_head_m.max())):
        h, q = operating_point(speeds, levels, pumps, guess)
        np.testing.assert_allclose(h, h_none, atol=1e-7)
        np.testing.assert_allclose(q, q_none, atol=1e-7)
    one = [float(operating_point(speeds[b], levels[b], pumps)[0]) for b in range(256)]
    np.testing.assert_allclose(one, h_none, atol=1e-7)
