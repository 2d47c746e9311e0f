"""The single-row paths of many boosters: packed trees and LightGBM's C path against ``Booster.predict``."""

from __future__ import annotations

import pickle
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import lightgbm as lgb
import numpy as np
import pandas as pd
import pytest

from wetwell.forecast import fastpath
from wetwell.forecast.forecaster import Forecaster, load_forecaster

N_F = 5


def _boosters(extra: dict, n: int = 3, rounds: int = 30, seed: int = 0) -> list[lgb.Booster]:
    """Quantile boosters on data with NaNs and zeros, so splits carry every missing type."""
    rng = np.random.default_rng(seed)
    x = rng.normal(size=(3000, N_F)) * [1.0, 50.0, 1e-3, 1.0, 1.0]
    x[rng.random(x.shape) < 0.1] = np.nan
    x[:, 3] = np.where(rng.random(3000) < 0.3, 0.0, x[:, 3])
    y = np.nan_to_num(x[:, 0]) * 3 + np.sin(np.nan_to_num(x[:, 1]) / 20) + rng.normal(size=3000)
    y += np.where(np.isnan(x[:, 4]), 2.0, 0.0)  # a NaN that carries information
    params = {"objective": "quantile", "num_leaves": 15, "min_data_in_leaf": 20, "verbose": -1, **extra}
    params["num_threads"] = 1  # OpenMP threads stall on a shared machine (docs/forecast.md)
    return [
        lgb.train({**params, "alpha": a, "seed": seed + i}, lgb.Dataset(x, y), num_boost_round=rounds)
        for i, a in enumerate(np.linspace(0.1, 0.9, n))
    ]


def _rows(rng: np.random.Generator, n_rows: int) -> np.ndarray:
    """Random rows with NaN, exact and signed zeros, values within ±1e-35 and far outside the data."""
    x = rng.normal(size=(n_rows, N_F)) * rng.choice([1.0, 100.0, 1e6], size=(n_rows, N_F))
    u = rng.random(x.shape)
    x[u < 0.15] = np.nan
    x[(u >= 0.15) & (u < 0.25)] = 0.0
    x[(u >= 0.25) & (u < 0.3)] = -0.0
    x[(u >= 0.3) & (u < 0.35)] = 5e-36 * rng.choice([-1.0, 1.0])
    return x


def _reference(boosters: list[lgb.Booster], row_of: list[int], x: np.ndarray) -> np.ndarray:
    return np.array(
        [b.predict(x[r : r + 1], num_threads=1)[0] for b, r in zip(boosters, row_of, strict=True)]
    )


@pytest.mark.parametrize(
    "extra",
    [
        {},  # NaN-missing splits where the training data had NaN, None elsewhere
        {"zero_as_missing": True},  # Zero-missing splits
        {"use_missing": False},
        {"min_data_in_leaf": 2500},  # trees that cannot split: one-leaf stumps
    ],
)
def test_packed_trees_are_bit_equal_to_booster_predict(extra: dict) -> None:
    if fastpath._walker() is None:
        pytest.skip("numba is not installed: the packed walk is not used")
    boosters = _boosters(extra)
    row_of = [2, 0, 1]  # each booster reads another row
    packed = fastpath.PackedTrees(boosters, row_of, N_F)
    if extra.get("min_data_in_leaf") == 2500:
        assert (packed.roots < 0).all()  # every tree a stump
    rng = np.random.default_rng(1)
    for _ in range(60):
        x = _rows(rng, 3)
        np.testing.assert_array_equal(packed.predict(x), _reference(boosters, row_of, x))


def test_c_path_equals_booster_predict_and_serves_threads() -> None:
    boosters = _boosters({})
    row_of = [0, 1, 2]
    c_path = fastpath.FastBoosters(boosters, row_of, N_F)
    xs = [_rows(np.random.default_rng(s), 3) for s in range(40)]
    want = [_reference(boosters, row_of, x) for x in xs]
    with ThreadPoolExecutor(max_workers=4) as pool:  # one FastConfig buffer per booster: the lock
        got = list(pool.map(c_path.predict, xs * 5))
    for a, g in enumerate(got):
        np.testing.assert_allclose(g, want[a % len(xs)], rtol=1e-12, atol=0)
    with pytest.raises(TypeError, match="C handles"):
        pickle.dumps(c_path)


def test_categorical_trees_fall_back_to_the_c_path() -> None:
    rng = np.random.default_rng(0)
    x = np.column_stack([rng.integers(0, 6, 2000).astype(float), rng.normal(size=2000)])
    y = x[:, 0] * 2 + rng.normal(size=2000)
    b = lgb.train(
        {"objective": "quantile", "alpha": 0.5, "verbose": -1, "min_data_per_group": 10, "num_threads": 1},
        lgb.Dataset(x, y, categorical_feature=[0]),
        num_boost_round=10,
    )
    with pytest.raises(ValueError, match="categorical"):
        fastpath.PackedTrees([b], [0], 2)
    path = fastpath.single_row([b], [0], 2)
    assert isinstance(path, fastpath.FastBoosters)
    np.testing.assert_allclose(path.predict(x[:1]), b.predict(x[:1], num_threads=1), rtol=1e-12)


