"""Time-weighted resampling: volumes preserved, gaps never bridged, validity exact."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from wetwell.data.resample import grid_edges_ns, grid_frame, hold_integrals, resample_time_weighted

NS = 1_000_000_000


def reference_step_integrals(t, v, edges, tol):
    """Brute force: walk the finite records, add each held interval's overlap with each step."""
    fin = [(ti, vi) for ti, vi in zip(t, v, strict=True) if np.isfinite(vi)]
    integral = np.zeros(len(edges) - 1)
    covered = np.zeros(len(edges) - 1)
    for (a, va), (b, _) in zip(fin, fin[1:], strict=False):
        if b - a > tol:
            continue
        for k in range(len(edges) - 1):
            lo, hi = max(a, edges[k]), min(b, edges[k + 1])
            if hi > lo:
                integral[k] += va * (hi - lo)
                covered[k] += hi - lo
    return integral, covered


records = st.integers(min_value=2, max_value=40).flatmap(
    lambda n: st.tuples(
        st.lists(st.integers(1, 1500), min_size=n - 1, max_size=n - 1),
        st.lists(
            st.one_of(st.floats(0, 20000, allow_nan=False), st.just(float("nan"))), min_size=n, max_size=n
        ),
    )
)


@settings(max_examples=150, deadline=None)
@given(records, st.sampled_from([60.0, 120.0, 240.0, 900.0]), st.integers(0, 10_000))
def test_each_step_matches_a_brute_force_hold(data, step_s, offset_s):
    gaps, values = data
    t_s = offset_s + np.concatenate([[0], np.cumsum(gaps)]).astype(float)
    v = np.array(values)
    t_ns = (t_s * NS).astype(np.int64) + 1_700_000_000 * NS
    res = resample_time_weighted(t_ns, {"q": v}, step_s, 600.0)
    edges_s = (np.append(res.timestamps_ns, res.timestamps_ns[-1] + int(step_s * NS)) - t_ns[0]) / NS
    ref_int, ref_cov = reference_step_integrals(t_s - t_s[0], v, edges_s, 600.0)
    np.testing.assert_allclose(res.covered_s["q"], ref_cov, atol=1e-6)
    got = np.where(res.covered_s["q"] > 0, res.means["q"] * res.covered_s["q"], 0.0)
    np.testing.assert_allclose(got, ref_int, rtol=1e-9, atol=1e-3)


@settings(max_examples=150, deadline=None)
@given(records, st.sampled_from([120.0, 900.0]))
def test_volume_over_the_covered_time_is_preserved(data, step_s):
    """Σ mean × covered time over the grid = Σ value × hold over the records (the intake volume)."""
    gaps, values = data
    t_s = np.concatenate([[0], np.cumsum(gaps)]).astype(float)
    v = np.array(values)
    fin = np.isfinite(v)
    tf, vf = t_s[fin], v[fin]
    dt = np.diff(tf)
    volume = float(np.sum(vf[:-1] * dt * (dt <= 600.0))) if tf.size > 1 else 0.0
    res = resample_time_weighted((t_s * NS).astype(np.int64), {"q": v}, step_s, 600.0)
    cov = res.covered_s["q"]
    resampled = float(np.sum(np.where(cov > 0, res.means["q"] * cov, 0.0)))
    assert resampled == pytest.approx(volume, rel=1e-9, abs=1e-3)
    # A fully covered step's mean is exactly its share of the volume.
    full = res.full("q")
    assert np.all(np.isfinite(res.means["q"][full]))


def test_hand_computed_steps():
    # 10 held 60 s, 20 held 120 s, 30 is the last record (holds nothing).
    t = np.array([0.0, 60.0, 180.0])
    integral, covered = hold_integrals(t, np.array([10.0, 20.0, 30.0]), np.array([0.0, 120.0, 240.0]), 600.0)
    np.testing.assert_allclose(integral, [10 * 60 + 20 * 60, 20 * 60])
    np.testing.assert_allclose(covered, [120.0, 60.0])


def test_a_gap_longer_than_the_tolerance_is_not_bridged():
    t_s = np.array([0.0, 120.0, 240.0, 1240.0, 1360.0, 1480.0])  # 1000 s hole > 600 s tolerance
    res = resample_time_weighted((t_s * NS).astype(np.int64), {"q": np.ones(6)}, 120.0, 600.0)
    # Steps start every 120 s: only [0,120), [120,240) and [1320,1440) are fully covered.
    assert np.flatnonzero(res.full("q")).tolist() == [0, 1, 11]
    assert np.isnan(res.means["q"][3:10]).all()  # nothing invented inside the gap
    # A hole of masked records shorter than the tolerance is held across.
    res2 = resample_time_weighted(
        (t_s[:3] * NS).astype(np.int64), {"q": np.array([1.0, np.nan, 3.0])}, 120.0, 600.0
    )
    assert res2.full("q")[:2].all() and res2.means["q"][:2].tolist() == [1.0, 1.0]


def test_online_only_when_online_the_whole_step():
    t_s = np.arange(7) * 60.0  # two records per 120-s step
    online = np.array([1.0, 1.0, 1.0, 0.0, 1.0, 1.0, 1.0])
    res = resample_time_weighted((t_s * NS).astype(np.int64), {"pump1_online": online}, 120.0, 600.0)
    frame = grid_frame(res, ["pump1_online"], ["pump1_online"], ["pump1_online"])
    assert frame["pump1_online"].tolist() == [1, 0, 1]
    assert frame["valid"].tolist() == [True, True, True]


def test_grid_is_aligned_to_the_epoch():
    edges = grid_edges_ns(1_000_000_123 * NS + 5, 1_000_004_000 * NS, 900.0)
    assert (
        edges[0] % (900 * NS) == 0 and edges[0] <= 1_000_000_123 * NS + 5 and edges[-1] >= 1_000_004_000 * NS
    )
