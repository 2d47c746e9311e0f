"""The stage end to end: fit every model on an ingest folder, forecast the episodes, evaluate.

``fit_suite(DIR, MODEL_DIR)``
    1. intake from ``DIR/grid.parquet`` (NaN where ``valid`` is False), step from the grid;
    2. out-of-sample period = the test episodes' spans (else the last quarter);
       in-sample = the rest, purged by H rows before and one day of history after;
    3. lags by the MAE-versus-lags curve on the in-sample period (or given);
    4. GBT hyper-parameters by Optuna with 3 time-ordered folds on the in-sample period;
    5. gbt, lqr, cond_by_hour, persistence and auto fitted on the in-sample period (gbt,
       lqr and auto calibrated on its latest ``calibration_frac``; auto picks GBT, LQR or
       their mean per lead there), saved to ``MODEL_DIR/<name>/`` with
       ``forecaster.json``; ``MODEL_DIR/suite.json`` holds the split, the station's time
       zone and rain declaration;
    6. ``DIR/forecasts.parquet`` for every episode step (see :mod:`.episodes`).

``evaluate_suite(DIR, MODEL_DIR, REPORT_DIR)`` scores the saved models on the
out-of-sample period and writes ``forecast.json``, CSV tables and PNG figures.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import pandas as pd

from wetwell.config import RainSource
from wetwell.errors import ConfigError, DataError, ModelError
from wetwell.forecast import features as ft
from wetwell.forecast import io, plots, report
from wetwell.forecast.conformal import DEFAULT_ADAPT_RATE
from wetwell.forecast.episodes import STATE_QUANTILES, episode_forecasts, out_of_sample_rows, training_rows
from wetwell.forecast.forecaster import DEFAULT_QUANTILES, Forecaster, load_forecaster
from wetwell.forecast.models import GBT_DEFAULTS, KINDS
from wetwell.forecast.tuning import choose_lags, lag_curve, time_folds, tune_gbt

BoolArray = npt.NDArray[np.bool_]
Progress = Callable[[str], None]
SUITE = "suite.json"
# The model behind the episode forecasts (what the controller sees): the paper's GBT,
# calibrated. `auto` is scored beside it (forecast.json) but costs an LQR fit per fold.
EPISODE_MODEL = "gbt"


def learner_features(n_lags: int, rain: RainSource | None) -> tuple[str, ...]:
    """The paper's full set, plus the rain features the station declares."""
    if rain is None:
        return ft.all_features(n_lags)
    return (*ft.all_features(n_lags), *ft.rain_names(rain.windows_h, forecast=bool(rain.forecast_column)))


def suite_rain(suite: dict[str, Any], data_dir: str | Path) -> pd.DataFrame | None:
    """The rain frame of a saved suite (None without rain)."""
    r = suite.get("rain")
    if not r:
        return None
    station_dir = r.pop("station_dir", "") or None
    return io.load_rain(data_dir, RainSource(**r), station_dir)


def _runs(mask: BoolArray, index: pd.DatetimeIndex) -> list[list[str]]:
    """Consecutive True runs of ``mask`` as ``[first, last]`` ISO time stamps."""
    d = np.diff(np.concatenate([[0], mask.astype(int), [0]]))
    starts, ends = np.flatnonzero(d == 1), np.flatnonzero(d == -1) - 1
    return [[index[a].isoformat(), index[b].isoformat()] for a, b in zip(starts, ends, strict=True)]


def _mask_from_runs(runs: list[list[str]], index: pd.DatetimeIndex) -> BoolArray:
    mask = np.zeros(len(index), dtype=bool)
    for a, b in runs:
        mask |= (index >= pd.Timestamp(a)) & (index <= pd.Timestamp(b))
    return mask


