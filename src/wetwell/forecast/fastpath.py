"""Single-issue-time prediction of many LightGBM boosters, fast enough for the control loop.

A forecaster has H × n_quantiles boosters (140 by default, 16,800 trees of 15 leaves), each
read on its lead's feature row. Two ways to evaluate them all on one issue time, and the
plain one when neither is there:

* :class:`PackedTrees` — every booster's trees packed into flat arrays (node features,
  thresholds, decision types, children, leaf values) and walked by one compiled loop
  (numba). LightGBM keeps each tree's arrays in their own heap blocks, so its walk of
  16,800 trees is bound by cache misses; the packed arrays are read in order. Measured on
  a 140-booster model: 0.47 ms CPU median against 2.5 ms for the C path below, identical
  scores (``docs/forecast.md``).
* :class:`FastBoosters` — LightGBM's own single-row C path,
  ``LGBM_BoosterPredictForMatSingleRowFast``: the configuration is parsed once per booster
  (``...FastInit``) and each call walks that booster's trees. Called through the library
  handle the ``lightgbm`` package loads (``lightgbm.basic._LIB``).
* neither (no numba, and that private surface moved): ``Booster.predict`` per booster.

:func:`single_row` picks the first that is available for the given boosters.

**Exactness.** The packed walk is LightGBM's ``Tree::NumericalDecision`` (``tree.h``):
a NaN reads as 0 unless the split's missing type is NaN; a split whose missing type is
Zero (and value within ±1e-35) or NaN (and value NaN) sends the row to its default side;
otherwise ``value <= threshold`` goes left. Like LightGBM's dense-row reader, inputs within
±1e-35 of zero are read as 0. Leaf values are added in tree order from 0, as
``GBDT::PredictRaw`` does, and the quantile objective's output is the raw score. Thresholds
and leaf values come from the booster's model text, written with round-trip precision, so
the scores are bit-equal to ``Booster.predict`` (tested on random rows with NaN, zeros and
values far outside the training range). Categorical splits and linear trees are not
packed: such boosters use the C path.
"""

from __future__ import annotations

import ctypes
import re
import threading
from collections.abc import Callable, Sequence
from typing import Any

import lightgbm as lgb
import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

_C_API_DTYPE_FLOAT64 = 1  # c_api.h
_C_API_PREDICT_NORMAL = 0
# LightGBM's kZeroThreshold (a float 1e-35 in meta.h), as the double it compares with
ZERO_THRESHOLD = float(np.float32(1e-35))
_MISSING_ZERO, _MISSING_NAN = 1, 2  # bits 2-3 of decision_type
_DEFAULT_LEFT = 2  # bit 1 of decision_type
_CATEGORICAL = 1  # bit 0 of decision_type

_TREE = re.compile(r"^Tree=\d+$", re.M)
_KEYS: tuple[str, ...] = ("num_leaves", "num_cat", "is_linear", "split_feature", "threshold")
_KEYS += ("decision_type", "left_child", "right_child", "leaf_value")
_LINE = re.compile(r"^(" + "|".join(_KEYS) + r")=(.*)$", re.M)


def _lib() -> ctypes.CDLL | None:
    lib = getattr(lgb.basic, "_LIB", None)
    if lib is None or not hasattr(lib, "LGBM_BoosterPredictForMatSingleRowFast"):
        return None
    return lib  # type: ignore[no-any-return]


def _walk_trees(
    x: FloatArray,
    roots: IntArray,
    tree_row: IntArray,
    tree_out: IntArray,
    feat: npt.NDArray[np.int32],
    thr: FloatArray,
    left: npt.NDArray[np.int32],
    right: npt.NDArray[np.int32],
    dtype: npt.NDArray[np.uint8],
    leaf: FloatArray,
    out: FloatArray,
) -> None:
    """Add tree ``t``'s leaf on row ``tree_row[t]`` to ``out[tree_out[t]]``, trees in order (compiled)."""
    for t in range(roots.size):
        node = roots[t]
        r = tree_row[t]
        while node >= 0:
            v = x[r, feat[node]]
            d = dtype[node]
            missing = (d >> 2) & 3
            if np.isnan(v):
                if missing == _MISSING_NAN:
                    node = left[node] if d & _DEFAULT_LEFT else right[node]
                    continue
                v = 0.0
            if missing == _MISSING_ZERO and -ZERO_THRESHOLD <= v <= ZERO_THRESHOLD:
                node = left[node] if d & _DEFAULT_LEFT else right[node]
            elif v <= thr[node]:
                node = left[node]
            else:
                node = right[node]
        out[tree_out[t]] += leaf[-node - 1]


_WALK: Callable[..., Any] | None = None
_WALK_TRIED = False
_WALK_LOCK = threading.Lock()


