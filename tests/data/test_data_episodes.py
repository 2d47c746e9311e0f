"""Episodes: never across a gap, at least min_steps long; the split is a seeded partition."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from wetwell.data.episodes import cut_episodes, load_episodes, load_grid, split_episodes, valid_runs
from wetwell.errors import DataError


def _grid(valid):
    n = len(valid)
    return pd.DataFrame(
        {
            "timestamp": pd.date_range("2024-01-01", periods=n, freq="120s", tz="UTC"),
            "level_m": np.arange(n, dtype=float),
            "valid": valid,
        }
    )


@settings(max_examples=200, deadline=None)
@given(st.lists(st.booleans(), min_size=0, max_size=300), st.integers(1, 30))
def test_no_episode_crosses_a_gap(valid, min_steps):
    grid = _grid(np.array(valid, dtype=bool))
    ep = cut_episodes(grid, min_steps)
    valid_rows = set(np.flatnonzero(grid["valid"]).tolist())
    for _, one in ep.groupby("episode_id"):
        rows = one["level_m"].astype(int).to_numpy()  # level_m holds the grid row number
        assert np.all(np.diff(rows) == 1), "an episode skips a step"
        assert set(rows.tolist()) <= valid_rows, "an episode holds an invalid step"
        assert one["step"].tolist() == list(range(len(one)))
        assert len(one) >= min_steps
        assert (one["timestamp"].diff().dropna() == pd.Timedelta(seconds=120)).all()
    # Every valid run long enough is an episode, whole (no upper cap).
    starts, ends = valid_runs(valid)
    assert sorted(ep.groupby("episode_id").size().tolist()) == sorted(
        int(e - s) for s, e in zip(starts, ends, strict=True) if e - s >= min_steps
    )


def test_a_hand_made_mask():
    valid = [True] * 5 + [False] + [True] * 2 + [False] * 2 + [True] * 3
    ep = cut_episodes(_grid(np.array(valid)), 3)
    assert ep.groupby("episode_id")["level_m"].apply(list).tolist() == [[0, 1, 2, 3, 4], [10, 11, 12]]
    assert "valid" not in ep.columns


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 500), st.integers(0, 2**31), st.sampled_from(["random", "chronological"]))
def test_the_split_is_a_partition(n, seed, method):
    labels = split_episodes(n, method, seed)
    assert labels.shape == (n,)
    assert set(labels.tolist()) <= {"train", "test"}
    n_test = int((labels == "test").sum())
    if n >= 2:
        assert n_test == min(max(round(0.2 * n), 1), n - 1)
    else:
        assert n_test == 0
    assert np.array_equal(labels, split_episodes(n, method, seed)), "not reproducible"


def test_chronological_puts_test_after_train_and_random_depends_on_the_seed():
    chrono = split_episodes(10, "chronological")
    assert chrono.tolist() == ["train"] * 8 + ["test"] * 2
    draws = {tuple(split_episodes(50, "random", s).tolist()) for s in range(5)}
    assert len(draws) == 5


def test_loaders_name_the_missing_file_and_columns(tmp_path):
    with pytest.raises(DataError, match="grid.parquet: the control grid not found; run `wetwell ingest"):
        load_grid(tmp_path)
    pd.DataFrame({"episode_id": [0], "step": [0]}).to_parquet(tmp_path / "episodes.parquet")
    with pytest.raises(DataError, match="missing column.*timestamp.*split"):
        load_episodes(tmp_path)