def choose_lags_in_sample(
    series: pd.Series, train: BoolArray, max_lags: int, max_rows: int | None
) -> tuple[int, pd.DataFrame]:
    """Lag count from the MAE-versus-lags curve: fit on the first half of ``train``, score the second."""
    (fit_rows, val_rows), *_ = time_folds(train, n_folds=1, purge=1)
    curve = lag_curve(series, fit_rows, val_rows, max_lags=max_lags, max_rows=max_rows)
    return choose_lags(curve), curve


def fit_suite(
    data_dir: str | Path,
    model_dir: str | Path,
    *,
    horizon: int = 20,
    quantiles: tuple[float, ...] = DEFAULT_QUANTILES,
    lags: int | None = None,
    max_lags: int = 16,
    trials: int = 8,
    folds: int = 3,
    episode_folds: int = 3,
    max_rows_gbt: int | None = None,
    max_rows_lqr: int | None = 20_000,
    max_rows_tune: int | None = 40_000,
    n_jobs: int | None = None,
    seed: int = 0,
    episodes: bool = True,
    test_frac: float = 0.25,
    progress: Progress | None = None,
    timezone: str = "UTC",
    calibration_frac: float = 0.2,
    adapt_rate: float = DEFAULT_ADAPT_RATE,
    rain: RainSource | None = None,
    station_dir: str | Path | None = None,
    bags: int = 1,
) -> dict[str, Any]:
    """Fit, save and (optionally) forecast the episodes; returns the suite summary.

    ``timezone`` (the station's ``scada.timestamp.timezone``) sets the calendar's wall
    clock; ``rain`` (the station's ``rain:`` section, files relative to ``station_dir``)
    adds the rain features to gbt, lqr and auto. ``bags`` > 1 averages that many seeded
    boosters per quantile in gbt and auto (``params["n_bags"]``; tuning fits one).
    """
    if bags < 1:
        raise ConfigError(f"bags must be at least 1 (boosters averaged per quantile), got {bags}")
    say = progress or (lambda _m: None)
    t_start = time.perf_counter()
    exog = io.load_rain(data_dir, rain, station_dir) if rain is not None else None
    raw, counts = io.load_grid_inflow(data_dir)
    series, step_s = ft.uniform_series(raw)
    ft.check_horizon(step_s, horizon)
    eps = io.load_episodes(data_dir)
    index = pd.DatetimeIndex(series.index)
    test, test_source = out_of_sample_rows(index, eps, test_frac)
    history = ft.history_steps(step_s, max(max_lags, lags or 1))
    train = training_rows(test, horizon, history)
    say(
        f"grid: {len(series)} rows of {step_s:g} s, {counts['invalid']} invalid; out of sample: {test_source} "
        f"({int(test.sum())} rows); in sample {int(train.sum())} rows"
    )

    curve = None
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    if lags is None:
        lags, curve = choose_lags_in_sample(series, train, max_lags, max_rows_lqr)
        timings["lags"] = time.perf_counter() - t0
        say(f"lags: {lags} (MAE stops falling; curve in suite.json)")

    tuning: dict[str, Any] = {"params": dict(GBT_DEFAULTS), "trials": 0}
    t0 = time.perf_counter()
    if trials > 0:
        say(f"tuning GBT: {trials} Optuna trials x {folds} time-ordered folds")
        try:
            tuning = tune_gbt(
                series,
                train,
                n_lags=lags,
                horizon=horizon,
                n_trials=trials,
                n_folds=folds,
                max_rows=max_rows_tune,
                n_jobs=n_jobs,
                seed=seed,
                progress=lambda i, best: say(f"  trial {i}/{trials}: best CV pinball {best:.1f} m³/h"),
            )
        except DataError as err:
            # A short history (days of 15-min data) leaves the tuning folds too few rows for
            # a day of lags: fit with the defaults and say so, rather than stop.
            say(f"tuning skipped, the GBT defaults are used: the tuning folds are too short ({err})")
            tuning = {**tuning, "skipped": str(err)}
        timings["tuning"] = time.perf_counter() - t0
    params = {**GBT_DEFAULTS, **tuning["params"], **({"n_bags": bags} if bags > 1 else {})}

    out = Path(model_dir)
    out.mkdir(parents=True, exist_ok=True)
    fitted: dict[str, Forecaster] = {}
    fit_s: dict[str, float] = {}
    cpu_s: dict[str, float] = {}
    feats = learner_features(lags, rain)
    for kind in KINDS:
        t0, c0 = time.perf_counter(), time.process_time()
        learner = kind in ("gbt", "lqr", "auto")
        f = Forecaster(
            kind,
            horizon=horizon,
            quantiles=quantiles,
            n_lags=lags,
            features=feats if learner else None,
            params=params if kind in ("gbt", "auto") else None,
            n_jobs=n_jobs,
            seed=seed,
            max_rows=max_rows_gbt if kind in ("gbt", "auto") else max_rows_lqr if kind == "lqr" else None,
            timezone=timezone,
            calibration_frac=calibration_frac if learner else 0.0,
            adapt_rate=adapt_rate if learner and calibration_frac > 0 else 0.0,
        ).fit(series, train, exog=exog)
        fit_s[kind] = time.perf_counter() - t0
        cpu_s[kind] = time.process_time() - c0
        f.save(out / kind, extra={"tuning": tuning if kind == "gbt" else None, "fit_seconds": fit_s[kind]})
        fitted[kind] = f
        say(f"fitted {kind}: {len(f.leads)} leads x {len(quantiles)} quantiles in {fit_s[kind]:.1f} s")
        if "skipped" in f.calibration:
            say(f"[bold yellow]warning[/]: {kind} is not calibrated: {f.calibration['skipped']}")

    suite: dict[str, Any] = {
        "data_dir": str(data_dir),
        "step_s": step_s,
        "horizon": horizon,
        "quantiles": list(quantiles),
        "n_lags": lags,
        "lag_curve": None if curve is None else curve.to_dict("records"),
        "out_of_sample": {"source": test_source, "rows": int(test.sum()), "runs": _runs(test, index)},
        "in_sample_rows": int(train.sum()),
        "grid": counts,
        "gbt_params": params,
        "fit_seconds": fit_s,
        "fit_cpu_seconds": cpu_s,
        "seconds": timings,
        "models": list(KINDS),
        "timezone": timezone,
        "calibration_frac": calibration_frac,
        "adapt_rate": adapt_rate if calibration_frac > 0 else 0.0,
        "rain": None if rain is None else {**rain.model_dump(), "station_dir": str(station_dir or "")},
        "features": list(feats),
    }
    if episodes and eps is not None:
        say(
            f"episode forecasts: {eps['episode_id'].nunique()} episodes, {len(eps)} steps, {episode_folds} folds"
        )
        t0 = time.perf_counter()
        test_model = fitted[EPISODE_MODEL] if set(STATE_QUANTILES) <= set(quantiles) else None

        def make() -> Forecaster:
            return Forecaster(
                EPISODE_MODEL,
                horizon=horizon,
                quantiles=STATE_QUANTILES,
                n_lags=lags,
                features=feats,
                params=params,
                n_jobs=n_jobs,
                seed=seed,
                max_rows=max_rows_gbt,
                timezone=timezone,
                calibration_frac=calibration_frac,
                adapt_rate=adapt_rate if calibration_frac > 0 else 0.0,
            )

        frame, ep_report = episode_forecasts(
            series,
            eps,
            make,
            test,
            n_folds=episode_folds,
            test_model=test_model,
            progress=lambda label: say(f"  forecast {label}"),
            exog=exog,
        )
        path = Path(data_dir) / io.FORECASTS
        frame.to_parquet(path, index=False)
        ep_report["seconds"] = timings["episodes"] = time.perf_counter() - t0
        ep_report["path"] = str(path)
        (out / "episodes_forecasts.json").write_text(json.dumps(ep_report, indent=1, default=str))
        suite["episode_forecasts"] = {
            k: ep_report[k] for k in ("rows", "n_folds", "imputed_row_leads", "path")
        }
        say(f"wrote {path} ({len(frame)} rows, {ep_report['imputed_row_leads']} row-leads imputed)")
    timings["total"] = time.perf_counter() - t_start
    (out / SUITE).write_text(json.dumps(suite, indent=1, default=str))
    return suite


