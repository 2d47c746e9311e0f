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
@given(
    st.lists(st.integers(1, 40_000), min_size=0, max_size=60),
    st.integers(0, 2**31),
    st.sampled_from(["random", "chronological"]),
    st.floats(0.05, 0.45),
)
def test_the_split_is_a_partition_by_steps(lengths, seed, method, frac):
    steps = np.array(lengths)
    labels = split_episodes(steps, method, seed, frac)
    n = steps.size
    assert labels.shape == (n,)
    assert set(labels.tolist()) <= {"train", "test"}
    test = labels == "test"
    assert np.array_equal(labels, split_episodes(steps, method, seed, frac)), "not reproducible"
    if n < 2:
        assert not test.any()
        return
    assert 1 <= test.sum() <= n - 1
    share = steps[test].sum() / steps.sum()
    if method == "chronological":
        # The last episodes, and no other number of last episodes comes closer to the share.
        assert not test[: n - int(test.sum())].any()
        tails = [steps[n - m :].sum() / steps.sum() for m in range(1, n)]
        assert abs(share - frac) <= min(abs(o - frac) for o in tails) + 1e-12
    elif share < frac:
        # Every episode left in train was too long to bring the share closer.
        assert steps[~test].min() / steps.sum() >= 2 * (frac - share) - 1e-12 or test.sum() == n - 1
    else:
        # Overshoot only by an episode that still came closer, or the single forced one.
        assert share - frac <= frac + 1e-12 or test.sum() == 1


def test_the_share_is_of_steps_not_of_episodes():
    # Eight episodes, the last one 33 days of 2-min steps: by count 2 of 8 would be test and
    # hold 93 % of the steps; by steps the last one alone is the closest share (still 87 %).
    lengths = np.array([900, 1200, 700, 1500, 800, 1000, 2000, 23_760])
    labels = split_episodes(lengths, "chronological", test_frac=0.2)
    assert labels.tolist() == ["train"] * 7 + ["test"]
    # Many similar episodes: the share is met closely, and the test episodes are the last ones.
    rng = np.random.default_rng(4)
    lengths = rng.integers(200, 3000, 65 * 5)
    for method in ("chronological", "random"):
        labels = split_episodes(lengths, method, seed=1)
        assert lengths[labels == "test"].sum() / lengths.sum() == pytest.approx(0.2, abs=0.005)
    chrono = split_episodes(lengths, "chronological")
    assert chrono[-1] == "test" and np.all(np.diff((chrono == "test").astype(int)) >= 0)
    # A long early episode is weighed by its steps in the random split too.
    lengths = np.array([50_000] + [1000] * 20)
    for seed in range(20):
        labels = split_episodes(lengths, "random", seed)
        share = lengths[labels == "test"].sum() / lengths.sum()
        assert share == pytest.approx(0.2, abs=0.15)


def test_chronological_puts_test_after_train_and_random_depends_on_the_seed():
    chrono = split_episodes(10, "chronological")  # a count: equal lengths
    assert chrono.tolist() == ["train"] * 8 + ["test"] * 2
    draws = {tuple(split_episodes(50, "random", s).tolist()) for s in range(5)}
    assert len(draws) == 5


def test_loaders_name_the_missing_file_and_columns(tmp_path):
    with pytest.raises(DataError, match="grid.parquet: the control grid not found; run `wetwell ingest"):
        load_grid(tmp_path)
    pd.DataFrame({"episode_id": [0], "step": [0]}).to_parquet(tmp_path / "episodes.parquet")
    with pytest.raises(DataError, match="missing column.*timestamp.*split"):
        load_episodes(tmp_path)


def test_cap_runs_cuts_long_stretches_into_near_equal_episodes():
    from wetwell.data.episodes import cap_runs

    rng = np.random.default_rng(4)
    for _ in range(50):
        lengths = rng.integers(1, 500, size=rng.integers(1, 8))
        gaps = rng.integers(1, 20, size=lengths.size)
        starts = np.cumsum(np.concatenate([[0], (lengths + gaps)[:-1]]))
        ends = starts + lengths
        cap = int(rng.integers(1, 300))
        s, e = cap_runs(starts, ends, cap)
        n = e - s
        assert (n >= 1).all() and (n <= cap).all()
        # the same steps, in order, no step lost or shared: each run a concatenation of pieces
        covered = np.concatenate([np.arange(a, b) for a, b in zip(s, e, strict=True)])
        expected = np.concatenate([np.arange(a, b) for a, b in zip(starts, ends, strict=True)])
        np.testing.assert_array_equal(covered, expected)
        for a, b in zip(starts, ends, strict=True):
            inside = n[(s >= a) & (e <= b)]
            assert inside.size == -(-(b - a) // cap) and inside.max() - inside.min() <= 1
    s, e = cap_runs([0, 10], [5, 20], None)
    assert s.tolist() == [0, 10] and e.tolist() == [5, 20]
