"""Model selection on the in-sample period: time-ordered folds, Optuna search, lag choice.

* :func:`time_folds` — forward-chaining folds (train on the past, validate on the next
  block), with the last ``purge`` training rows dropped so no target overlaps the
  validation block (the paper: 3-fold CV on the in-sample part).
* :func:`tune_gbt` — Bayesian optimisation (Optuna's TPE sampler, seeded) of the GBT
  hyper-parameters; objective the mean pinball loss over a few leads and quantiles.
* :func:`lag_curve` / :func:`choose_lags` — MAE of the lead-1 LQR median against the
  number of lags, and the smallest count past which the MAE stops falling (paper
  Appendix A: 8 lags).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import numpy.typing as npt
import pandas as pd

from wetwell.forecast import features as ft
from wetwell.forecast.forecaster import Forecaster
from wetwell.forecast.metrics import mae, pinball
from wetwell.forecast.models import GBT_DEFAULTS

BoolArray = npt.NDArray[np.bool_]
FloatArray = npt.NDArray[np.float64]


def time_folds(rows: BoolArray, n_folds: int = 3, purge: int = 0) -> list[tuple[BoolArray, BoolArray]]:
    """Forward-chaining folds over the True positions of ``rows`` (time order).

    The selected rows are cut into ``n_folds + 1`` consecutive blocks of equal count;
    fold ``j`` trains on blocks ``0 … j-1`` and validates on block ``j``. The last
    ``purge`` grid rows before each validation block are removed from training.
    """
    idx = np.flatnonzero(rows)
    if idx.size < 2 * (n_folds + 1):
        raise ValueError(f"{idx.size} rows are too few for {n_folds} folds")
    cuts = np.array_split(idx, n_folds + 1)
    folds = []
    for j in range(1, n_folds + 1):
        train = np.zeros(rows.size, dtype=bool)
        train[np.concatenate(cuts[:j])] = True
        start = int(cuts[j][0])
        train[max(0, start - purge) : start] = False
        val = np.zeros(rows.size, dtype=bool)
        val[cuts[j]] = True
        folds.append((train, val))
    return folds


def score_rows(
    forecaster: Forecaster, series: pd.Series, rows: BoolArray, exog: pd.DataFrame | None = None
) -> tuple[FloatArray, FloatArray, npt.NDArray[np.bool_]]:
    """Forecasts and observations at ``rows``: ``q (n, H, n_q)``, ``y (n, H)``, ``ok (n, H)``.

    ``ok`` is True where the forecast and the target are both known *and* the target
    row is itself selected (so a validation block is scored on its own values only).
    """
    s, _ = ft.uniform_series(series)
    _, q, _ = forecaster.predict_array(s, rows, exog=exog)
    w = s.to_numpy(dtype=float)
    idx = np.flatnonzero(rows)
    y = np.stack([ft.targets(w, idx, k) for k in forecaster.leads], axis=1)
    tgt = np.stack([np.isin(idx + k, idx) for k in forecaster.leads], axis=1)
    ok = np.isfinite(q).all(axis=2) & np.isfinite(y) & tgt
    return q, y, ok


def mean_pinball(forecaster: Forecaster, series: pd.Series, rows: BoolArray) -> float:
    """Mean pinball loss [m³/h] over leads, quantiles and scored rows."""
    q, y, ok = score_rows(forecaster, series, rows)
    losses = [
        pinball(y[ok[:, a], a], q[ok[:, a], a, :], forecaster.quantiles).mean() for a in range(q.shape[1])
    ]
    return float(np.mean(losses))


GBT_SPACE: dict[str, tuple[str, float, float]] = {
    "learning_rate": ("log", 0.02, 0.2),
    "num_leaves": ("int", 7, 63),
    "min_data_in_leaf": ("logint", 50, 3000),
    "feature_fraction": ("float", 0.5, 1.0),
    "lambda_l2": ("log", 0.01, 30.0),
    "n_estimators": ("int", 60, 300),
}


def tune_gbt(
    series: pd.Series,
    rows: BoolArray,
    *,
    n_lags: int,
    horizon: int,
    n_trials: int = 8,
    n_folds: int = 3,
    leads: Sequence[int] | None = None,
    quantiles: Sequence[float] = (0.1, 0.5, 0.9),
    max_rows: int | None = 40_000,
    n_jobs: int | None = None,
    seed: int = 0,
    progress: Callable[[int, float], None] | None = None,
) -> dict[str, Any]:
    """Bayesian optimisation of GBT hyper-parameters with time-ordered CV on ``rows``.

    Each trial fits the leads ``leads`` (default first and last) for ``quantiles`` on each
    fold's training rows (subsampled to ``max_rows``) and scores the mean pinball loss on
    its validation block. Returns ``{"params", "cv_pinball_m3h", "trials", ...}``.
    """
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    leads = list(leads) if leads is not None else sorted({1, horizon})
    _, step_s = ft.uniform_series(series)
    purge = horizon + ft.history_steps(step_s, n_lags)
    folds = time_folds(rows, n_folds, purge)

    def objective(trial: optuna.Trial) -> float:
        params: dict[str, Any] = {}
        for name, (kind, lo, hi) in GBT_SPACE.items():
            if kind == "log":
                params[name] = trial.suggest_float(name, lo, hi, log=True)
            elif kind == "float":
                params[name] = trial.suggest_float(name, lo, hi)
            elif kind == "int":
                params[name] = trial.suggest_int(name, int(lo), int(hi))
            else:
                params[name] = trial.suggest_int(name, int(lo), int(hi), log=True)
        scores = []
        for j, (train, val) in enumerate(folds):
            f = Forecaster(
                "gbt",
                horizon=max(leads),
                quantiles=quantiles,
                n_lags=n_lags,
                params=params,
                max_rows=max_rows,
                n_jobs=n_jobs,
                seed=seed,
                only_leads=leads,
            )
            f.fit(series, train, rng=np.random.default_rng(seed + j))
            scores.append(mean_pinball(f, series, val))
        return float(np.mean(scores))

    study = optuna.create_study(direction="minimize", sampler=optuna.samplers.TPESampler(seed=seed))
    # Start from the defaults so a tiny budget cannot end worse than no tuning.
    study.enqueue_trial(dict(GBT_DEFAULTS))
    for i in range(n_trials):
        study.optimize(objective, n_trials=1)
        if progress is not None:
            progress(i + 1, float(study.best_value))
    best = dict(study.best_params)
    return {
        "params": best,
        "cv_pinball_m3h": float(study.best_value),
        "trials": n_trials,
        "folds": n_folds,
        "leads_tuned": leads,
        "quantiles_tuned": list(quantiles),
        "max_rows": max_rows,
        "history": [
            {"params": t.params, "cv_pinball_m3h": t.value} for t in study.trials if t.value is not None
        ],
    }


def lag_curve(
    series: pd.Series,
    train: BoolArray,
    test: BoolArray,
    max_lags: int = 16,
    max_rows: int | None = 20_000,
    seed: int = 0,
) -> pd.DataFrame:
    """MAE [m³/h] of the lead-1 LQR median with lags ``lag1 … lagL`` only, for L = 1 … max_lags.

    Fitted on ``train`` rows, scored on ``test`` rows. Columns ``n_lags``, ``mae_m3h``.
    """
    out = []
    for n in range(1, max_lags + 1):
        f = Forecaster(
            "lqr",
            horizon=1,
            quantiles=(0.5,),
            n_lags=n,
            features=ft.lag_names(n),
            max_rows=max_rows,
            seed=seed,
        )
        f.fit(series, train)
        q, y, ok = score_rows(f, series, test)
        out.append({"n_lags": n, "mae_m3h": mae(y[ok[:, 0], 0], q[ok[:, 0], 0, 0])})
    return pd.DataFrame(out)


def choose_lags(curve: pd.DataFrame, tol: float = 0.005) -> int:
    """Smallest lag count after which adding a lag lowers the MAE by less than ``tol`` (relative)."""
    m = curve["mae_m3h"].to_numpy()
    n = curve["n_lags"].to_numpy()
    for i in range(len(m) - 1):
        if m[i + 1] > m[i] * (1.0 - tol) and m[i:].min() > m[i] * (1.0 - 2 * tol):
            return int(n[i])
    return int(n[-1])
