"""Integration: the virtual station's own history ingests, and its outages become episode boundaries."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from wetwell.data.ingest import ingest

simulate = pytest.importorskip("wetwell.station.simulate")


@pytest.fixture(scope="module")
def simulated(tmp_path_factory, station_with):
    # Many outages so that 10 days hold several; a tolerance of 20 min bridges the recorder's
    # longest ordinary interval (virtual.recorder.long_interval_min) but no outage.
    st = station_with({"gap_tolerance_s": 1200}, virtual={"recorder": {"outages_per_year": 250}})
    result = simulate.simulate_history(st, days=10, seed=4)
    path = tmp_path_factory.mktemp("sim") / "history.parquet"
    simulate.write_history(result, path)
    out = ingest(path, st, path.parent / "out", min_steps=50)
    return st, result, out


def test_outages_are_episode_boundaries(simulated):
    st, result, out = simulated
    t = pd.DatetimeIndex(result.history["timestamp"]).as_unit("ns").asi8 / 1e9
    dt = np.diff(t)
    holes = [(t[i], t[i + 1]) for i in np.flatnonzero(dt > st.scada.gap_tolerance_s)]
    assert len(holes) >= 2, "the simulated record should hold outages"
    assert out.quality["gaps"]["count"] == len(holes)
    ep = out.episodes
    start = ep.groupby("episode_id")["timestamp"].min().astype("int64").to_numpy() / 1e9
    end = ep.groupby("episode_id")["timestamp"].max().astype("int64").to_numpy() / 1e9 + st.step_s
    for a, b in holes:  # no episode spans an outage
        assert not np.any((start <= a) & (end >= b))
    for k in range(len(start) - 1):  # and consecutive episodes are separated by one
        assert any(end[k] <= b and a <= start[k + 1] for a, b in holes)


def test_the_grid_intake_matches_the_true_intake(simulated):
    st, result, out = simulated
    truth = result.trajectory["inflow_m3h"]
    truth.index = truth.index - pd.Timedelta(seconds=st.step_s)  # row k covers [t0 + k step, t0 + (k+1) step)
    ep = out.episodes.set_index("timestamp")
    both = ep["inflow_m3h"].to_frame("grid").join(truth.rename("true"), how="inner")
    assert len(both) == len(ep)
    # Recorded with 1.5 % noise and held between samples: the volume agrees to well under 1 %.
    assert both["grid"].sum() == pytest.approx(both["true"].sum(), rel=0.01)
    assert out.summary["n_episodes"] >= 2 and out.summary["n_test"] >= 1