def _walker() -> Callable[..., Any] | None:
    """The compiled tree walk, or None without numba (compiled once per process, cached on disk)."""
    global _WALK, _WALK_TRIED
    with _WALK_LOCK:
        if _WALK_TRIED:
            return _WALK
        _WALK_TRIED = True
        try:
            import numba

            # cache=True: compiled once per machine (about 2 s), later loaded from __pycache__
            fn = numba.njit(cache=True, nogil=True)(_walk_trees)
            one, i1, i4 = np.zeros(1), np.zeros(1, np.int64), np.zeros(1, np.int32)
            fn(np.zeros((1, 1)), -i1 - 1, i1, i1, i4, one, i4, i4, np.zeros(1, np.uint8), one, one.copy())
            _WALK = fn
        except Exception:  # noqa: BLE001 - no numba, or it cannot compile here: the C path serves
            _WALK = None
        return _WALK


def available() -> bool:
    """True when a fast single-row path (packed trees or LightGBM's C path) can be used."""
    return _lib() is not None or _walker() is not None


class PackedTrees:
    """Boosters ``boosters[g]``, each read on row ``row_of[g]``, as flat arrays and one compiled walk.

    Raises ``ValueError`` for a tree it cannot pack (categorical split, linear tree) and
    ``RuntimeError`` without numba; :func:`single_row` then uses :class:`FastBoosters`.
    """

    def __init__(self, boosters: Sequence[lgb.Booster], row_of: Sequence[int], n_features: int) -> None:
        walk = _walker()
        if walk is None:
            raise RuntimeError("numba is not available for the packed tree walk")
        self._walk = walk
        self.n_features = int(n_features)
        self.n_out = len(boosters)
        fields: dict[str, list[str]] = {k: [] for k in _KEYS}
        tree_out: list[int] = []
        for g, b in enumerate(boosters):
            text = b.model_to_string(num_iteration=-1)
            text = text[: text.index("end of trees")]
            head = text[: text.index("\nTree=")] if "\nTree=" in text else text
            # one output per booster, its raw score as the prediction (what the quantile loss gives)
            if (
                "\nnum_tree_per_iteration=1\n" not in head
                or "\nobjective=quantile" not in head
                or "\naverage_output" in head
            ):
                raise ValueError("only single-output quantile boosters are packed")
            n_trees = len(_TREE.findall(text))
            found: dict[str, list[str]] = {k: [] for k in _KEYS}
            for k, v in _LINE.findall(text):
                found[k].append(v)
            for k in ("num_cat", "is_linear"):  # optional lines (older model texts)
                found[k] = found[k] or ["0"] * n_trees
            if any(len(v) != n_trees for v in found.values()):
                raise ValueError(f"unexpected model text: not one line of each of {_KEYS} per tree")
            for k in _KEYS:
                fields[k].extend(found[k])
            tree_out.extend([g] * n_trees)
        n_leaves = np.array(fields["num_leaves"], dtype=np.int64)
        if (np.array(fields["num_cat"], dtype=np.int64) > 0).any() or (
            np.array(fields["is_linear"], dtype=np.int64) > 0
        ).any():
            raise ValueError("categorical splits or linear trees are not packed")

        def numbers(key: str, kind: type) -> npt.NDArray[Any]:
            # one C parse of every tree's values (round-trip decimal text to the same doubles)
            return np.fromstring(" ".join(v for v in fields[key] if v), dtype=kind, sep=" ")

        n_nodes = np.maximum(n_leaves - 1, 0)
        node_at = np.concatenate([[0], np.cumsum(n_nodes)])
        leaf_at = np.concatenate([[0], np.cumsum(n_leaves)])
        self.feat = numbers("split_feature", np.int64).astype(np.int32)
        self.thr = numbers("threshold", np.float64)
        self.dtype = numbers("decision_type", np.int64).astype(np.uint8)
        if (self.dtype & _CATEGORICAL).any():
            raise ValueError("categorical splits are not packed")
        leaf = numbers("leaf_value", np.float64)
        if self.feat.size != node_at[-1] or leaf.size != leaf_at[-1] or self.thr.size != self.feat.size:
            raise ValueError("unexpected model text: node or leaf counts do not match num_leaves")
        if self.feat.size and (self.feat.max() >= n_features or self.feat.min() < 0):
            raise ValueError(f"a split reads feature {int(self.feat.max())}, the rows have {n_features}")
        tree_of_node = np.repeat(np.arange(n_leaves.size), n_nodes)

        def children(key: str) -> npt.NDArray[np.int32]:
            c = numbers(key, np.int64)  # local: node >= 0, leaf l as ~l = -l - 1
            glob = np.where(c >= 0, c + node_at[tree_of_node], -(leaf_at[tree_of_node] + ~c) - 1)
            return np.asarray(glob, dtype=np.int32)

        self.left, self.right = children("left_child"), children("right_child")
        # a stump (one leaf) has no node: its root is its leaf, coded -leaf - 1
        self.roots = np.where(n_leaves > 1, node_at[:-1], -leaf_at[:-1] - 1).astype(np.int64)
        self.leaf = leaf
        self.tree_out = np.asarray(tree_out, dtype=np.int64)
        self.tree_row = np.asarray(row_of, dtype=np.int64)[self.tree_out]
        self.row_of = np.asarray(row_of, dtype=np.int64)

    def predict(self, x: FloatArray) -> FloatArray:
        """Raw score of every booster, ``(n_boosters,)``; ``x`` is ``(n_rows, n_features)``."""
        xc = np.ascontiguousarray(x, dtype=np.float64)
        if xc.ndim != 2 or xc.shape[1] != self.n_features:
            raise ValueError(f"expected (rows, {self.n_features}) features, got {xc.shape}")
        xc = np.where(np.abs(xc) <= ZERO_THRESHOLD, 0.0, xc)  # as LightGBM's dense-row reader
        out = np.zeros(self.n_out)  # per call: concurrent callers share nothing mutable
        self._walk(
            xc,
            self.roots,
            self.tree_row,
            self.tree_out,
            self.feat,
            self.thr,
            self.left,
            self.right,
            self.dtype,
            self.leaf,
            out,
        )
        return out


