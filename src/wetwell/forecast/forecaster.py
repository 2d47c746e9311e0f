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
reads it back (format 1, written before calibration and time zones, loads as UTC with
no calibration shift, so it predicts exactly as it did).

**Calibration** (``calibration_frac > 0``): the last share of the selected rows in time
(after a purge of H rows) is held out; the models are fitted on the rest and, per lead
and quantile, the forecast is shifted by the ``τ``-quantile of the residuals
``y − q̂_τ`` on that window (split-conformal quantile regression), so that on it a
share ``τ`` of the observations falls below each quantile. :meth:`recalibrate` redraws
the shifts on a more recent window without refitting, so the service can keep them
current. Kind ``auto`` also picks, per lead on that window, the GBT, the LQR or their
mean by CRPS (after the shift), its candidates fitted on at most ``choice_rows`` rows
(every k-th), then fits only the chosen members on every selected row; with ``rain_fc``
among the features it also chooses whether the GBT reads the rain forecast (a GBT that
does not read it is fitted for the start each lead prefers, and scored beside the rest).

**Exogenous rain**: features ``rain_<X>h`` and ``rain_fc`` (see
:mod:`~wetwell.forecast.features`) read the series of an ``exog`` frame passed to
``fit``/``predict_*`` (columns ``rain_mm_h``, ``rain_fc_mm_h`` [mm/h], any step).
"""

from __future__ import annotations

import json
import os
import time
from collections import deque
from collections.abc import Mapping, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import pandas as pd
from threadpoolctl import threadpool_limits

from wetwell.errors import ConfigError, DataError, ModelError
from wetwell.forecast import conformal, fastpath
from wetwell.forecast import features as ft
from wetwell.forecast.metrics import crps_quantiles, rearrange
from wetwell.forecast.models import (
    BLEND_WEIGHTS,
    KINDS,
    Blend,
    GradientBoosted,
    QuantileRegressor,
    bag_mean,
    load_regressor,
    make_regressor,
    qlabel,
)

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]

DEFAULT_QUANTILES = (0.05, 0.10, 0.25, 0.50, 0.75, 0.90, 0.95)
MANIFEST = "forecaster.json"
FORMAT_VERSION = 2
# Issue rows ``auto`` fits its candidates on when choosing per lead (every k-th fit row, so
# all seasons stay in): the choice reads the window's CRPS, not full-size trees. A year of
# 2-min rows is thinned to one in 6 (12 min); a shorter history is not thinned at all.
CHOICE_ROWS = 40_000


@dataclass(frozen=True)
class _FastPlan:
    """The single-row path of a fitted gbt/auto model: boosters, bases, LQR members, weights.

    ``gbt_rows`` (leads with boosters) index ``gbt_base`` ``(n, 1 + n_features)`` (intercept,
    slopes); ``lqr_rows`` index ``lqr_coef`` ``(n, n_quantiles, 1 + n_features)``; ``weight``
    is the GBT weight per lead (1 for a plain GBT).
    """

    boosters: fastpath.PackedTrees | fastpath.FastBoosters | None
    gbt_rows: npt.NDArray[np.int64]
    gbt_base: FloatArray
    weight: FloatArray
    lqr_rows: npt.NDArray[np.int64]
    lqr_coef: FloatArray


def default_jobs() -> int:
    """Cores this process may run on (the default for parallel lead fits)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def _fitted(reg: QuantileRegressor, x: FloatArray, y: FloatArray) -> QuantileRegressor:
    reg.fit(x, y)
    return reg


def _fitted_new(reg: QuantileRegressor, x: FloatArray, y: FloatArray) -> QuantileRegressor:
    assert isinstance(reg, Blend)
    reg.fit_new(x, y)
    return reg


