"""The numpy tree evaluator reproduces Booster.predict exactly."""

from __future__ import annotations

import lightgbm as lgb
import numpy as np
import pytest

from wetwell.emulator.trees import predict_trees, tree_arrays
from wetwell.errors import ModelError


def _booster(params: dict, rounds: int = 40, seed: int = 0) -> tuple[lgb.Booster, np.ndarray]:
    rng = np.random.default_rng(seed)
    x = rng.uniform(-2, 2, (2000, 4))
    x[:, 3] = rng.integers(0, 2, 2000)  # a binary input, like "pump active"
    y = np.sin(x[:, 0]) + x[:, 1] ** 2 + 3 * x[:, 3] + 0.1 * rng.standard_normal(2000)
    base = {"objective": "regression", "verbose": -1, "num_threads": 1, "seed": 0}
    return lgb.train({**base, **params}, lgb.Dataset(x, y), num_boost_round=rounds), x


@pytest.mark.parametrize(
    "params", [{"max_depth": 3, "num_leaves": 8}, {"num_leaves": 5}, {"max_depth": 1, "num_leaves": 2}]
)
def test_equals_booster_predict(params):
    booster, x = _booster(params)
    trees = tree_arrays(booster)
    rng = np.random.default_rng(1)
    probe = np.vstack([x, rng.uniform(-3, 3, (500, 4))])  # includes points off the training data
    np.testing.assert_allclose(predict_trees(trees, probe), booster.predict(probe), rtol=1e-12, atol=1e-9)


def test_values_on_thresholds_go_left_like_lightgbm():
    booster, _ = _booster({"max_depth": 3, "num_leaves": 8})
    trees = tree_arrays(booster)
    # Every split threshold itself (LightGBM sends x <= threshold left), on every feature.
    thr = trees.split_threshold[np.isfinite(trees.split_threshold)]
    probe = np.repeat(thr[:, None], 4, axis=1)
    np.testing.assert_allclose(predict_trees(trees, probe), booster.predict(probe), rtol=1e-12, atol=1e-9)


def test_unbalanced_trees_are_padded():
    booster, x = _booster({"num_leaves": 6, "max_depth": -1}, rounds=10)
    trees = tree_arrays(booster)
    assert trees.depth >= 3
    np.testing.assert_allclose(predict_trees(trees, x[:100]), booster.predict(x[:100]), rtol=1e-12, atol=1e-9)


def test_zero_as_missing_is_refused():
    booster, _ = _booster({"zero_as_missing": True, "max_depth": 2, "num_leaves": 4}, rounds=3)
    with pytest.raises(ModelError, match="zero_as_missing"):
        tree_arrays(booster)


def test_shape_is_checked():
    booster, _ = _booster({"max_depth": 2, "num_leaves": 4}, rounds=2)
    with pytest.raises(ValueError, match=r"\(n, 4\)"):
        predict_trees(tree_arrays(booster), np.zeros((3, 5)))