def evaluate_suite(
    data_dir: str | Path,
    model_dir: str | Path,
    report_dir: str | Path,
    *,
    max_lags: int = 16,
    max_rows_lqr: int | None = 20_000,
    progress: Progress | None = None,
) -> dict[str, Any]:
    """Score the saved models out of sample; write the report folder. Returns ``forecast.json``."""
    say = progress or (lambda _m: None)
    suite_path = Path(model_dir) / SUITE
    if not suite_path.is_file():
        raise ModelError(
            f"{suite_path}: not found; run `wetwell forecast fit --data DIR --out {model_dir}` first"
        )
    suite = json.loads(suite_path.read_text())
    raw, counts = io.load_grid_inflow(data_dir)
    series, step_s = ft.uniform_series(raw)
    if abs(step_s - float(suite["step_s"])) > 1e-9:
        raise ModelError(
            f"{model_dir}: models fitted at {suite['step_s']} s, the grid in {data_dir} is {step_s:g} s; refit"
        )
    index = pd.DatetimeIndex(series.index)
    test = _mask_from_runs(suite["out_of_sample"]["runs"], index)
    horizon, n_lags = int(suite["horizon"]), int(suite["n_lags"])
    train = training_rows(test, horizon, ft.history_steps(step_s, max(max_lags, n_lags)))
    models = {name: load_forecaster(model_dir, name) for name in suite["models"]}
    exog = suite_rain(dict(suite), data_dir)
    scores = {}
    for name, f in models.items():
        scores[name] = report.score_forecaster(f, series, test, exog)
        say(f"scored {name}")
    quantiles = tuple(float(q) for q in suite["quantiles"])
    abl = report.ablation(series, train, test, n_lags, quantiles, max_rows_lqr)
    say("ablation M1-M10 done")
    rain_tab = None
    if exog is not None:
        rain_tab = report.rain_ablation(
            series, train, test, exog, models["gbt"], suite.get("calibration_frac", 0.2)
        )
        say("rain ablation done")
    curve = lag_curve(series, train, test, max_lags=max_lags, max_rows=max_rows_lqr)
    say("lag curve done")
    leads = models["gbt"].leads
    meta = {
        "data_dir": str(data_dir),
        "model_dir": str(model_dir),
        "out_of_sample": suite["out_of_sample"]["source"],
        "out_of_sample_rows": int(test.sum()),
        "grid": counts,
        "n_lags": n_lags,
        "crps": "quantile-score approximation (2/|Q|) * sum_tau pinball_tau, mean over scored rows",
        "calibration_dev": "empirical minus nominal proportion, as a fraction (0.01 = 1 point), mean over leads",
        "sharpness_m3h": {n: s["sharpness_m3h"] for n, s in scores.items()},
        "excluded_rows_per_lead": {n: [r["n_excluded"] for r in s["per_lead"]] for n, s in scores.items()},
        "timezone": suite.get("timezone", "UTC"),
    }
    extra = {"ablation": abl, "lag_curve": curve}
    if rain_tab is not None:
        extra["rain_ablation"] = rain_tab
    choice = {n: f.calibration for n, f in models.items() if f.calibration}
    out = report.write_report(report_dir, leads, scores, extra, meta, choice)
    tabs = report.tables(scores)
    plots.skill_figure(tabs, out / "skill.png")
    plots.lag_figure(curve, n_lags, out / "lags.png")
    plots.fan_chart(models["gbt"], series, test, out / "fan_chart.png", exog)
    say(f"wrote {out}")
    return report.forecast_json(leads, scores, choice)
