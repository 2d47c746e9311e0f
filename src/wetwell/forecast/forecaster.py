"""The direct multi-step strategy: one quantile regressor per lead time (DIGEST §3).

A :class:`Forecaster` works on a plain intake series ``inflow_m3h`` [m³/h] with a
uniform DatetimeIndex (the step is inferred; missing rows become NaN). It

* ``fit(series)`` — one regressor per lead ``k = 1 … H``, on rows whose features and
  target are all known (the others are counted in ``fit_report``);
* ``predict_quantiles(series)`` — a frame indexed by (``issue_time``, ``lead``) with one
  column per quantile (``q0.05`` …) [m³/h];
* ``predict_one(history_m3h, issue_time)`` — ``(n_quantiles, H)`` for the control loop,
  from the last :attr:`history_steps` values.

``save(folder)`` writes ``forecaster.json`` (kind, step, horizon, quantiles, lags,
features, hyper-parameters, fit report) beside the model files; :func:`load_forecaster`
reads it back.
"""

from __future__ import annotations

import json
import os
from collections import deque
from collections.abc import Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import pandas as pd

from wetwell.errors import ConfigError, DataError, ModelError
from wetwell.forecast import fastpath
from wetwell.forecast import features as ft
from wetwell.forecast.models import (
    KINDS,
    GradientBoosted,
    QuantileRegressor,
    load_regressor,
    make_regressor,
    qlabel,
)

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]

DEFAULT_QUANTILES = (0.05, 0.10, 0.25, 0.50, 0.75, 0.90, 0.95)
MANIFEST = "forecaster.json"
FORMAT_VERSION = 1