@pytest.fixture(scope="module")
def auto_with_rain() -> tuple[Forecaster, pd.Series, pd.DataFrame]:
    from tests.forecast.conftest import intake
    from wetwell.forecast import features as ft

    s = intake(12, seed=5)
    rng = np.random.default_rng(3)
    rain = pd.DataFrame(
        {"rain_mm_h": rng.gamma(0.3, 2.0, len(s)), "rain_fc_mm_h": rng.gamma(0.3, 2.0, len(s))}, index=s.index
    )
    feats = (*ft.all_features(3), *ft.rain_names((1.0, 3.0), forecast=True))
    f = Forecaster(
        "auto",
        horizon=4,
        quantiles=(0.1, 0.5, 0.9),
        n_lags=3,
        features=feats,
        params={"n_estimators": 30},
        calibration_frac=0.25,
        n_jobs=2,
    ).fit(s, exog=rain)
    return f, s, rain


def _one(f: Forecaster, s: pd.Series, rain: pd.DataFrame, i: int) -> np.ndarray:
    w, r, fc = s.to_numpy(), rain["rain_mm_h"].to_numpy(), rain["rain_fc_mm_h"].to_numpy()
    n = f.history_steps
    return f.predict_one(
        w[i - n + 1 : i + 1], s.index[i], r[i - n + 1 : i + 1], fc[i + 1 : i + 1 + f.horizon]
    )


def test_every_path_of_predict_one_gives_the_same_quantiles(
    auto_with_rain: tuple[Forecaster, pd.Series, pd.DataFrame],
    monkeypatch: pytest.MonkeyPatch,
    tmp_path: Path,
) -> None:
    """Packed walk, C path, and ``Booster.predict`` per lead (neither available): the same forecast."""
    f, s, rain = auto_with_rain
    issue = [len(s) - 500, len(s) - 301, len(s) - 10]
    at = np.zeros(len(s), dtype=bool)
    at[issue] = True
    _, batch, _ = f.predict_array(s, at, exog=rain)
    f._fast = None
    first = [_one(f, s, rain, i) for i in issue]
    expected = type(f._fast_plan().boosters).__name__
    assert expected == ("PackedTrees" if fastpath._walker() is not None else "FastBoosters")
    for j, q in enumerate(first):
        np.testing.assert_allclose(q, batch[j].T, rtol=1e-12, atol=1e-9)
    monkeypatch.setattr(fastpath, "_walker", lambda: None)  # no numba: the C path
    f._fast = None
    assert isinstance(f._fast_plan().boosters, fastpath.FastBoosters)
    for j, i in enumerate(issue):
        np.testing.assert_allclose(_one(f, s, rain, i), first[j], rtol=1e-12, atol=1e-9)
    monkeypatch.setattr(fastpath, "_lib", lambda: None)  # nor LightGBM's C path: Booster.predict
    f._fast = None
    assert f._fast_plan().boosters is None
    for j, i in enumerate(issue):
        np.testing.assert_allclose(_one(f, s, rain, i), first[j], rtol=1e-12, atol=1e-9)
    monkeypatch.undo()
    f._fast = None
    # a pickled copy (another process) rebuilds its own plan; a saved and reloaded one too
    _one(f, s, rain, issue[0])
    assert f._fast is not None
    copy = pickle.loads(pickle.dumps(f))
    assert copy._fast is None
    f.save(tmp_path / "auto")
    again = load_forecaster(tmp_path / "auto")
    for j, i in enumerate(issue):
        np.testing.assert_allclose(_one(copy, s, rain, i), first[j], rtol=1e-12, atol=1e-9)
        # the manifest keeps the shifts to 1e-6 m³/h
        np.testing.assert_allclose(_one(again, s, rain, i), first[j], rtol=0, atol=1e-6)


def test_boosters_whose_output_is_not_the_raw_score_are_not_packed() -> None:
    rng = np.random.default_rng(0)
    x = rng.normal(size=(500, 2))
    binary = lgb.train(
        {"objective": "binary", "verbose": -1, "num_threads": 1},
        lgb.Dataset(x, x[:, 0] > 0),
        num_boost_round=5,
    )
    with pytest.raises(ValueError, match="single-output quantile"):
        fastpath.PackedTrees([binary], [0], 2)
    path = fastpath.single_row([binary], [0], 2)
    assert isinstance(path, fastpath.FastBoosters)  # the C path applies the sigmoid as predict does
    np.testing.assert_allclose(path.predict(x[:1]), binary.predict(x[:1], num_threads=1), rtol=1e-12)