class FastBoosters:
    """Boosters ``boosters[g]``, each evaluated on row ``row_of[g]`` through LightGBM's C path.

    Each booster's ``FastConfig`` holds a prediction buffer of its own, so calls are
    serialised by a lock (one forecaster serving two threads stays correct). The handles
    are freed with this object; it is not pickled (:class:`Forecaster` rebuilds it).
    """

    def __init__(self, boosters: Sequence[lgb.Booster], row_of: Sequence[int], n_features: int) -> None:
        lib = _lib()
        if lib is None:
            raise RuntimeError("LightGBM's single-row fast C API is not available")
        self._lib = lib
        self._lock = threading.Lock()
        self.row_of = np.asarray(row_of, dtype=np.int64)
        self.n_features = int(n_features)
        self._boosters = list(boosters)  # keep the handles alive
        self._configs: list[ctypes.c_void_p] = []
        for b in self._boosters:
            cfg = ctypes.c_void_p()
            ret = lib.LGBM_BoosterPredictForMatSingleRowFastInit(
                b._handle,
                ctypes.c_int(_C_API_PREDICT_NORMAL),
                ctypes.c_int(0),
                ctypes.c_int(-1),
                ctypes.c_int(_C_API_DTYPE_FLOAT64),
                ctypes.c_int32(self.n_features),
                ctypes.c_char_p(b"num_threads=1"),
                ctypes.byref(cfg),
            )
            if ret != 0:
                raise RuntimeError(
                    f"LGBM_BoosterPredictForMatSingleRowFastInit failed: {lgb.basic._LIB.LGBM_GetLastError()}"
                )
            self._configs.append(cfg)
        self._out = np.zeros(1)
        self._out_ptr = self._out.ctypes.data_as(ctypes.POINTER(ctypes.c_double))
        self._out_len = ctypes.c_int64(0)

    def predict(self, x: FloatArray) -> FloatArray:
        """Raw score of every booster, ``(n_boosters,)``; ``x`` is ``(n_rows, n_features)``."""
        xc = np.ascontiguousarray(x, dtype=np.float64)
        if xc.shape[1] != self.n_features:
            raise ValueError(f"expected {self.n_features} features, got {xc.shape[1]}")
        base = xc.ctypes.data
        stride = xc.strides[0]
        out = np.empty(len(self._configs))
        fn = self._lib.LGBM_BoosterPredictForMatSingleRowFast
        with self._lock:
            for g, cfg in enumerate(self._configs):
                fn(
                    cfg,
                    ctypes.c_void_p(base + int(self.row_of[g]) * stride),
                    ctypes.byref(self._out_len),
                    self._out_ptr,
                )
                out[g] = self._out[0]
        return out

    def __getstate__(self) -> dict[str, Any]:
        raise TypeError("FastBoosters holds LightGBM C handles of this process; rebuild it instead")

    def __del__(self) -> None:
        free = getattr(self, "_lib", None)
        for cfg in getattr(self, "_configs", []):
            if free is not None:
                free.LGBM_FastConfigFree(cfg)


def single_row(
    boosters: Sequence[lgb.Booster], row_of: Sequence[int], n_features: int
) -> PackedTrees | FastBoosters | None:
    """The fastest available single-row evaluator of ``boosters`` (None: use ``Booster.predict``)."""
    try:
        return PackedTrees(boosters, row_of, n_features)
    except (RuntimeError, ValueError):
        pass
    if _lib() is not None:
        return FastBoosters(boosters, row_of, n_features)
    return None