def default_jobs() -> int:
    """Cores this process may run on (the default for parallel lead fits)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def _fitted(reg: QuantileRegressor, x: FloatArray, y: FloatArray) -> QuantileRegressor:
    reg.fit(x, y)
    return reg


def default_features(kind: str, n_lags: int) -> tuple[str, ...]:
    """What each model reads: benchmarks read one column, the learners the full set."""
    if kind == "persistence":
        return ("lag1",)
    if kind == "cond_by_hour":
        return ("hour",)
    return ft.all_features(n_lags)


class Forecaster:
    """Quantile forecasts of the intake for leads ``1 … horizon`` (direct strategy).

    Parameters
    ----------
    kind : one of ``gbt``, ``lqr``, ``cond_by_hour``, ``persistence``.
    horizon : number of lead steps ``H``.
    quantiles : nominal proportions, ascending, in (0, 1).
    n_lags : recent values used as lags ``L``.
    features : feature names (see :mod:`wetwell.forecast.features`); default per kind.
    params : model hyper-parameters (GBT only).
    n_jobs : GBT leads fitted side by side, one LightGBM thread each (threads: LightGBM
        releases the GIL); default :func:`default_jobs`. Results do not depend on it.
    max_rows : cap on training rows per lead (a seeded random subsample), or None.
    only_leads : fit just these leads (tuning uses it to save fits); default ``1 … horizon``.
    """

    def __init__(
        self,
        kind: str,
        horizon: int = 20,
        quantiles: Sequence[float] = DEFAULT_QUANTILES,
        n_lags: int = 8,
        features: Sequence[str] | None = None,
        params: dict[str, Any] | None = None,
        n_jobs: int | None = None,
        seed: int = 0,
        max_rows: int | None = None,
        only_leads: Sequence[int] | None = None,
    ) -> None:
        if kind not in KINDS:
            raise ConfigError(f"unknown forecaster kind {kind!r}; choose one of {', '.join(KINDS)}")
        q = tuple(float(x) for x in quantiles)
        if not q or any(not 0 < x < 1 for x in q) or list(q) != sorted(set(q)):
            raise ConfigError(f"quantiles must be distinct, ascending and inside (0, 1), got {list(q)}")
        if n_lags < 1:
            raise ConfigError(f"n_lags must be at least 1, got {n_lags}")
        self.kind = kind
        self.horizon = int(horizon)
        self._leads = (
            sorted(int(k) for k in only_leads) if only_leads is not None else list(range(1, self.horizon + 1))
        )
        if not self._leads or self._leads[0] < 1 or self._leads[-1] > self.horizon:
            raise ConfigError(f"only_leads must lie in 1…{self.horizon}, got {only_leads}")
        self.quantiles = q
        self.n_lags = int(n_lags)
        self.features = tuple(features) if features is not None else default_features(kind, n_lags)
        self.params = dict(params or {})
        self.n_jobs = default_jobs() if n_jobs is None else max(1, int(n_jobs))
        self.seed = seed
        self.max_rows = max_rows
        self.step_s: float | None = None
        self.regressors: list[QuantileRegressor] = []
        self.fit_report: dict[str, Any] = {}
        self._fast: fastpath.FastBoosters | None = None
        if kind == "persistence" and self.features != ("lag1",):
            raise ConfigError(f"persistence reads only lag1, got features {self.features}")
        if kind == "cond_by_hour" and self.features != ("hour",):
            raise ConfigError(f"cond_by_hour reads only hour, got features {self.features}")

    # ------------------------------------------------------------ properties

    @property
    def leads(self) -> list[int]:
        return list(self._leads)

    @property
    def point_only(self) -> bool:
        """True for persistence: its quantiles are copies of one point forecast."""
        return self.kind == "persistence"

    @property
    def history_steps(self) -> int:
        """Recent values ``predict_one`` needs, the issue-time value last."""
        return ft.history_steps(self._step(), self.n_lags)

    @property
    def columns(self) -> list[str]:
        return [qlabel(t) for t in self.quantiles]

    def _step(self) -> float:
        if self.step_s is None:
            raise ModelError(f"{self.kind}: the forecaster is not fitted (no step_s); call fit() first")
        return self.step_s

    # ------------------------------------------------------------ fit / predict

    def design(
        self, w_m3h: FloatArray, t0_ns: int, issue_idx: npt.NDArray[np.int64], lead: int
    ) -> FloatArray:
        """Feature matrix ``(len(issue_idx), n_features)`` for one lead."""
        return ft.feature_block(w_m3h, t0_ns, self._step(), issue_idx, [lead], self.features)[0]

    def fit(
        self, inflow_m3h: pd.Series, rows: BoolArray | None = None, rng: np.random.Generator | None = None
    ) -> Forecaster:
        """Fit one regressor per lead on issue rows where ``rows`` is True (default all).

        Rows with any missing feature or target are excluded and counted per lead in
        ``fit_report``. ``rng`` draws the subsample when ``max_rows`` caps the rows.
        """
        series, step_s = ft.uniform_series(inflow_m3h)
        ft.check_horizon(step_s, self.horizon)
        self.step_s = step_s
        w = series.to_numpy(dtype=float)
        t0 = int(series.index[0].value)
        mask = np.ones(w.size, dtype=bool) if rows is None else self._align_rows(rows, series, inflow_m3h)
        idx = np.flatnonzero(mask)
        rng = rng or np.random.default_rng(self.seed)
        used, excluded = [], []
        jobs = self.n_jobs if self.kind == "gbt" else 1
        self._fast = None
        with ThreadPoolExecutor(max_workers=jobs) as pool:
            pending: deque[Future[QuantileRegressor]] = deque()
            done: list[QuantileRegressor] = []
            for k in self.leads:
                x = self.design(w, t0, idx, k)
                y = ft.targets(w, idx, k)
                ok = np.isfinite(x).all(axis=1) & np.isfinite(y)
                if ok.sum() < 10 * (len(self.features) + 1):
                    raise DataError(
                        f"{self.kind}: only {int(ok.sum())} complete rows for lead {k} (of {idx.size} selected); "
                        "need more valid intake history"
                    )
                sel = np.flatnonzero(ok)
                if self.max_rows is not None and sel.size > self.max_rows:
                    sel = np.sort(rng.choice(sel, size=self.max_rows, replace=False))
                reg = make_regressor(self.kind, self.quantiles, self.params, self.n_jobs, self.seed + k)
                pending.append(pool.submit(_fitted, reg, x[sel], y[sel]))
                used.append(int(sel.size))
                excluded.append(int((~ok).sum()))
                while len(pending) > jobs:  # bound the design matrices held at once
                    done.append(pending.popleft().result())
            done.extend(f.result() for f in pending)
        self.regressors = done
        self.fit_report = {
            "rows_selected": int(idx.size),
            "rows_used_per_lead": used,
            "rows_excluded_missing_per_lead": excluded,
            "period": [str(series.index[idx[0]]), str(series.index[idx[-1]])],
        }
        return self

    @staticmethod
    def _align_rows(rows: BoolArray, series: pd.Series, original: pd.Series) -> BoolArray:
        rows = np.asarray(rows, dtype=bool)
        if rows.size == series.size:
            return rows
        if rows.size == original.size:
            return np.asarray(pd.Series(rows, index=original.index).reindex(series.index, fill_value=False))
        raise DataError(f"rows mask has {rows.size} entries, the intake series {original.size}")

    def predict_array(
        self, inflow_m3h: pd.Series, rows: BoolArray | None = None, impute: bool = False
    ) -> tuple[pd.DatetimeIndex, FloatArray, int]:
        """Quantiles ``(n_issue, H, n_quantiles)`` at the selected issue rows [m³/h].

        Without ``impute`` a row with a missing feature gets NaN. With ``impute`` missing
        features are filled from values known at issue time
        (:func:`~wetwell.forecast.features.impute_backward`). Returns the issue times,
        the array and the number of (row, lead) pairs that were imputed or left NaN.
        """
        series, step_s = ft.uniform_series(inflow_m3h)
        if abs(step_s - self._step()) > 1e-9:
            raise ModelError(
                f"the series has a {step_s:g} s step but the {self.kind} forecaster was fitted at "
                f"{self._step():g} s; refit on this station's grid"
            )
        w = series.to_numpy(dtype=float)
        t0 = int(series.index[0].value)
        mask = np.ones(w.size, dtype=bool) if rows is None else self._align_rows(rows, series, inflow_m3h)
        idx = np.flatnonzero(mask)
        out = np.full((idx.size, len(self.leads), len(self.quantiles)), np.nan)
        n_missing = 0
        for a, (k, reg) in enumerate(zip(self.leads, self.regressors, strict=True)):
            x = self.design(w, t0, idx, k)
            if impute:
                x, n = ft.impute_backward(x, self.features)
                n_missing += n
            ok = np.isfinite(x).all(axis=1)
            n_missing += 0 if impute else int((~ok).sum())
            if ok.any():
                out[ok, a, :] = reg.predict(x[ok])
        return pd.DatetimeIndex(series.index[idx]), out, n_missing

    def predict_quantiles(
        self, inflow_m3h: pd.Series, rows: BoolArray | None = None, impute: bool = False
    ) -> pd.DataFrame:
        """Frame indexed by (``issue_time``, ``lead``), one column per quantile (``q0.25``) [m³/h]."""
        times, q, _ = self.predict_array(inflow_m3h, rows, impute)
        index = pd.MultiIndex.from_product([times, self.leads], names=["issue_time", "lead"])
        return pd.DataFrame(q.reshape(-1, len(self.quantiles)), index=index, columns=self.columns)

    def predict_one(self, history_m3h: npt.ArrayLike, issue_time: pd.Timestamp) -> FloatArray:
        """Quantiles ``(n_quantiles, n_leads)`` [m³/h] for one issue time, the control-loop path.

        ``history_m3h`` holds at least :attr:`history_steps` values on the grid, the last
        one at ``issue_time``. Missing values are filled from earlier ones (see
        :func:`~wetwell.forecast.features.impute_backward`).
        """
        h = np.asarray(history_m3h, dtype=float)
        need = self.history_steps
        if h.ndim != 1 or h.size < need:
            raise DataError(
                f"predict_one needs the last {need} intake values (1-D, the issue time last), got shape {h.shape}"
            )
        h = h[-need:]
        if np.isnan(h).any():
            if np.isnan(h).all():
                raise DataError("predict_one: the whole intake history is missing; no forecast can be issued")
            h = pd.Series(h).ffill().to_numpy()  # backward-looking: each gap takes the value before it
        step_ns = int(round(self._step() * 1e9))
        t_issue = pd.Timestamp(issue_time)
        t_issue = t_issue.tz_localize("UTC") if t_issue.tzinfo is None else t_issue
        t0 = int(t_issue.value) - (need - 1) * step_ns
        x = ft.feature_block(h, t0, self._step(), np.array([need - 1]), self.leads, self.features)[:, 0, :]
        x, _ = ft.impute_backward(x, self.features)
        if self.kind == "gbt" and fastpath.available():
            return self._predict_one_fast(x)
        out = np.empty((len(self.quantiles), len(self.leads)))
        for a, reg in enumerate(self.regressors):
            out[:, a] = reg.predict(x[a : a + 1])[0]
        return out

    def _predict_one_fast(self, x: FloatArray) -> FloatArray:
        """Every booster on its lead's row through LightGBM's single-row C path."""
        regs = [r for r in self.regressors if isinstance(r, GradientBoosted)]
        if self._fast is None:
            boosters = [b for r in regs for b in r.boosters]
            rows = [a for a, r in enumerate(regs) for _ in r.boosters]
            self._fast = fastpath.FastBoosters(boosters, rows, len(self.features))
        raw = self._fast.predict(x).reshape(len(self.leads), len(self.quantiles))
        base = np.array([r._offset(x[a : a + 1])[0] for a, r in enumerate(regs)])
        return np.sort(raw + base[:, None], axis=1).T

    # ------------------------------------------------------------ persistence of the model

    def manifest(self) -> dict[str, Any]:
        return {
            "format_version": FORMAT_VERSION,
            "kind": self.kind,
            "step_s": self._step(),
            "horizon": self.horizon,
            "leads": self.leads,
            "quantiles": list(self.quantiles),
            "n_lags": self.n_lags,
            "features": list(self.features),
            "history_steps": self.history_steps,
            "params": self.params,
            "max_rows": self.max_rows,
            "fit_report": self.fit_report,
        }

    def save(self, folder: str | Path, extra: dict[str, Any] | None = None) -> Path:
        """Write model files and ``forecaster.json`` into ``folder``; returns the manifest path."""
        if not self.regressors:
            raise ModelError(f"{self.kind}: nothing to save, the forecaster is not fitted")
        out = Path(folder)
        out.mkdir(parents=True, exist_ok=True)
        man = self.manifest()
        man["lead_models"] = [
            reg.save(out, f"k{k:02d}") for k, reg in zip(self.leads, self.regressors, strict=True)
        ]
        man.update(extra or {})
        path = out / MANIFEST
        path.write_text(json.dumps(man, indent=1))
        return path


def load_forecaster(folder: str | Path, model: str = "gbt") -> Forecaster:
    """A fitted forecaster from ``folder/forecaster.json`` or ``folder/<model>/forecaster.json``."""
    base = Path(folder)
    path = base / MANIFEST
    if not path.is_file():
        path = base / model / MANIFEST
    if not path.is_file():
        raise ModelError(
            f"{base}: no {MANIFEST} (nor {model}/{MANIFEST}); run `wetwell forecast fit --out {base}`"
        )
    try:
        man = json.loads(path.read_text())
        f = Forecaster(
            man["kind"],
            horizon=man["horizon"],
            quantiles=man["quantiles"],
            n_lags=man["n_lags"],
            features=man["features"],
            params=man["params"],
            max_rows=man.get("max_rows"),
            only_leads=man["leads"],
        )
        f.step_s = float(man["step_s"])
        f.fit_report = man.get("fit_report", {})
        f.regressors = [
            load_regressor(f.kind, f.quantiles, path.parent, state, f.params) for state in man["lead_models"]
        ]
    except (KeyError, TypeError, ValueError) as err:
        raise ModelError(f"{path}: malformed manifest ({err!r}); refit with `wetwell forecast fit`") from None
    if len(f.regressors) != len(f.leads):
        raise ModelError(f"{path}: {len(f.regressors)} lead models for leads {f.leads}; refit")
    return f
