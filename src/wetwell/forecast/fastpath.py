"""Single-issue-time prediction of many LightGBM boosters, fast enough for the control loop.

``Booster.predict`` on a one-row array spends ~40 µs per call on Python-side checks and
parameter parsing; a forecaster has H × n_quantiles boosters (140 by default). LightGBM's
C API has a path made for this case, ``LGBM_BoosterPredictForMatSingleRowFast``: the
configuration is parsed once (``...FastInit``) and each call only walks the trees.

This module calls it through the library handle the ``lightgbm`` package already loads
(``lightgbm.basic._LIB``), with the booster handles it owns. If that private surface ever
moves, :func:`available` is False and callers use ``Booster.predict``.
"""

from __future__ import annotations

import ctypes
from collections.abc import Sequence

import lightgbm as lgb
import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]

_C_API_DTYPE_FLOAT64 = 1  # c_api.h
_C_API_PREDICT_NORMAL = 0


def _lib() -> ctypes.CDLL | None:
    lib = getattr(lgb.basic, "_LIB", None)
    if lib is None or not hasattr(lib, "LGBM_BoosterPredictForMatSingleRowFast"):
        return None
    return lib  # type: ignore[no-any-return]


def available() -> bool:
    """True when the fast single-row C path can be used."""
    return _lib() is not None


class FastBoosters:
    """Boosters ``boosters[g]``, each evaluated on row ``row_of[g]`` of a feature matrix."""

    def __init__(self, boosters: Sequence[lgb.Booster], row_of: Sequence[int], n_features: int) -> None:
        lib = _lib()
        if lib is None:
            raise RuntimeError("LightGBM's single-row fast C API is not available")
        self._lib = lib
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
        for g, cfg in enumerate(self._configs):
            fn(
                cfg,
                ctypes.c_void_p(base + int(self.row_of[g]) * stride),
                ctypes.byref(self._out_len),
                self._out_ptr,
            )
            out[g] = self._out[0]
        return out

    def __del__(self) -> None:
        free = getattr(self, "_lib", None)
        for cfg in getattr(self, "_configs", []):
            if free is not None:
                free.LGBM_FastConfigFree(cfg)
