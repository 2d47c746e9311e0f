"""A LightGBM tree ensemble evaluated in vectorised numpy — the environment's hot path.

``Booster.predict`` costs tens of microseconds of fixed overhead per call, more than the
whole batched step may take. The outflow model's trees are shallow (DIGEST §4), so each is
padded to a complete binary tree of the ensemble's depth ``D`` and stored level by level:
at level ``l`` tree ``t`` has ``2**l`` nodes, each naming one split (feature, threshold); a
sample at node ``p`` goes to ``2p`` (``x <= threshold``, LightGBM's rule) or ``2p + 1``. A leaf that
sits above depth ``D`` is padded with splits on +inf (always left) down to depth ``D`` and
its value copied to every padded leaf, so every sample takes exactly ``D`` steps.

Inputs must be finite: this evaluator implements LightGBM's numeric ``<=`` split only; it
refuses categorical splits and ``zero_as_missing`` models rather than get them wrong.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import lightgbm as lgb
import numpy as np
import numpy.typing as npt

from wetwell.errors import ModelError

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]


@dataclass(frozen=True)
class TreeArrays:
    """A tree ensemble as arrays.

    ``split_feature``/``split_threshold`` (U,): the distinct (feature, threshold) splits of the
    whole ensemble; ``node_split[l]`` (T, 2**l): the split each node of level ``l`` uses;
    ``leaves`` (T, 2**D): leaf values. Trees share many splits, so comparing each sample
    once per distinct split and then only looking results up is cheaper than comparing per node.
    """

    split_feature: IntArray
    split_threshold: FloatArray
    node_split: tuple[IntArray, ...]
    leaves: FloatArray
    n_features: int

    @property
    def depth(self) -> int:
        return len(self.node_split)

    @property
    def n_trees(self) -> int:
        return int(self.leaves.shape[0])


def _tree_depth(node: dict[str, Any]) -> int:
    if "leaf_value" in node:
        return 0
    return 1 + max(_tree_depth(node["left_child"]), _tree_depth(node["right_child"]))


def _fill(
    node: dict[str, Any],
    level: int,
    pos: int,
    depth: int,
    splits: dict[tuple[int, float], int],
    node_split: list[IntArray],
    leaves: FloatArray,
) -> None:
    """Write ``node`` (at ``level``, position ``pos``) of one tree into its level arrays."""
    if level == depth:
        leaves[pos] = float(node["leaf_value"])
        return
    if "leaf_value" in node:
        key = (0, float(np.inf))  # padding: always go left
        children = (node, node)
    else:
        if node.get("decision_type", "<=") != "<=":
            raise ModelError(f"tree split {node.get('decision_type')!r} (categorical) is not supported")
        if node.get("missing_type") == "Zero":
            raise ModelError("a zero_as_missing LightGBM model cannot be evaluated here; refit without it")
        key = (int(node["split_feature"]), float(node["threshold"]))
        children = (node["left_child"], node["right_child"])
    node_split[level][pos] = splits.setdefault(key, len(splits))
    _fill(children[0], level + 1, 2 * pos, depth, splits, node_split, leaves)
    _fill(children[1], level + 1, 2 * pos + 1, depth, splits, node_split, leaves)


def tree_arrays(booster: lgb.Booster) -> TreeArrays:
    """Convert a fitted regression ``booster`` (``dump_model``) into :class:`TreeArrays`."""
    dump = booster.dump_model()
    trees = [t["tree_structure"] for t in dump["tree_info"]]
    if not trees:
        raise ModelError("the LightGBM model holds no trees")
    depth = max(1, max(_tree_depth(t) for t in trees))
    if depth > 12:
        raise ModelError(f"trees of depth {depth} are too deep for the padded layout (max 12)")
    n = len(trees)
    splits: dict[tuple[int, float], int] = {}
    node_split = [np.zeros((n, 2**lv), dtype=np.intp) for lv in range(depth)]
    leaves = np.zeros((n, 2**depth))
    for t, root in enumerate(trees):
        _fill(root, 0, 0, depth, splits, [s[t] for s in node_split], leaves[t])
    return TreeArrays(
        split_feature=np.array([k[0] for k in splits], dtype=np.intp),
        split_threshold=np.array([k[1] for k in splits], dtype=np.float64),
        node_split=tuple(node_split),
        leaves=leaves,
        n_features=int(dump["max_feature_idx"]) + 1,
    )


def predict_trees(trees: TreeArrays, x: npt.ArrayLike) -> FloatArray:
    """Sum of the ensemble's leaves for each row of ``x`` (n, n_features) → (n,); = ``Booster.predict``."""
    xa = np.asarray(x, dtype=np.float64)
    if xa.ndim != 2 or xa.shape[1] != trees.n_features:
        raise ValueError(f"x must have shape (n, {trees.n_features}), got {xa.shape}")
    n, n_t, n_u = xa.shape[0], trees.n_trees, trees.split_feature.size
    go_right = xa[:, trees.split_feature] > trees.split_threshold  # (n, U): LightGBM goes left on <=
    flat = go_right.ravel()
    row = (np.arange(n, dtype=np.intp) * n_u)[:, None]
    tree = np.arange(n_t, dtype=np.intp)[None, :]
    pos = go_right[:, trees.node_split[0][:, 0]].astype(np.intp)  # (n, T)
    for lv in range(1, trees.depth):
        split = trees.node_split[lv].ravel()[tree * (2**lv) + pos]
        pos = 2 * pos + flat[row + split]
    return np.asarray(trees.leaves.ravel()[tree * (2**trees.depth) + pos].sum(axis=1))