def _choice_label(start: str, rain_fc: bool, weight_gbt: float) -> str:
    """``auto``'s name of a candidate in ``forecaster.json``: ``flat/0.5``, ``linear-no_rain_fc/1``."""
    return f"{start}{'' if rain_fc else '-no_rain_fc'}/{weight_gbt:g}"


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
    params : model hyper-parameters (GBT only; ``n_bags`` > 1 averages that many seeded
        boosters per quantile).
    n_jobs : GBT leads fitted side by side, one LightGBM thread each (threads: LightGBM
        releases the GIL); default :func:`default_jobs`. Results do not depend on it.
    max_rows : cap on training rows per lead (a seeded random subsample), or None.
    only_leads : fit just these leads (tuning uses it to save fits); default ``1 … horizon``.
    timezone : the station's IANA time zone; the calendar features are its wall clock.
    calibration_frac : share of the selected rows (the latest) held out to calibrate the
        quantiles (and, for ``auto``, to choose the model per lead); 0 = none.
    adapt_rate : after the fit, keep the shifts calibrated as observations arrive
        (:func:`~wetwell.forecast.conformal.track_offsets`), step ``η`` = ``adapt_rate`` × the
        median's MAE on the calibration window, per lead; 0 = a fixed shift. Needs a
        calibration window.
    choice_rows : ``auto`` only: fit the candidates on at most this many issue rows (every
        k-th row before the window) to choose per lead, then only the chosen members on every
        row; None = the candidates on every row before the window.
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
        timezone: str = "UTC",
        calibration_frac: float = 0.0,
        adapt_rate: float = 0.0,
        choice_rows: int | None = CHOICE_ROWS,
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
        if not 0.0 <= calibration_frac < 0.9:
            raise ConfigError(f"calibration_frac must lie in [0, 0.9), got {calibration_frac}")
        if kind == "auto" and calibration_frac <= 0:
            raise ConfigError(
                "kind 'auto' chooses its model per lead on a calibration window; set calibration_frac > 0"
            )
        self.calibration_frac = float(calibration_frac)
        if not 0.0 <= adapt_rate <= 1.0:
            raise ConfigError(
                f"adapt_rate must lie in [0, 1] (a share of the median's MAE), got {adapt_rate}"
            )
        if adapt_rate > 0 and calibration_frac <= 0:
            raise ConfigError("adapt_rate > 0 tracks the calibration shifts; set calibration_frac > 0")
        self.adapt_rate = float(adapt_rate)
        min_choice = 20 * (len(self.features) + 1)  # twice what a lead's fit needs
        if choice_rows is not None and choice_rows < min_choice:
            raise ConfigError(
                f"choice_rows must be at least {min_choice} (20 per feature and the intercept), got "
                f"{choice_rows}; or None to fit the candidates on every row"
            )
        self.choice_rows = None if choice_rows is None else int(choice_rows)
        self.timezone = str(timezone)
        ft.local_ns(np.zeros(1, dtype=np.int64), self.timezone)  # an unknown zone fails here, not mid-fit
        # Calibration shift per lead and quantile [m³/h] (zero: none).
        self.offsets_m3h = np.zeros((len(self._leads), len(q)))
        # Tracking step per lead [m³/h] (zero: fixed shifts) and the live state of predict_one.
        self.adapt_step_m3h = np.zeros(len(self._leads))
        self._tracker: conformal.OnlineTracker | None = None
        self.calibration: dict[str, Any] = {}
        self.step_s: float | None = None
        self.regressors: list[QuantileRegressor] = []
        self.fit_report: dict[str, Any] = {}
        self._fast: _FastPlan | None = None
        self._history_steps: tuple[float, int] | None = None  # (step_s, steps): a cache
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
        step = self._step()
        if self._history_steps is None or self._history_steps[0] != step:  # read every control step
            rain = [
                ft._rain_window_steps(n, step)
                for n in self.features
                if n.startswith("rain_") and n != ft.RAIN_FORECAST
            ]
            self._history_steps = (step, max(ft.history_steps(step, self.n_lags), *rain, 2))
        return self._history_steps[1]

    @property
    def exog_needed(self) -> tuple[str, ...]:
        """The rain series this forecaster reads (``rain_mm_h``, ``rain_fc_mm_h``)."""
        return ft.exog_needed(self.features)

    @property
    def columns(self) -> list[str]:
        return [qlabel(t) for t in self.quantiles]

    def _step(self) -> float:
        if self.step_s is None:
            raise ModelError(f"{self.kind}: the forecaster is not fitted (no step_s); call fit() first")
        return self.step_s

    # ------------------------------------------------------------ fit / predict

    def design(
        self,
        w_m3h: FloatArray,
        t0_ns: int,
        issue_idx: npt.NDArray[np.int64],
        lead: int,
        exog: dict[str, FloatArray] | None = None,
    ) -> FloatArray:
        """Feature matrix ``(len(issue_idx), n_features)`` for one lead."""
        return ft.feature_block(
            w_m3h, t0_ns, self._step(), issue_idx, [lead], self.features, self.timezone, exog
        )[0]

    def _exog_grid(self, exog: pd.DataFrame | None, index: pd.DatetimeIndex) -> dict[str, FloatArray] | None:
        """The rain columns this forecaster reads, put on the intake's grid [mm/h]."""
        need = self.exog_needed
        if not need:
            return None
        if exog is None:
            raise DataError(
                f"{self.kind}: features {[n for n in self.features if n.startswith('rain_')]} need rain "
                f"series {list(need)} [mm/h]; pass exog= (from the station file's rain section)"
            )
        missing = [c for c in need if c not in exog.columns]
        if missing:
            raise DataError(
                f"{self.kind}: the rain frame has no column {missing} (found {list(exog.columns)})"
            )
        return {c: ft.rain_on_grid(exog[c], index) for c in need}

    def fit(
        self,
        inflow_m3h: pd.Series,
        rows: BoolArray | None = None,
        rng: np.random.Generator | None = None,
        exog: pd.DataFrame | None = None,
    ) -> Forecaster:
        """Fit one regressor per lead on issue rows where ``rows`` is True (default all).

        Rows with any missing feature or target are excluded and counted per lead in
        ``fit_report``. ``rng`` draws the subsample when ``max_rows`` caps the rows.
        With ``calibration_frac`` the latest rows calibrate instead (module docstring).
        ``exog`` holds the rain series the rain features read (any step, UTC index).
        """
        # One BLAS thread while fitting: statsmodels' IRLS (the LQR, alone or in a blend) runs
        # hundreds of small products (rows x ~15 features) per quantile, where OpenBLAS's
        # threads only wait on each other: measured 9-13 s CPU per lead (20,000 rows, 7
        # quantiles) with its default threads against 2-3.4 s with one, same coefficients.
        # LightGBM's OpenMP threads are not BLAS and keep their own setting.
        with threadpool_limits(limits=1, user_api="blas"):
            return self._fit(inflow_m3h, rows, rng, exog)

    def _fit(
        self,
        inflow_m3h: pd.Series,
        rows: BoolArray | None,
        rng: np.random.Generator | None,
        exog: pd.DataFrame | None,
    ) -> Forecaster:
        series, step_s = ft.uniform_series(inflow_m3h)
        ft.check_horizon(step_s, self.horizon)
        self.step_s = step_s
        w = series.to_numpy(dtype=float)
        t0 = int(series.index[0].value)
        xg = self._exog_grid(exog, pd.DatetimeIndex(series.index))
        mask = np.ones(w.size, dtype=bool) if rows is None else self._align_rows(rows, series, inflow_m3h)
        idx_all = np.flatnonzero(mask)
        idx, cal_idx = idx_all, idx_all[:0]
        skipped = ""
        if self.calibration_frac > 0:
            n_cal = int(round(self.calibration_frac * idx_all.size))
            cut = idx_all[idx_all.size - n_cal] if n_cal else w.size
            idx, cal_idx = idx_all[idx_all < cut - self.horizon], idx_all[idx_all >= cut]
            need_fit, need_cal = 10 * (len(self.features) + 1), 20 * len(self.quantiles)
            if idx.size < 2 * need_fit or cal_idx.size < need_cal:
                # too short to spare a calibration window: fit on every row, uncalibrated, and say so
                skipped = (
                    f"{idx_all.size} rows are too few to hold out a calibration window "
                    f"({cal_idx.size} calibration rows, need {need_cal}; {idx.size} fit rows, need "
                    f"{2 * need_fit}); the quantiles are not calibrated: give more history"
                )
                idx, cal_idx = idx_all, idx_all[:0]
        rng = rng or np.random.default_rng(self.seed)
        self._fast = None
        fit_idx, stride = self._choice_rows(idx) if self.kind == "auto" and not skipped else (idx, 1)
        # The thinned candidates keep the hyper-parameters as they are: dividing min_data_in_leaf
        # by the stride (finer trees on fewer rows) was tried and scored worse out of sample
        # (benchmarks/results/forecast_choice.md).
        cpu = time.process_time()  # CPU of every thread, per stage of the fit, in fit_report
        rng_state = rng.bit_generator.state  # the rows a later candidate is fitted on are the same
        self.regressors, used, excluded = self._fit_leads(w, t0, fit_idx, xg, rng, None)
        cpu_s = {"fit": time.process_time() - cpu}
        self.offsets_m3h = np.zeros((len(self.leads), len(self.quantiles)))
        self.adapt_step_m3h = np.zeros(len(self.leads))
        self._tracker = None
        self.fit_report = {
            "rows_selected": int(idx_all.size),
            "rows_fitted_span": int(idx.size),
            "rows_used_per_lead": used,
            "rows_excluded_missing_per_lead": excluded,
            "period": [str(series.index[idx_all[0]]), str(series.index[idx_all[-1]])],
            "cpu_s": cpu_s,
        }
        self.calibration = {"skipped": skipped} if skipped else {}
        if self.calibration_frac > 0 and not skipped:
            known = None
            if self.kind == "auto" and self._rain_fc_col is not None:
                cpu = time.process_time()
                known = self._fit_muted(w, t0, fit_idx, cal_idx, xg, rng_state)
                cpu_s["rain_fc_candidates"] = time.process_time() - cpu
            cpu = time.process_time()
            self._calibrate(w, t0, cal_idx, xg, choose=self.kind == "auto", known=known)
            cpu_s["calibrate"] = time.process_time() - cpu
            if "skipped" not in self.calibration:
                self.calibration["window"] = [str(series.index[cal_idx[0]]), str(series.index[cal_idx[-1]])]
                if self.kind == "auto":
                    # The choice and the shifts are drawn; now the chosen members learn from every
                    # selected row, the latest (the calibration window) included: on the hourly
                    # series the 20 % held out cost 2-4 % CRPS. The shifts were drawn for the
                    # model fitted without the window (on thinned rows for a long history);
                    # tracking (adapt_rate) corrects what that changes, and the fixed shift is
                    # kept as drawn. Only the chosen members are fitted at full size.
                    self.calibration["choice"] = {"stride": stride, "rows_per_lead": used}
                    chosen = [
                        self._chosen(reg, k) for k, reg in zip(self.leads, self.regressors, strict=True)
                    ]
                    cpu = time.process_time()
                    self.regressors, used, excluded = self._fit_leads(w, t0, idx_all, xg, rng, chosen)
                    cpu_s["refit"] = time.process_time() - cpu
                    self.fit_report["rows_used_per_lead"] = used
                    self.fit_report["rows_excluded_missing_per_lead"] = excluded
                    self.fit_report["rows_fitted_span"] = int(idx_all.size)
                    self.calibration["refit_on_window"] = True
        return self

    def _choice_rows(self, idx: npt.NDArray[np.int64]) -> tuple[npt.NDArray[np.int64], int]:
        """The issue rows ``auto``'s candidates are fitted on, and the stride that thins them.

        Every ``stride``-th row of ``idx``, the latest kept, so at most :attr:`choice_rows`:
        thinning in time keeps every season of the fit period (a recent block would not).
        """
        if self.choice_rows is None or idx.size <= self.choice_rows:
            return idx, 1
        stride = -(-idx.size // self.choice_rows)
        return idx[(idx.size - 1) % stride :: stride], stride

    def _chosen(self, reg: QuantileRegressor, lead: int) -> QuantileRegressor:
        """A fresh, unfitted blend of the members ``reg`` chose (the candidates' trees are let go)."""
        assert isinstance(reg, Blend)
        fresh = Blend(
            self.quantiles,
            self.params,
            n_jobs=self.n_jobs,
            seed=self.seed + lead,
            rain_fc_col=self._rain_fc_col,
        )
        start, rain_fc = "linear" if reg.gbt.linear_base else "flat", not reg.gbt.muted
        if not rain_fc:
            fresh.add_muted(start)
        fresh.choose(start, reg.weight_gbt, rain_fc=rain_fc)
        return fresh

    @property
    def _rain_fc_col(self) -> int | None:
        """``auto``'s design column of the rain forecast, whose use it chooses per lead (None: not read)."""
        if self.kind != "auto" or ft.RAIN_FORECAST not in self.features:
            return None
        return self.features.index(ft.RAIN_FORECAST)

    def _window_rows(
        self, w: FloatArray, t0: int, cal_idx: npt.NDArray[np.int64], xg: dict[str, FloatArray] | None, k: int
    ) -> tuple[FloatArray, FloatArray]:
        """The complete rows (design, target) of lead ``k`` on the calibration window."""
        x = self.design(w, t0, cal_idx, k, xg)
        y = ft.targets(w, cal_idx, k)
        ok = np.isfinite(x).all(axis=1) & np.isfinite(y)
        return x[ok], y[ok]

    def _window_scores(
        self, reg: Blend, x: FloatArray, y: FloatArray, known: dict[tuple[str, bool], FloatArray]
    ) -> dict[tuple[str, bool, float], float]:
        """Window CRPS of every candidate of ``reg`` after its own conformal shift."""
        taus = np.asarray(self.quantiles)
        scores = {}
        for key, q in reg.candidates(x, known).items():
            off = conformal.conformal_shifts(y, q, taus)
            scores[key] = crps_quantiles(y, rearrange(q + off), self.quantiles)
        return scores

    def _fit_muted(
        self,
        w: FloatArray,
        t0: int,
        fit_idx: npt.NDArray[np.int64],
        cal_idx: npt.NDArray[np.int64],
        xg: dict[str, FloatArray] | None,
        rng_state: Mapping[str, Any],
    ) -> list[dict[tuple[str, bool], FloatArray]]:
        """``auto`` with the rain forecast: a GBT that does not read it, for the start each lead prefers.

        The candidates that read it are scored on the window; where a GBT (alone or blended)
        beats the LQR alone, its start gets a muted twin, fitted on the same rows (the same
        draw when ``max_rows`` caps them). Returns the GBT quantiles already predicted on the
        window per lead, for :meth:`_calibrate` to score without predicting them again.
        """
        known: list[dict[tuple[str, bool], FloatArray]] = []
        for k, reg in zip(self.leads, self.regressors, strict=True):
            assert isinstance(reg, Blend)
            x, y = self._window_rows(w, t0, cal_idx, xg, k)
            known.append({})
            if len(y) < 20 * len(self.quantiles):
                continue  # _calibrate skips the calibration and says why
            scores = self._window_scores(reg, x, y, known[-1])
            start, _, best = min(scores, key=lambda v: scores[v])
            if best > 0:
                reg.add_muted(start)
        if not any(
            (s, False) in reg.trees for reg in self.regressors if isinstance(reg, Blend) for s in Blend.STARTS
        ):
            return known
        rng = np.random.default_rng()
        rng.bit_generator.state = dict(rng_state)
        self._fit_leads(w, t0, fit_idx, xg, rng, self.regressors, new_only=True)
        return known

    def _fit_leads(
        self,
        w: FloatArray,
        t0: int,
        idx: npt.NDArray[np.int64],
        xg: dict[str, FloatArray] | None,
        rng: np.random.Generator,
        regs: list[QuantileRegressor] | None,
        new_only: bool = False,
    ) -> tuple[list[QuantileRegressor], list[int], list[int]]:
        """One regressor per lead fitted on rows ``idx`` (fresh ones, or ``regs`` refitted).

        Returns the regressors in lead order, the rows used and the rows excluded (a
        missing feature or target) per lead. GBT leads run side by side (``n_jobs``).
        ``new_only``: fit only the candidates added to ``regs``' blends (:meth:`Blend.fit_new`).
        """
        used, excluded = [], []
        jobs = self.n_jobs if self.kind in ("gbt", "auto") else 1
        with ThreadPoolExecutor(max_workers=jobs) as pool:
            pending: deque[Future[QuantileRegressor]] = deque()
            done: list[QuantileRegressor] = []
            for a, k in enumerate(self.leads):
                x = self.design(w, t0, idx, k, xg)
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
                reg = (
                    make_regressor(
                        self.kind, self.quantiles, self.params, self.n_jobs, self.seed + k, self._rain_fc_col
                    )
                    if regs is None
                    else regs[a]
                )
                pending.append(pool.submit(_fitted_new if new_only else _fitted, reg, x[sel], y[sel]))
                used.append(int(sel.size))
                excluded.append(int((~ok).sum()))
                while len(pending) > jobs:  # bound the design matrices held at once
                    done.append(pending.popleft().result())
            done.extend(f.result() for f in pending)
        return done, used, excluded

    def _calibrate(
        self,
        w: FloatArray,
        t0: int,
        cal_idx: npt.NDArray[np.int64],
        xg: dict[str, FloatArray] | None,
        choose: bool,
        known: list[dict[tuple[str, bool], FloatArray]] | None = None,
    ) -> None:
        """Per-lead conformal shifts (and, with ``choose``, the blend weight) from rows ``cal_idx``.

        ``known``: per lead, GBT quantiles already predicted on the window (:meth:`_fit_muted`).

        A window too short to calibrate every lead (fewer than 20 complete rows per quantile)
        leaves the model uncalibrated, and ``calibration["skipped"]`` says why: a short history
        still gets its forecasts, and its report says they are not calibrated.
        """
        taus = np.asarray(self.quantiles)
        offsets = np.zeros((len(self.leads), taus.size))
        steps = np.zeros(len(self.leads))
        per_lead = []
        rows = []
        for k in self.leads:
            rows.append(self._window_rows(w, t0, cal_idx, xg, k))
        short = [(k, len(y)) for k, (_, y) in zip(self.leads, rows, strict=True) if len(y) < 20 * taus.size]
        if short:
            k, n = short[0]
            self.calibration = {
                "skipped": f"only {n} complete calibration rows for lead {k} (need {20 * taus.size}); "
                "the quantiles are not calibrated: give more history or a larger calibration_frac"
            }
            return
        for a, (k, reg) in enumerate(zip(self.leads, self.regressors, strict=True)):
            x, y = rows[a]
            n = len(y)
            entry: dict[str, Any] = {"lead": k, "rows": n}
            if choose and isinstance(reg, Blend):
                scores = self._window_scores(reg, x, y, {} if known is None else known[a])
                start, rain, best = min(scores, key=lambda v: scores[v])
                reg.choose(start, best, rain_fc=rain)
                entry["weight_gbt"] = best
                entry["gbt_start"] = start if best > 0 else None
                # the chosen GBT's row (the LQR alone is shared), and every candidate
                entry["crps_by_weight_m3h"] = {
                    f"{v:g}": scores[(start, rain, v) if v > 0 else ("linear", True, 0.0)]
                    for v in BLEND_WEIGHTS
                }
                entry["crps_by_choice_m3h"] = {_choice_label(*c): v for c, v in scores.items()}
                if self._rain_fc_col is not None:
                    # does the kept GBT read the rain forecast (None: the LQR alone, which does)
                    entry["rain_fc"] = rain if best > 0 else None
                    # "without": the muted twin of the preferred start (None: the LQR alone won)
                    with_fc = min(v for c, v in scores.items() if c[1])
                    without = min((v for c, v in scores.items() if not c[1]), default=None)
                    entry["crps_rain_fc_m3h"] = {"with": with_fc, "without": without}
            q = reg.predict(x)
            offsets[a] = conformal.conformal_shifts(y, q, taus)
            med = int(np.argmin(np.abs(taus - 0.5)))
            steps[a] = conformal.step_sizes(y, rearrange(q + offsets[a])[:, med], self.adapt_rate)
            before = np.asarray((y[:, None] < q).mean(axis=0)) - taus
            entry["deviation_before"] = [round(float(d), 4) for d in before]
            per_lead.append(entry)
        self.offsets_m3h = offsets
        self.adapt_step_m3h = steps
        self._tracker = None
        self.calibration = {"rows": int(cal_idx.size), "per_lead": per_lead}
        if self.adapt_rate > 0:
            self.calibration["adapt"] = {"rate": self.adapt_rate, "step_m3h": steps.round(3).tolist()}

    def recalibrate(
        self, inflow_m3h: pd.Series, rows: BoolArray | None = None, exog: pd.DataFrame | None = None
    ) -> Forecaster:
        """Redraw the calibration shifts on ``rows`` of ``inflow_m3h`` (e.g. the last weeks), no refit.

        The models stay as fitted (for ``auto`` also the per-lead choice); only
        :attr:`offsets_m3h` moves, so the quantiles follow a drift of the intake.
        """
        series, step_s = self._on_grid(inflow_m3h)
        w = series.to_numpy(dtype=float)
        xg = self._exog_grid(exog, pd.DatetimeIndex(series.index))
        mask = np.ones(w.size, dtype=bool) if rows is None else self._align_rows(rows, series, inflow_m3h)
        window = self.calibration.get("window")
        self._calibrate(w, int(series.index[0].value), np.flatnonzero(mask), xg, choose=False)
        idx = np.flatnonzero(mask)
        self.calibration["window"] = [str(series.index[idx[0]]), str(series.index[idx[-1]])]
        self.calibration["fitted_window"] = window
        self._fast = None
        return self

    def _on_grid(self, inflow_m3h: pd.Series) -> tuple[pd.Series, float]:
        series, step_s = ft.uniform_series(inflow_m3h)
        if abs(step_s - self._step()) > 1e-9:
            raise ModelError(
                f"the series has a {step_s:g} s step but the {self.kind} forecaster was fitted at "
                f"{self._step():g} s; refit on this station's grid"
            )
        return series, step_s

    @staticmethod
    def _align_rows(rows: BoolArray, series: pd.Series, original: pd.Series) -> BoolArray:
        rows = np.asarray(rows, dtype=bool)
        if rows.size == series.size:
            return rows
        if rows.size == original.size:
            return np.asarray(pd.Series(rows, index=original.index).reindex(series.index, fill_value=False))
        raise DataError(f"rows mask has {rows.size} entries, the intake series {original.size}")

    def predict_array(
        self,
        inflow_m3h: pd.Series,
        rows: BoolArray | None = None,
        impute: bool = False,
        exog: pd.DataFrame | None = None,
        adapt: bool | None = None,
    ) -> tuple[pd.DatetimeIndex, FloatArray, int]:
        """Quantiles ``(n_issue, H, n_quantiles)`` at the selected issue rows [m³/h].

        Without ``impute`` a row with a missing feature gets NaN. With ``impute`` missing
        features are filled from values known at issue time
        (:func:`~wetwell.forecast.features.impute_backward`). Returns the issue times,
        the array and the number of (row, lead) pairs that were imputed or left NaN.
        ``adapt`` (default: when fitted with ``adapt_rate > 0``) issues the selected rows
        in time order with tracked shifts, each row's shift having seen the observations
        of the earlier rows' forecasts up to its issue time — what ``predict_one`` gives
        when called at those times in order.
        """
        series, _ = self._on_grid(inflow_m3h)
        w = series.to_numpy(dtype=float)
        t0 = int(series.index[0].value)
        xg = self._exog_grid(exog, pd.DatetimeIndex(series.index))
        mask = np.ones(w.size, dtype=bool) if rows is None else self._align_rows(rows, series, inflow_m3h)
        idx = np.flatnonzero(mask)
        track = self.adapt_step_m3h.any() if adapt is None else bool(adapt) and self.adapt_step_m3h.any()
        out = np.full((idx.size, len(self.leads), len(self.quantiles)), np.nan)
        n_missing = 0
        for a, (k, reg) in enumerate(zip(self.leads, self.regressors, strict=True)):
            x = self.design(w, t0, idx, k, xg)
            if impute:
                x, n = ft.impute_backward(x, self.features)
                n_missing += n
            ok = np.isfinite(x).all(axis=1)
            n_missing += 0 if impute else int((~ok).sum())
            if ok.any():
                out[ok, a, :] = reg.predict(x[ok]) if track else self._shifted(reg.predict(x[ok]), a)
        if track:
            y = np.stack([ft.targets(w, idx, k) for k in self.leads], axis=1)
            out, _ = conformal.track_offsets(
                out, y, idx, self.leads, self.quantiles, self.offsets_m3h, self.adapt_step_m3h
            )
        return pd.DatetimeIndex(series.index[idx]), out, n_missing

    def _shifted(self, q: FloatArray, a: int) -> FloatArray:
        """Lead ``a``'s quantiles with its calibration shift, re-sorted [m³/h]."""
        if not self.offsets_m3h[a].any():
            return q
        return rearrange(q + self.offsets_m3h[a])

    def predict_quantiles(
        self,
        inflow_m3h: pd.Series,
        rows: BoolArray | None = None,
        impute: bool = False,
        exog: pd.DataFrame | None = None,
        adapt: bool | None = None,
    ) -> pd.DataFrame:
        """Frame indexed by (``issue_time``, ``lead``), one column per quantile (``q0.25``) [m³/h]."""
        times, q, _ = self.predict_array(inflow_m3h, rows, impute, exog, adapt)
        index = pd.MultiIndex.from_product([times, self.leads], names=["issue_time", "lead"])
        return pd.DataFrame(q.reshape(-1, len(self.quantiles)), index=index, columns=self.columns)

    def predict_one(
        self,
        history_m3h: npt.ArrayLike,
        issue_time: pd.Timestamp,
        rain_history_mm_h: npt.ArrayLike | None = None,
        rain_forecast_mm_h: npt.ArrayLike | None = None,
    ) -> FloatArray:
        """Quantiles ``(n_quantiles, n_leads)`` [m³/h] for one issue time, the control-loop path.

        ``history_m3h`` holds at least :attr:`history_steps` values on the grid, the last
        one at ``issue_time``. Missing values are filled from earlier ones (see
        :func:`~wetwell.forecast.features.impute_backward`). With rain features,
        ``rain_history_mm_h`` holds the gauge on the same grid rows as the history (the
        last at ``issue_time``) and ``rain_forecast_mm_h`` the forecast intensity of the
        next ``horizon`` steps [mm/h]; missing rain counts as none.

        Fitted with ``adapt_rate > 0``, each call first scores the forecasts it issued
        earlier whose target time has come (from ``history_m3h``), moves the shifts
        (:class:`~wetwell.forecast.conformal.OnlineTracker`), then shifts this one: called
        once per grid step, in time order, it gives what ``predict_array`` gives.
        """
        h = np.asarray(history_m3h, dtype=float)
        need = self.history_steps
        if h.ndim != 1 or h.size < need:
            raise DataError(
                f"predict_one needs the last {need} intake values (1-D, the issue time last), got shape {h.shape}"
            )
        h = h[-need:]
        observed = h
        if np.isnan(h).any():
            if np.isnan(h).all():
                raise DataError("predict_one: the whole intake history is missing; no forecast can be issued")
            h = pd.Series(h).ffill().to_numpy()  # backward-looking: each gap takes the value before it
        step_ns = int(round(self._step() * 1e9))
        t_issue = pd.Timestamp(issue_time)
        t_issue = t_issue.tz_localize("UTC") if t_issue.tzinfo is None else t_issue
        t0 = int(t_issue.value) - (need - 1) * step_ns
        xg = self._exog_one(need, rain_history_mm_h, rain_forecast_mm_h)
        if xg is not None:  # the rain forecast reads rows after the issue row
            h = np.concatenate([h, np.full(self.horizon, np.nan)])
        x = ft.feature_block(
            h, t0, self._step(), np.array([need - 1]), self.leads, self.features, self.timezone, xg
        )[:, 0, :]
        x, _ = ft.impute_backward(x, self.features)
        track = bool(self.adapt_step_m3h.any())
        plan = self._fast_plan() if self.kind in ("gbt", "auto") else None
        if plan is not None and (plan.boosters is not None or plan.gbt_rows.size == 0):
            raw = self._predict_one_fast(x)  # (n_leads, n_quantiles), no shift
        else:
            raw = np.stack([reg.predict(x[a : a + 1])[0] for a, reg in enumerate(self.regressors)])
        if not track:
            return rearrange(raw + self.offsets_m3h).T
        if self._tracker is None:
            self._tracker = conformal.OnlineTracker(
                np.asarray(self.quantiles),
                np.asarray(self.leads, dtype=np.int64),
                self.offsets_m3h.copy(),
                self.adapt_step_m3h.copy(),
                step_ns,
            )
        return self._tracker.issue(raw, observed, int(t_issue.value)).T

    def _exog_one(
        self, need: int, past: npt.ArrayLike | None, ahead: npt.ArrayLike | None
    ) -> dict[str, FloatArray] | None:
        """The rain arrays of one issue time, on the rows ``history + horizon``, NaN as 0."""
        wanted = self.exog_needed
        if not wanted:
            return None
        n = need + self.horizon
        out: dict[str, FloatArray] = {}
        if ft.EXOG_RAIN in wanted:
            if past is None:
                raise DataError(f"predict_one: features {list(self.features)} need rain_history_mm_h")
            r = np.asarray(past, dtype=float)
            if r.ndim != 1 or r.size < need:
                raise DataError(f"predict_one needs the last {need} rain values [mm/h], got shape {r.shape}")
            out[ft.EXOG_RAIN] = np.concatenate([np.nan_to_num(r[-need:]), np.zeros(self.horizon)])
        if ft.EXOG_RAIN_FORECAST in wanted:
            if ahead is None:
                raise DataError(
                    "predict_one: the rain_fc feature needs rain_forecast_mm_h (next horizon steps)"
                )
            f = np.asarray(ahead, dtype=float)
            if f.ndim != 1 or f.size < self.horizon:
                raise DataError(
                    f"predict_one needs {self.horizon} rain-forecast values [mm/h], got {f.shape}"
                )
            out[ft.EXOG_RAIN_FORECAST] = np.concatenate([np.zeros(need), np.nan_to_num(f[: self.horizon])])
        return {k: v[:n] for k, v in out.items()}

    def _fast_plan(self) -> _FastPlan:
        """What the single-row path reads, gathered once per fitted model (not per call)."""
        if self._fast is not None:
            return self._fast
        n_f = len(self.features)
        gbt_rows: list[int] = []
        gbt_models: list[GradientBoosted] = []
        weight = np.ones(len(self.leads))
        lqr_rows: list[int] = []
        lqr_coef: list[FloatArray] = []
        for a, r in enumerate(self.regressors):
            g = r.gbt if isinstance(r, Blend) else r
            if isinstance(g, GradientBoosted) and g.boosters:
                gbt_rows.append(a)
                gbt_models.append(g)
            if isinstance(r, Blend):
                weight[a] = r.weight_gbt
                if r.lqr.coef is not None:
                    lqr_rows.append(a)
                    lqr_coef.append(r.lqr.coef)
        if len({len(g.boosters) for g in gbt_models}) > 1:  # one reshape serves every lead
            raise ModelError(
                f"{self.kind}: leads hold different bag counts "
                f"{sorted({g.n_bags for g in gbt_models})}; refit with `wetwell forecast fit`"
            )
        boosters = [b for g in gbt_models for b in g.boosters]
        rows = [a for a, g in zip(gbt_rows, gbt_models, strict=True) for _ in g.boosters]
        base = np.array([g.base for g in gbt_models], dtype=float).reshape(len(gbt_models), 1 + n_f)
        self._fast = _FastPlan(
            boosters=fastpath.single_row(boosters, rows, n_f) if boosters else None,
            gbt_rows=np.asarray(gbt_rows, dtype=np.int64),
            gbt_base=base,
            weight=weight,
            lqr_rows=np.asarray(lqr_rows, dtype=np.int64),
            lqr_coef=np.asarray(lqr_coef, dtype=float).reshape(len(lqr_rows), len(self.quantiles), 1 + n_f),
        )
        return self._fast

    def _predict_one_fast(self, x: FloatArray) -> FloatArray:
        """Every booster on its lead's row (:func:`fastpath.single_row`), LQR members in numpy.

        Returns the unshifted quantiles ``(n_leads, n_quantiles)``, each lead sorted [m³/h].
        The linear bases and LQR members of all leads are one array product each.
        """
        plan = self._fast_plan()
        n_q = len(self.quantiles)
        q = np.zeros((len(self.leads), n_q))
        if plan.boosters is not None:
            at = plan.gbt_rows
            raw = bag_mean(plan.boosters.predict(x).reshape(at.size, -1), n_q)
            base = plan.gbt_base[:, 0] + np.einsum("gf,gf->g", plan.gbt_base[:, 1:], x[at])
            q[at] = np.sort(raw + base[:, None], axis=1) * plan.weight[at, None]
        if plan.lqr_rows.size:
            at = plan.lqr_rows
            c = plan.lqr_coef
            lq = np.sort(c[:, :, 0] + np.einsum("aqf,af->aq", c[:, :, 1:], x[at]), axis=1)
            q[at] += (1.0 - plan.weight[at, None]) * lq
        return np.sort(q, axis=1)

    def __getstate__(self) -> dict[str, Any]:
        # the single-row plan may hold LightGBM C handles of this process: rebuilt where used
        return {**self.__dict__, "_fast": None}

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
            "timezone": self.timezone,
            "calibration_frac": self.calibration_frac,
            "offsets_m3h": self.offsets_m3h.round(6).tolist(),
            "adapt_rate": self.adapt_rate,
            "adapt_step_m3h": self.adapt_step_m3h.round(6).tolist(),
            "choice_rows": self.choice_rows,
            "calibration": self.calibration,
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
            timezone=man.get("timezone", "UTC"),  # format 1: UTC calendar, no calibration
            calibration_frac=man.get("calibration_frac", 0.0),
            adapt_rate=man.get("adapt_rate", 0.0),
            choice_rows=man.get("choice_rows"),  # before it: the candidates saw every row
        )
        f.step_s = float(man["step_s"])
        f.fit_report = man.get("fit_report", {})
        f.calibration = man.get("calibration", {})
        if "offsets_m3h" in man:
            f.offsets_m3h = np.asarray(man["offsets_m3h"], dtype=float).reshape(
                len(f.leads), len(f.quantiles)
            )
        if "adapt_step_m3h" in man:
            f.adapt_step_m3h = np.asarray(man["adapt_step_m3h"], dtype=float).reshape(len(f.leads))
        f.regressors = [
            load_regressor(f.kind, f.quantiles, path.parent, state, f.params) for state in man["lead_models"]
        ]
    except (KeyError, TypeError, ValueError) as err:
        raise ModelError(f"{path}: malformed manifest ({err!r}); refit with `wetwell forecast fit`") from None
    if len(f.regressors) != len(f.leads):
        raise ModelError(f"{path}: {len(f.regressors)} lead models for leads {f.leads}; refit")
    return f
