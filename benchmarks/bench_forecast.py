"""Forecast benchmark: a year of 2-min virtual intake, H = 20, 7 quantiles, and the skforecast peer.

Runs the stage as the CLI does (``fit_suite`` then ``evaluate_suite`` on a stand-in ingest
folder), then measures

* GBT fit time for 20 leads x 7 quantiles on the full year (target: < 10 min on the
  2-core machine), wall and CPU;
* ``predict_one`` latency, all quantiles for all leads at one issue time (target: < 5 ms);
* the issue's acceptance checks on held-out data (CRPS ranking, MAE vs persistence,
  calibration within ±3 points, ablation);
* the same command on a 15-min series (step from the data);
* our GBT vs skforecast's ForecasterDirect + LGBMRegressor(objective="quantile") on the
  same rows and features at a reduced size, the peer run in ``.venv-peer`` by
  ``benchmarks/peer_forecast.py`` on Parquet files written here (skforecast pins pandas<3);
  without that venv the table says so and our side still runs.

Defaults fit ``make bench``'s budget (~6 min of this script on a quiet 2-core machine): the
2-min episode forecasts (3 more full-size GBT fits) only with ``--episodes``. Writes
``benchmarks/results/forecast.md``. Usage::

    .venv/bin/python benchmarks/bench_forecast.py [--days 365] [--trials 2] [--episodes]
        [--peer-days 14] [--work /tmp/wetwell-bench-forecast]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import pandas as pd
from common import cpu_model  # noqa: E402

from wetwell.config import load_station
from wetwell.forecast import features as ft
from wetwell.forecast.forecaster import default_jobs, load_forecaster
from wetwell.forecast.io import virtual_inflow, write_virtual_ingest
from wetwell.forecast.models import DATASET_PARAMS
from wetwell.forecast.pipeline import evaluate_suite, fit_suite

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results" / "forecast.md"


def machine() -> dict[str, str]:
    cpu = cpu_model()
    import lightgbm
    import optuna
    import statsmodels

    try:
        load = ", ".join(f"{x:.1f}" for x in os.getloadavg())
    except OSError:
        load = "n/a"
    return {
        "date": datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC"),
        "cpu": cpu,
        "cores": str(os.cpu_count()),
        "load average at start (1/5/15 min)": load,
        "python": platform.python_version(),
        "numpy": np.__version__,
        "pandas": pd.__version__,
        "lightgbm": lightgbm.__version__,
        "statsmodels": statsmodels.__version__,
        "optuna": optuna.__version__,
    }


def checks(result: dict, ablation: pd.DataFrame) -> list[tuple[str, bool, str]]:
    m = result["models"]
    leads = result["leads"]
    out = []
    g, lq, cb, pe = m["gbt"], m["lqr"], m["cond_by_hour"], m["persistence"]
    ok = [a < b for a, b in zip(g["crps_m3h"], lq["crps_m3h"], strict=True)]
    out.append(
        (
            "GBT CRPS < LQR CRPS at every lead",
            all(ok),
            "" if all(ok) else f"fails at leads {[k for k, o in zip(leads, ok, strict=True) if not o]}",
        )
    )
    ok = [a < b for a, b in zip(lq["crps_m3h"], cb["crps_m3h"], strict=True)]
    out.append(
        (
            "LQR CRPS < CondByHour CRPS at every lead",
            all(ok),
            "" if all(ok) else f"fails at leads {[k for k, o in zip(leads, ok, strict=True) if not o]}",
        )
    )
    ok = [a < b for k, a, b in zip(leads, g["mae_m3h"], pe["mae_m3h"], strict=True) if k > 1]
    out.append(("GBT median MAE < persistence at every lead > 1", all(ok), f"{sum(ok)}/{len(ok)} leads"))
    dev = g["calibration_dev"]
    worst = max(abs(v) for v in dev.values())
    out.append(("GBT calibration within ±3 points", worst <= 0.03, f"worst {100 * worst:.2f} points"))
    a = ablation.set_index("model")
    out.append(
        (
            "ablation: lags (M3) beat calendar (M4) on MAE and CRPS",
            bool(
                a.loc["M3", "mae_m3h"] < a.loc["M4", "mae_m3h"]
                and a.loc["M3", "crps_m3h"] < a.loc["M4", "crps_m3h"]
            ),
            "",
        )
    )
    best = a["crps_m3h"].min()
    out.append(
        (
            "ablation: M10 best or within 1 % (CRPS)",
            bool(a.loc["M10", "crps_m3h"] <= 1.01 * best),
            f"M10 {a.loc['M10', 'crps_m3h']:.1f} vs best {best:.1f} ({a['crps_m3h'].idxmin()})",
        )
    )
    return out


def latency(model_dir: Path, series: pd.Series, n: int = 300) -> dict[str, float]:
    f = load_forecaster(model_dir, "gbt")
    w = series.to_numpy()
    need = f.history_steps
    times = []
    rng = np.random.default_rng(0)
    ends = rng.integers(need, len(w) - 1, size=n)
    for e in ends[:20]:  # warm-up: builds the fast path
        f.predict_one(w[e - need + 1 : e + 1], series.index[e])
    for e in ends:
        t = time.perf_counter()
        f.predict_one(w[e - need + 1 : e + 1], series.index[e])
        times.append(time.perf_counter() - t)
    ms = 1e3 * np.asarray(times)
    # Booster.predict path for comparison (one call per booster).
    e = int(ends[0])
    x = ft.feature_block(
        w[e - need + 1 : e + 1],
        int(series.index[e - need + 1].value),
        f.step_s or 0.0,
        np.array([need - 1]),
        f.leads,
        f.features,
    )[:, 0, :]
    t = time.perf_counter()
    for _ in range(20):
        for a, reg in enumerate(f.regressors):
            reg.predict(x[a : a + 1])
    slow = 1e3 * (time.perf_counter() - t) / 20
    return {
        "median_ms": float(np.median(ms)),
        "p95_ms": float(np.percentile(ms, 95)),
        "max_ms": float(ms.max()),
        "booster_predict_ms": slow,
        "n_boosters": sum(len(getattr(r, "boosters", [])) for r in f.regressors),
    }


PEER_PY = ROOT / ".venv-peer" / "bin" / "python"
PEER_SCRIPT = ROOT / "benchmarks" / "peer_forecast.py"
# skforecast's documented default, and the single-thread estimator its n_jobs="auto" rule
# then parallelises over steps with joblib.
PEER_CONFIGS = [
    {"label": "defaults (LightGBM threads, steps in sequence)", "lgbm": {}},
    {"label": "LGBMRegressor(n_jobs=1) (skforecast: cpu_count - 1 step jobs)", "lgbm": {"n_jobs": 1}},
]


def lgbm_sklearn_params(params: dict) -> dict:
    """Our GBT hyper-parameters under LGBMRegressor's own names (same values)."""
    names = {
        "n_estimators": "n_estimators",
        "learning_rate": "learning_rate",
        "num_leaves": "num_leaves",
        "min_data_in_leaf": "min_child_samples",
        "feature_fraction": "colsample_bytree",
        "lambda_l2": "reg_lambda",
    }
    out = {names[k]: v for k, v in params.items() if k in names}
    out["max_bin"] = DATASET_PARAMS["max_bin"]
    return out


def _reads_gap(w: np.ndarray, n_lags: int, horizon: int, day: int) -> np.ndarray:
    """True for issue rows whose lags, 24-h-before values or targets read a missing value.

    Row ``i`` reads ``i-L+1 … i`` (lags), ``i+1-S … i+H-S`` (the value 24 h before each
    target) and ``i+1 … i+H`` (targets). The row after each is flagged too: skforecast
    labels a training row by its first target's time, one step after the issue time.
    """
    bad = ~np.isfinite(w)
    c = np.concatenate([[0], np.cumsum(bad)])
    i = np.arange(w.size)

    def any_in(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:  # rows lo … hi inclusive
        lo, hi = np.clip(lo, 0, w.size), np.clip(hi + 1, 0, w.size)
        return (c[hi] - c[lo]) > 0

    out = any_in(i - n_lags + 1, i) | any_in(i + 1 - day, i + horizon - day) | any_in(i + 1, i + horizon)
    out[1:] |= out[:-1]
    return out


def peer(
    series: pd.Series,
    n_lags: int,
    horizon: int,
    quantiles: list[float],
    params: dict,
    work: Path,
    days: float | None,
    n_issue: int | None = 300,
    timezone: str = "UTC",
    ours_kinds: tuple[str, ...] = ("gbt",),
    calibration_frac: float = 0.0,
    n_boot: int = 1000,
    issue_stride: int | None = None,
    track_rates: tuple[float, ...] = (),
    peer_configs: tuple[int, ...] = (0,),
) -> dict:
    """Ours and skforecast's ForecasterDirect + LGBMRegressor(objective="quantile") on the same data.

    The first ``days`` of ``series`` (all of it when None), gaps (NaN) allowed. Both sides
    see the same rows: day one only feeds the 24-h-before value; of the rest, the first
    70 % are in sample and ``n_issue`` issue times every H steps in the last 30 % are
    scored with our metric functions, each only if its inputs and all H targets are
    valid. Gaps: our side drops the rows whose features or target read one (as the
    project fits); the peer sees the series filled forward with those rows (and every
    row whose lags, 24-h-before values or targets read a gap) weighted 0
    (``peer_forecast.py``). Features
    on both sides: lags 1…L and, for the target time, hour, weekday, month (station
    time zone) and the value 24 h before it (``cot``, ``god`` left out of both:
    skforecast has no built-in window feature for them). Every CRPS ratio ours/peer gets
    a day-block bootstrap interval (``metrics.day_block_ratio``).
    """
    from wetwell.forecast.forecaster import Forecaster
    from wetwell.forecast.metrics import (
        calibration_deviation,
        crps_quantiles,
        crps_rows,
        day_block_ratio,
        mae,
        rearrange,
    )
    from wetwell.forecast.report import calibration_by_season, season_of

    s, step_s = ft.uniform_series(series)
    day = ft.steps_per_day(step_s)
    if days is not None:
        s = s.iloc[: int(round(days * 86400 / step_s))]
    w = s.to_numpy(dtype=float)
    n_p = len(w) - day  # rows the peer sees: day .. end
    fit_rows = int(0.7 * n_p)
    lead = np.arange(1, horizon + 1)
    candidates = np.arange(fit_rows, n_p - horizon, horizon if issue_stride is None else issue_stride)
    pos = day + candidates
    window_ok = np.array(
        [np.isfinite(w[i - max(n_lags, day) + 1 : i + horizon + 1]).all() for i in pos], dtype=bool
    )
    all_issues = candidates[window_ok]
    n_pick = len(all_issues) if n_issue is None else min(n_issue, len(all_issues))
    pick = np.unique(np.linspace(0, len(all_issues) - 1, n_pick).round().astype(int))
    issues = all_issues[pick]
    feats = (*ft.CALENDAR, *ft.lag_names(n_lags), "day_lag")
    exog_names = [*ft.CALENDAR, "day_lag"]
    info = {
        "rows": n_p,
        "fit_rows": fit_rows,
        "n_issues": len(issues),
        "issues_skipped_for_gaps": int((~window_ok).sum()),
        "missing_steps": int((~np.isfinite(w)).sum()),
        "days": days if days is not None else len(w) * step_s / 86400,
        "step_s": step_s,
        "features": " ".join(feats),
        "n_quantiles": len(quantiles),
        "params": params,
        "timezone": timezone,
        "issue_stride": issue_stride or horizon,
    }

    rows = np.zeros(day + fit_rows, dtype=bool)
    rows[day + n_lags - 1 :] = True
    at = np.zeros(len(w), dtype=bool)
    at[day + issues] = True
    obs = w[day + issues[:, None] + lead[None, :]]
    days_of = (s.index[day + issues].as_unit("ns").asi8 // (86400 * 10**9)).astype(np.int64)
    season = season_of(s.index[day + issues].as_unit("ns").asi8, timezone)
    scored = np.ones(obs.shape, dtype=bool)

    def score(q: np.ndarray) -> dict:
        per_lead = [crps_quantiles(obs[:, a], q[:, a, :], quantiles) for a in range(horizon)]
        med = quantiles.index(0.5)
        dev = [calibration_deviation(obs[:, a], q[:, a, :], quantiles) for a in range(horizon)]
        return {
            "mae_m3h": mae(obs.ravel(), q[:, :, med].ravel()),
            "crps_m3h": crps_quantiles(obs.ravel(), q.reshape(-1, len(quantiles)), quantiles),
            "crps_per_lead_m3h": per_lead,
            "worst_calibration_points": float(100 * np.abs(np.array(dev)).max()),
            "worst_calibration_points_per_lead": [float(100 * np.abs(d).max()) for d in dev],
            "calibration_by_season": calibration_by_season(obs, q, scored, season, quantiles),
        }

    def rows_crps(q: np.ndarray) -> np.ndarray:
        return np.stack([crps_rows(obs[:, a], q[:, a, :], quantiles) for a in range(horizon)], axis=1)

    ours: dict[str, dict] = {}
    ours_rows: dict[str, np.ndarray] = {}
    for kind in ours_kinds:
        f = Forecaster(
            kind,
            horizon=horizon,
            quantiles=quantiles,
            n_lags=n_lags,
            features=feats,
            params=params,
            timezone=timezone,
            calibration_frac=calibration_frac if kind != "auto" else max(calibration_frac, 0.2),
            adapt_rate=max(track_rates, default=0.0) if calibration_frac > 0 or kind == "auto" else 0.0,
        )
        t, c = time.perf_counter(), time.process_time()
        f.fit(s.iloc[: day + fit_rows], rows)
        fit = {"fit_s": time.perf_counter() - t, "fit_cpu_s": time.process_time() - c}
        print(
            f"[study] {kind} fitted: {fit['fit_s']:.0f} s wall, {fit['fit_cpu_s']:.0f} s CPU ({load_avg()})",
            flush=True,
        )
        _, q, n_missing = f.predict_array(s, at, adapt=False)
        assert n_missing == 0
        # The same fitted model with tracked shifts (conformal.track_offsets), one entry per rate:
        # the steps scale with the rate, so one fit serves every rate.
        steps = f.adapt_step_m3h.copy()
        for rate in track_rates if steps.any() else ():
            f.adapt_step_m3h = steps * rate / f.adapt_rate
            _, q_t, _ = f.predict_array(s, at, adapt=True)
            ours[f"{kind}+track{rate:g}"] = {"adapt_rate": rate, **score(q_t)}
            ours_rows[f"{kind}+track{rate:g}"] = rows_crps(q_t)
        f.adapt_step_m3h = steps
        lat, cpu = [], []
        for i in day + issues[:200]:
            t, c = time.perf_counter(), time.thread_time()
            f.predict_one(w[i - f.history_steps + 1 : i + 1], s.index[i])
            lat.append(time.perf_counter() - t)
            cpu.append(time.thread_time() - c)
        fit["predict_one_median_ms"] = float(1e3 * np.median(lat))
        fit["predict_one_cpu_median_ms"] = float(1e3 * np.median(cpu))
        if kind == "auto":
            fit["weight_gbt_per_lead"] = [e.get("weight_gbt") for e in f.calibration["per_lead"]]
            fit["gbt_start_per_lead"] = [e.get("gbt_start") for e in f.calibration["per_lead"]]
        ours[kind] = {**fit, **score(q)}
        ours_rows[kind] = rows_crps(q)
        for rate in track_rates:  # the study's table reads the fit's timings under every label
            if f"{kind}+track{rate:g}" in ours:
                ours[f"{kind}+track{rate:g}"].update(fit)
    # persistence on the same rows: CRPS of a point forecast = its absolute error
    pers = np.abs(obs - w[day + issues][:, None])
    boot_rng = np.random.default_rng(0)
    for kind, r in ours_rows.items():
        ratio, lo, hi = day_block_ratio(r, pers, days_of, n_boot, boot_rng)
        ours[kind]["crps_over_persistence_mae"] = {
            "ratio": ratio.tolist(),
            "low": lo.tolist(),
            "high": hi.tolist(),
        }

    out = {"info": info, "ours": ours, "peer": None, "peer_note": ""}
    if not PEER_PY.is_file():
        out["peer_note"] = "peer venv absent (.venv-peer; `make bench` builds it): skforecast side not run"
        return out
    folder = work / "peer"
    folder.mkdir(parents=True, exist_ok=True)
    filled = pd.Series(w).ffill().bfill().to_numpy()
    t_ns = s.index.as_unit("ns").asi8[day:]
    cal = ft.calendar_of(t_ns, timezone)
    weight = (~_reads_gap(w, n_lags, horizon, day)[day:]).astype(float)
    frame = pd.DataFrame(
        {"time_ns": t_ns, "inflow_m3h": filled[day:], **cal, "day_lag": filled[:-day], "train_weight": weight}
    )
    spec = {
        "step_s": step_s,
        "lags": n_lags,
        "steps": horizon,
        "quantiles": quantiles,
        "exog": exog_names,
        "lgbm_params": lgbm_sklearn_params(params),
        "fit_rows": fit_rows,
        "issues": issues.tolist(),
        "configs": [PEER_CONFIGS[j] for j in peer_configs],
    }
    # The peer's quantiles depend only on the series and the spec: a work folder that holds
    # them for the same inputs is reused (its peer fit is the slow part of a study).
    cached = (
        (folder / "spec.json").is_file()
        and json.loads((folder / "spec.json").read_text()) == json.loads(json.dumps(spec))
        and (folder / "peer_result.json").is_file()
        and (folder / "series.parquet").is_file()
        and pd.read_parquet(folder / "series.parquet").equals(frame)
        and all((folder / f"peer_quantiles_{j}.parquet").is_file() for j in range(len(spec["configs"])))
    )
    if cached:
        print(f"[study] ours scored; skforecast side reused from {folder}", flush=True)
        out["peer_reused_from"] = str(folder)
    else:
        frame.to_parquet(folder / "series.parquet", index=False)
        (folder / "spec.json").write_text(json.dumps(spec, indent=1))
        for old in folder.glob("peer_*"):
            old.unlink()
        print(f"[study] ours scored; skforecast side ({load_avg()})", flush=True)
        proc = subprocess.run(
            [str(PEER_PY), str(PEER_SCRIPT), str(folder)], capture_output=True, text=True, timeout=3600
        )
        if proc.returncode != 0:
            tail = (proc.stderr or proc.stdout).strip().splitlines()[-3:]
            out["peer_note"] = f"skforecast side failed (exit {proc.returncode}): {' / '.join(tail)}"
            return out
    res = json.loads((folder / "peer_result.json").read_text())
    cols = [f"q{q:g}" for q in quantiles]
    out["peer"] = []
    for j, config in enumerate(res["configs"]):
        got = pd.read_parquet(folder / f"peer_quantiles_{j}.parquet").sort_values(["issue", "lead"])
        if not np.array_equal(got["issue"].unique(), issues):
            raise ValueError("skforecast side returned other issue times than asked")
        q_peer = rearrange(got[cols].to_numpy().reshape(len(issues), horizon, len(quantiles)))
        entry = {**config, **score(q_peer)}
        r_peer = rows_crps(q_peer)
        entry["ours_over_peer"] = {}
        for kind, r in ours_rows.items():
            ratio, lo, hi = day_block_ratio(r, r_peer, days_of, n_boot, boot_rng)
            entry["ours_over_peer"][kind] = {"ratio": ratio.tolist(), "low": lo.tolist(), "high": hi.tolist()}
        out["peer"].append(entry)
    out["peer_versions"] = res["versions"]
    return out


def peer_markdown(cmp: dict) -> str:
    """The comparison table, ratios ours/peer from the same run."""
    info, o, p = cmp["info"], cmp["ours"]["gbt"], cmp["info"]["params"]
    lines = [
        f"Reduced size: the first {info['days']:g} days of the 2-min series ({info['rows']} rows after the "
        f"first day); {info['fit_rows']} in-sample rows (first 70 %) to fit, {info['n_issues']} issue times "
        f"every H steps in the last 30 % scored, all {len(o['crps_per_lead_m3h'])} leads. Features on both "
        f"sides: `{info['features']}` (skforecast: lags + exog; `cot`, `god` left out of both). Same "
        "LightGBM hyper-parameters (ours, chosen on the full year: a short in-sample period with "
        f"min_data_in_leaf {p.get('min_data_in_leaf', '?')} penalises trees without our linear base more, so "
        "the quality gap shrinks with size — see docs/forecast.md). Scores by our metric functions on the "
        "same rows; ratios ours/peer from this run; fit times are single runs, latencies medians.",
        "",
        "| | fit wall (s) | fit CPU (s) | one issue time, all quantiles x leads (ms, median) | MAE (m³/h) | "
        "CRPS (m³/h) | worst calibration (points) |",
        "|---|---|---|---|---|---|---|",
        f"| wetwell gbt ({info['n_quantiles']} quantiles x {len(o['crps_per_lead_m3h'])} leads) | "
        f"{o['fit_s']:.1f} | {o['fit_cpu_s']:.1f} | {o['predict_one_median_ms']:.2f} | {o['mae_m3h']:.1f} | "
        f"{o['crps_m3h']:.1f} | {o['worst_calibration_points']:.2f} |",
    ]
    if not cmp["peer"]:
        lines.append("| skforecast | – | – | – | – | – | – |")
        return "\n".join([*lines, "", cmp["peer_note"]])
    v = cmp["peer_versions"]
    for r in cmp["peer"]:
        lines += [
            f"| skforecast {v['skforecast']} ForecasterDirect x {info['n_quantiles']}, {r['label']}, "
            f"n_jobs {r['n_jobs_skforecast']} | {r['fit_s']:.1f} | {r['fit_cpu_s']:.1f} | "
            f"{r['predict_one_median_ms']:.1f} | {r['mae_m3h']:.1f} | {r['crps_m3h']:.1f} | "
            f"{r['worst_calibration_points']:.2f} |",
            f"| ratio ours/peer ({r['label'].split(' (')[0]}) | {o['fit_s'] / r['fit_s']:.2f} | "
            f"{o['fit_cpu_s'] / r['fit_cpu_s']:.2f} | {o['predict_one_median_ms'] / r['predict_one_median_ms']:.3f} | "
            f"{o['mae_m3h'] / r['mae_m3h']:.3f} | {o['crps_m3h'] / r['crps_m3h']:.3f} | – |",
        ]
    r = cmp["peer"][0]
    lines += [
        "",
        "CRPS per lead (m³/h), ours / skforecast defaults: "
        + ", ".join(
            f"{k + 1}: {a:.0f}/{b:.0f}"
            for k, (a, b) in enumerate(zip(o["crps_per_lead_m3h"], r["crps_per_lead_m3h"], strict=True))
        ),
        "",
        f"Peer venv: python {v['python']}, skforecast {v['skforecast']}, lightgbm {v['lightgbm']}, pandas "
        f"{v['pandas']}, numpy {v['numpy']}. skforecast's quantiles are sorted per row before scoring (as "
        "ours are). Fit CPU includes the joblib workers' CPU.",
    ]
    return "\n".join(lines)


def resume_suite(data: Path, models: Path) -> dict:
    """Rebuild suite.json from saved models when a fit was stopped after the models (episodes skipped)."""
    from wetwell.forecast import io
    from wetwell.forecast.episodes import out_of_sample_rows
    from wetwell.forecast.pipeline import SUITE, _runs

    series, counts = io.load_grid_inflow(data)
    s, step_s = ft.uniform_series(series)
    eps = io.load_episodes(data)
    index = pd.DatetimeIndex(s.index)
    test, source = out_of_sample_rows(index, eps)
    mans = {
        k: json.loads((models / k / "forecaster.json").read_text())
        for k in ("gbt", "lqr", "cond_by_hour", "persistence")
    }
    g = mans["gbt"]
    suite = {
        "step_s": step_s,
        "horizon": g["horizon"],
        "quantiles": g["quantiles"],
        "n_lags": g["n_lags"],
        "out_of_sample": {"source": source, "rows": int(test.sum()), "runs": _runs(test, index)},
        "in_sample_rows": g["fit_report"]["rows_selected"],
        "grid": counts,
        "gbt_params": g["params"],
        "fit_seconds": {k: m.get("fit_seconds", 0.0) for k, m in mans.items()},
        "fit_cpu_seconds": {k: float("nan") for k in mans},
        "seconds": {"note": "resumed; episodes skipped"},
        "models": list(mans),
    }
    (models / SUITE).write_text(json.dumps(suite, indent=1, default=str))
    return suite


def run_case(
    label: str,
    work: Path,
    series: pd.Series,
    trials: int,
    horizon: int,
    resume: bool = False,
    episodes: bool = True,
) -> dict:
    data, models, rep = work / "data", work / "model", work / "report"
    t = time.perf_counter()
    if resume and (models / "persistence" / "forecaster.json").is_file():
        suite = resume_suite(data, models)
    else:
        write_virtual_ingest(data, series, episode_days=2.0, gaps=6, seed=1)
        suite = fit_suite(
            data,
            models,
            horizon=horizon,
            trials=trials,
            episodes=episodes,
            progress=lambda m: print(f"[{label}] {m}", flush=True),
        )
    fit_s = time.perf_counter() - t
    t = time.perf_counter()
    result = evaluate_suite(data, models, rep, progress=lambda m: print(f"[{label}] {m}", flush=True))
    eval_s = time.perf_counter() - t
    ablation = pd.read_csv(rep / "ablation.csv")
    return {
        "suite": suite,
        "result": result,
        "ablation": ablation,
        "fit_s": fit_s,
        "eval_s": eval_s,
        "checks": checks(result, ablation),
        "report": rep,
        "models": models,
        "data": data,
    }


def markdown(frame: pd.DataFrame) -> str:
    head = "| " + " | ".join(frame.columns) + " |\n" + "|---" * len(frame.columns) + "|"
    return head + "".join(
        "\n| " + " | ".join(str(v) for v in row) + " |" for row in frame.itertuples(index=False)
    )


def table(result: dict) -> str:
    lines = [
        "| lead | " + " | ".join(f"{n} MAE / CRPS" for n in result["models"]) + " |",
        "|---" * (len(result["models"]) + 1) + "|",
    ]
    for i, k in enumerate(result["leads"]):
        cells = []
        for m in result["models"].values():
            c = m["crps_m3h"][i] if m["crps_m3h"] else None
            cells.append(f"{m['mae_m3h'][i]:.0f} / {'–' if c is None else f'{c:.0f}'}")
        lines.append(f"| {k} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def load_avg() -> str:
    try:
        return ", ".join(f"{x:.1f}" for x in os.getloadavg())
    except OSError:
        return "n/a"


# Series of the issue-21 study: other steps, other towns (intake parameters), other zones.
STUDY_CASES = [
    {
        "label": "virtual station, 2 min",
        "step_s": 120.0,
        "horizon": 20,
        "intake": {},
        "tz": "UTC",
        "rain": True,
    },
    {
        "label": "other town, 15 min",
        "step_s": 900.0,
        "horizon": 16,
        "intake": {
            "dry_weather_mean_m3h": 2400.0,
            "daily_amplitude_frac": 0.4,
            "storms_per_day_winter": 0.5,
            "storm_peak_mean_m3h": 2500.0,
            "fast_response_h": 0.7,
            "noise_frac": 0.05,
            "max_m3h": 9000.0,
        },
        "tz": "Europe/Lisbon",
        "rain": False,
    },
    {
        "label": "other town, 1 h",
        "step_s": 3600.0,
        "horizon": 24,
        "intake": {
            "dry_weather_mean_m3h": 900.0,
            "daily_amplitude_frac": 0.45,
            "weekend_factor": 0.85,
            "storms_per_day_winter": 0.25,
            "storm_peak_mean_m3h": 700.0,
            "slow_share": 0.6,
            "slow_response_h": 48.0,
            "noise_frac": 0.04,
            "max_m3h": 4000.0,
        },
        "tz": "Europe/Berlin",
        "rain": False,
    },
]


def with_gaps(series: pd.Series, n_gaps: int, gap_h: float, rng: np.random.Generator) -> pd.Series:
    """The series with ``n_gaps`` missing stretches of ``gap_h`` hours (meter outages)."""
    out = series.copy()
    step_s = (series.index[1] - series.index[0]).total_seconds()
    length = max(1, int(round(gap_h * 3600 / step_s)))
    for start in rng.choice(np.arange(len(out) // 20, len(out) - length), size=n_gaps, replace=False):
        out.iloc[start : start + length] = np.nan
    return out


def rain_gains(
    series: pd.Series,
    rain: pd.DataFrame,
    n_lags: int,
    horizon: int,
    quantiles: list[float],
    params: dict,
    timezone: str,
    n_boot: int = 1000,
) -> dict:
    """Calibrated GBT without rain, with past rain, with past rain + rain forecast: CRPS per lead.

    First 70 % in sample, every valid issue row of the last 30 % (after an H-row purge)
    scored; gains against the variant without rain, with day-block bootstrap intervals.
    """
    from wetwell.forecast.forecaster import Forecaster
    from wetwell.forecast.metrics import crps_rows, day_block_ratio

    s, step_s = ft.uniform_series(series)
    n = len(s)
    train = np.zeros(n, dtype=bool)
    train[: int(0.7 * n)] = True
    test = np.zeros(n, dtype=bool)
    test[int(0.7 * n) + horizon : n - horizon] = True
    base = ft.all_features(n_lags)
    past = ft.rain_names((1.0, 3.0, 12.0))
    variants = {
        "no rain": base,
        "past rain": (*base, *past),
        "past rain + rain forecast": (*base, *past, "rain_fc"),
    }
    kinds = {label: "gbt" for label in variants}
    # auto reads every rain input and chooses per lead on its window whether its GBT reads
    # the rain forecast (docs/forecast.md): the variant the station would be served
    variants["auto, rain forecast chosen per lead"] = (*base, *past, "rain_fc")
    kinds["auto, rain forecast chosen per lead"] = "auto"
    w = s.to_numpy()
    idx = np.flatnonzero(test)
    y = np.stack([ft.targets(w, idx, k) for k in range(1, horizon + 1)], axis=1)
    days_of = (s.index[idx].as_unit("ns").asi8 // (86400 * 10**9)).astype(np.int64)
    per: dict[str, np.ndarray] = {}
    timing: dict[str, dict] = {}
    ok = np.isfinite(y).all(axis=1)
    choice: list[bool | None] = []
    for label, feats in variants.items():
        f = Forecaster(
            kinds[label],
            horizon=horizon,
            quantiles=quantiles,
            n_lags=n_lags,
            features=feats,
            params=params,
            timezone=timezone,
            calibration_frac=0.2,
        )
        t = time.perf_counter()
        f.fit(s, train, exog=rain)
        fit_s = time.perf_counter() - t
        if kinds[label] == "auto":
            choice = [e.get("rain_fc") for e in f.calibration["per_lead"]]
        _, q, _ = f.predict_array(s, test, exog=rain)
        ok &= np.isfinite(q).all(axis=(1, 2))
        per[label] = q
        r, fc = rain["rain_mm_h"].to_numpy(), rain["rain_fc_mm_h"].to_numpy()
        need = f.history_steps
        lat = []
        for i in idx[:: max(1, len(idx) // 200)][:200]:
            t = time.perf_counter()
            f.predict_one(
                w[i - need + 1 : i + 1], s.index[i], r[i - need + 1 : i + 1], fc[i + 1 : i + 1 + horizon]
            )
            lat.append(time.perf_counter() - t)
        timing[label] = {"fit_s": fit_s, "predict_one_median_ms": float(1e3 * np.median(lat))}
    rows = {
        label: np.stack([crps_rows(y[ok, a], q[ok, a, :], quantiles) for a in range(horizon)], axis=1)
        for label, q in per.items()
    }
    rng = np.random.default_rng(0)
    out: dict = {
        "scored_rows": int(ok.sum()),
        "timing": timing,
        "crps_per_lead_m3h": {},
        "ratio_to_no_rain": {},
        "auto_rain_fc_per_lead": choice,
    }

    def ratio_of(num: np.ndarray, den: np.ndarray) -> dict:
        ratio, lo, hi = day_block_ratio(num, den, days_of[ok], n_boot, rng)
        return {"ratio": ratio.tolist(), "low": lo.tolist(), "high": hi.tolist()}

    for label, r in rows.items():
        out["crps_per_lead_m3h"][label] = r.mean(axis=0).tolist()
        if label != "no rain":
            out["ratio_to_no_rain"][label] = ratio_of(r, rows["no rain"])
    # the paired figure the per-lead choice is about: the same GBT with / without the forecast
    out["forecast_over_past_only"] = ratio_of(rows["past rain + rain forecast"], rows["past rain"])
    return out


def year_fit(model_params: dict, days: float, kinds: tuple[str, ...] = ("gbt", "auto")) -> dict:
    """A year of 2-min virtual intake with rain: the chosen model (auto) with every input, fit and latency."""
    from wetwell.forecast.forecaster import Forecaster
    from wetwell.forecast.io import virtual_intake_and_rain
    from wetwell.station.intake import RainGauge

    model = load_station(ROOT / "stations" / "default.yaml").virtual.intake
    s, rain = virtual_intake_and_rain(
        model, "2023-01-01", days, 120.0, np.random.default_rng(2024), gauge=RainGauge()
    )
    feats = (*ft.all_features(3), *ft.rain_names((1.0, 3.0, 12.0), forecast=True))
    out = {"days": days}
    for kind in kinds:
        f = Forecaster(
            kind,
            horizon=20,
            n_lags=3,
            features=feats,
            params=model_params,
            calibration_frac=0.2,
            adapt_rate=0.02,
        )
        t, c = time.perf_counter(), time.process_time()
        f.fit(s, exog=rain)
        out[kind] = {"fit_s": time.perf_counter() - t, "fit_cpu_s": time.process_time() - c}
        out[kind]["fit_cpu_s_by_stage"] = f.fit_report.get("cpu_s")
        out[kind]["choice"] = f.calibration.get("choice")
        out[kind]["choice_per_lead"] = [
            f"{e['gbt_start'] or 'lqr'}/{e['weight_gbt']:g}"
            for e in f.calibration.get("per_lead", [])
            if "weight_gbt" in e
        ]
        out[kind]["n_boosters"] = sum(len(getattr(reg, "gbt", reg).boosters) for reg in f.regressors)
        w, r, fc = s.to_numpy(), rain["rain_mm_h"].to_numpy(), rain["rain_fc_mm_h"].to_numpy()
        need = f.history_steps
        lat, cpu = [], []
        # consecutive issue rows, as the service calls it (the tracker scores its earlier forecasts)
        for i in range(len(w) // 2, len(w) // 2 + 620):
            t, c = time.perf_counter(), time.thread_time()
            f.predict_one(w[i - need + 1 : i + 1], s.index[i], r[i - need + 1 : i + 1], fc[i + 1 : i + 21])
            lat.append(time.perf_counter() - t)
            cpu.append(time.thread_time() - c)
        ms, cpu_ms = 1e3 * np.asarray(lat[20:]), 1e3 * np.asarray(cpu[20:])
        out[kind].update(
            {
                "predict_one_median_ms": float(np.median(ms)),
                "predict_one_p95_ms": float(np.percentile(ms, 95)),
                "predict_one_cpu_median_ms": float(np.median(cpu_ms)),
                "predict_one_cpu_p95_ms": float(np.percentile(cpu_ms, 95)),
                "load": load_avg(),
            }
        )
        print(f"[year] {kind}: {out[kind]}", flush=True)
    return out


def choice_check(days_2min: float, days_15min: float, stride: int, n_boot: int = 1000) -> dict:
    """``auto`` choosing on every fit row against choosing on every ``stride``-th: out-of-sample scores.

    The year's fit thins its ~210,000 fit rows to one in 6 (``CHOICE_ROWS``); shorter series
    are not thinned by default, so here the thinning is forced at the year's stride on the
    study's 2-min (with rain) and 15-min series: first 70 % in sample, every valid issue row
    of the last 30 % scored, fixed and tracked shifts, ratio of CRPS thinned / every row
    per lead with day-block intervals.
    """
    from wetwell.forecast.forecaster import Forecaster
    from wetwell.forecast.io import virtual_intake_and_rain
    from wetwell.forecast.metrics import calibration_deviation, crps_rows, day_block_ratio
    from wetwell.forecast.models import GBT_DEFAULTS
    from wetwell.station.intake import RainGauge

    base_model = load_station(ROOT / "stations" / "default.yaml").virtual.intake
    quantiles = [0.05, 0.1, 0.25, 0.5, 0.75, 0.9, 0.95]
    out: dict = {"stride": stride, "cases": []}
    for j, days in ((0, days_2min), (1, days_15min)):
        case = STUDY_CASES[j]
        s, rain = virtual_intake_and_rain(
            base_model.model_copy(update=case["intake"]),
            "2023-01-01",
            days,
            case["step_s"],
            np.random.default_rng(100 + j),
            gauge=RainGauge() if case["rain"] else None,
            timezone=case["tz"],
        )
        s = with_gaps(s, 8, 3.0, np.random.default_rng(200 + j))
        horizon, n = case["horizon"], len(s)
        train = np.zeros(n, dtype=bool)
        train[: int(0.7 * n)] = True
        test = np.zeros(n, dtype=bool)
        test[int(0.7 * n) + horizon : n - horizon] = True
        feats = (
            (*ft.all_features(3), *ft.rain_names((1.0, 3.0, 12.0), forecast=True)) if case["rain"] else None
        )
        params = {**GBT_DEFAULTS, "min_data_in_leaf": int(min(500, max(20, int(0.7 * n) // 100)))}
        n_fit = int(0.8 * train.sum())  # about the rows before the window
        w = s.to_numpy()
        idx = np.flatnonzero(test)
        y = np.stack([ft.targets(w, idx, k) for k in range(1, horizon + 1)], axis=1)
        days_of = (s.index[idx].as_unit("ns").asi8 // (86400 * 10**9)).astype(np.int64)
        res: dict = {"label": case["label"], "days": days, "variants": {}}
        rows: dict[str, np.ndarray] = {}
        for label, choice_rows in (("every row", None), (f"every {stride}th row", -(-n_fit // stride))):
            f = Forecaster(
                "auto",
                horizon=horizon,
                quantiles=quantiles,
                n_lags=3 if case["rain"] else 4,
                features=feats,
                params=params,
                timezone=case["tz"],
                calibration_frac=0.2,
                adapt_rate=0.02,
                choice_rows=choice_rows,
            )
            t, c = time.perf_counter(), time.process_time()
            f.fit(s, train, exog=rain)
            v: dict = {"fit_s": time.perf_counter() - t, "fit_cpu_s": time.process_time() - c}
            v["choice"] = [
                f"{e['gbt_start'] or 'lqr'}/{e['weight_gbt']:g}" for e in f.calibration["per_lead"]
            ]
            v["choice_stride"] = f.calibration.get("choice", {}).get("stride")
            for shift, adapt in (("fixed", False), ("tracked", True)):
                _, q, _ = f.predict_array(s, test, exog=rain, adapt=adapt)
                ok = np.isfinite(y).all(axis=1) & np.isfinite(q).all(axis=(1, 2))
                r = np.stack([crps_rows(y[ok, a], q[ok, a, :], quantiles) for a in range(horizon)], axis=1)
                rows[f"{label}/{shift}"] = r
                dev = [
                    float(np.abs(calibration_deviation(y[ok, a], q[ok, a, :], quantiles)).max())
                    for a in range(horizon)
                ]
                v[shift] = {
                    "crps_per_lead_m3h": r.mean(axis=0).tolist(),
                    "worst_calibration_points_per_lead": [100 * d for d in dev],
                    "scored_rows": int(ok.sum()),
                }
            res["variants"][label] = v
            res["ok_rows"] = ok
            print(f"[choice] {case['label']} {label}: fit {v['fit_s']:.0f} s, {v['choice']}", flush=True)
        ok = res.pop("ok_rows")
        rng = np.random.default_rng(0)
        thin = f"every {stride}th row"
        res["ratio_thinned_to_every_row"] = {}
        for shift in ("fixed", "tracked"):
            ratio, lo, hi = day_block_ratio(
                rows[f"{thin}/{shift}"], rows[f"every row/{shift}"], days_of[ok], n_boot, rng
            )
            res["ratio_thinned_to_every_row"][shift] = {
                "ratio": ratio.tolist(),
                "low": lo.tolist(),
                "high": hi.tolist(),
            }
        res["load"] = load_avg()
        out["cases"].append(res)
    return out


def choice_markdown(res: dict, command: str) -> str:
    """``forecast_choice.md``: the thinned choice against the full one, per case and lead."""
    thin = f"every {res['stride']}th row"
    lines = [
        "# `auto`'s per-lead choice on thinned rows against every row",
        "",
        f"Command: `{command}`. Machine: {platform.node() or 'this machine'}, load after each case below. "
        "Both variants are today's `auto` (candidates LQR, GBT from the linear base, GBT flat, their "
        "means; the chosen members refitted on every row); they differ only in the rows the "
        f"candidates are fitted on to choose: every fit row, or every {res['stride']}-th (a year of "
        "2-min data gets stride 6 from `CHOICE_ROWS` = 40,000). First 70 % in sample, every valid "
        "issue row of the last 30 % scored; intervals: 95 % day-block bootstrap.",
        "",
    ]
    for c in res["cases"]:
        v_all, v_thin = c["variants"]["every row"], c["variants"][thin]
        lines += [
            f"## {c['label']}, {c['days']:g} days (load after: {c['load']})",
            "",
            f"Fit: every row {v_all['fit_s']:.0f} s wall / {v_all['fit_cpu_s']:.0f} s CPU; thinned "
            f"{v_thin['fit_s']:.0f} s / {v_thin['fit_cpu_s']:.0f} s CPU (stride {v_thin['choice_stride']}).",
            "",
            "| lead | choice, every row | choice, thinned | CRPS thinned / every row, fixed shift | "
            "tracked 0.02 | worst calibration (points), every row / thinned, fixed | tracked |",
            "|---|---|---|---|---|---|---|",
        ]
        rt = c["ratio_thinned_to_every_row"]
        for a in range(len(v_all["choice"])):
            lines.append(
                f"| {a + 1} | {v_all['choice'][a]} | {v_thin['choice'][a]} | {_interval(rt['fixed'], a)} | "
                f"{_interval(rt['tracked'], a)} | "
                f"{v_all['fixed']['worst_calibration_points_per_lead'][a]:.1f} / "
                f"{v_thin['fixed']['worst_calibration_points_per_lead'][a]:.1f} | "
                f"{v_all['tracked']['worst_calibration_points_per_lead'][a]:.1f} / "
                f"{v_thin['tracked']['worst_calibration_points_per_lead'][a]:.1f} |"
            )
        for shift in ("fixed", "tracked"):
            r = rt[shift]
            lines.append("")
            lines.append(
                f"{shift}: CRPS ratio {min(r['ratio']):.3f}–{max(r['ratio']):.3f} over leads "
                f"(intervals {min(r['low']):.3f}–{max(r['high']):.3f}); worst calibration, max over leads, "
                f"every row {max(v_all[shift]['worst_calibration_points_per_lead']):.1f} points, thinned "
                f"{max(v_thin[shift]['worst_calibration_points_per_lead']):.1f}."
            )
        lines.append("")
    return "\n".join(lines) + "\n"


def _interval(d: dict, a: int) -> str:
    return f"{d['ratio'][a]:.3f} [{d['low'][a]:.3f}, {d['high'][a]:.3f}]"


def season_lines(g: dict, h: dict, p: dict | None, head: str) -> list[str]:
    """Worst calibration per season (meteorological, station clock): max over leads, and its lead."""
    seasons = h.get("calibration_by_season")
    if not seasons:
        return []
    lines = [
        "",
        "Calibration per season of the issue time (DJF, MAM, JJA, SON on the station's clock): the worst "
        "|empirical − nominal| of any quantile, max over leads [at lead], points:",
        "",
        f"| season | scored issue rows | gbt | {head} | skforecast |",
        "|---|---|---|---|---|",
    ]

    def worst(o: dict | None, name: str) -> str:
        w = ((o or {}).get("calibration_by_season") or {}).get(name)
        if not w:
            return "–"
        per = w["worst_calibration_points_per_lead"]
        a = int(np.argmax(per))
        return f"{per[a]:.1f} [{a + 1}]"

    for name, entry in seasons.items():
        lines.append(
            f"| {name} | {entry['issue_rows']} | {worst(g, name)} | {worst(h, name)} | {worst(p, name)} |"
        )
    return lines


def study_markdown(
    results: list[dict], rain: dict | None, year: dict | None, args: argparse.Namespace, command: str = ""
) -> str:
    lines = [
        "# Forecast study (issue 21): calibration, per-lead choice, rain, the peer",
        "",
        f"Produced by `benchmarks/bench_forecast.py {command or ' '.join(sys.argv[1:])}` on a shared 2-core machine (load average at start "
        f"{results[0]['load'] if results else load_avg()}). Each series: virtual-station intake generator, meter noise 1.5 %, "
        "8 gaps of 3 h (NaN); first 70 % in sample (the latest 20 % of it calibrates), "
        + "issue rows in the last 30 % (every row, or every N-th: said per case) scored when "
        "their inputs and all H targets are valid. Intervals: 95 % "
        "day-block bootstrap (1000 resamples of whole days). Ratios < 1 favour the first named.",
        "",
    ]
    for r in results:
        c, cmp = r["case"], r["cmp"]
        info = cmp["info"]
        lines += [
            f"## {c['label']} ({info['days']:.0f} days, step {c['step_s']:g} s, H = {c['horizon']}, "
            f"time zone {c['tz']})",
            "",
            f"{info['fit_rows']} in-sample rows, {info['n_issues']} scored issue times "
            f"(every {info.get('issue_stride', 1)}-th row; "
            f"{info['issues_skipped_for_gaps']} skipped for gaps, {info['missing_steps']} missing steps); "
            f"lags {r['n_lags']}; GBT `{json.dumps(info['params'])}` on both sides; "
            f"auto's GBT weight per lead: {cmp['ours']['auto'].get('weight_gbt_per_lead')}"
            + (
                f", its GBT's start per lead (linear base or flat): {cmp['ours']['auto']['gbt_start_per_lead']}."
                if "gbt_start_per_lead" in cmp["ours"]["auto"]
                else ". **Measured with the previous `auto`** (candidates: the LQR, the linear-base GBT, "
                "their mean; no refit after the choice): today's adds the flat GBT and the refit."
            ),
            "",
            "Summary over leads (worst calibration: the largest |empirical − nominal| of any quantile at "
            "any lead; ratios: the largest over leads, with the upper end of its 95 % interval):",
            "",
            "| model | worst calibration (points) | max CRPS / persistence MAE [upper] | "
            "max CRPS / skforecast [upper] |",
            "|---|---|---|---|",
        ]
        p = cmp["peer"][0] if cmp["peer"] else None
        for name, o in cmp["ours"].items():
            ratio = o.get("crps_over_persistence_mae")
            vs = p["ours_over_peer"].get(name) if p else None
            lines.append(
                f"| {name} | {max(o['worst_calibration_points_per_lead']):.1f} | "
                + (f"{max(ratio['ratio']):.3f} [{max(ratio['high']):.3f}]" if ratio else "–")
                + " | "
                + (f"{max(vs['ratio']):.3f} [{max(vs['high']):.3f}]" if vs else "–")
                + " |"
            )
        if p:
            lines.append(f"| skforecast | {max(p['worst_calibration_points_per_lead']):.1f} | – | 1 |")
        head = args.headline if args.headline in cmp["ours"] else "auto"
        h = cmp["ours"][head]
        lines += [
            "",
            f"Per lead, `{head}` (the model `wetwell forecast fit` saves) beside the GBT with a fixed shift:",
            "",
            f"| lead | worst calibration gbt / {head} / skforecast (points) | CRPS / persistence MAE, {head} | "
            f"CRPS {head} / skforecast | gbt / skforecast |",
            "|---|---|---|---|---|",
        ]
        # a run of auto alone (--study-kinds auto) has no gbt columns
        g, au = cmp["ours"].get("gbt") or {}, cmp["ours"]["auto"]
        for a in range(c["horizon"]):
            peer_cal = f"{p['worst_calibration_points_per_lead'][a]:.1f}" if p else "–"
            vs_g = _interval(p["ours_over_peer"]["gbt"], a) if p and g else "–"
            vs_h = _interval(p["ours_over_peer"][head], a) if p else "–"
            g_cal = f"{g['worst_calibration_points_per_lead'][a]:.1f}" if g else "–"
            lines.append(
                f"| {a + 1} | {g_cal} / "
                f"{h['worst_calibration_points_per_lead'][a]:.1f} / {peer_cal} | "
                f"{_interval(h['crps_over_persistence_mae'], a)} | {vs_h} | {vs_g} |"
            )
        lines += season_lines(g, h, p, head)
        lines += [
            "",
            (f"Fit: gbt {g['fit_s']:.0f} s wall, " if g else "Fit: ")
            + f"auto {au['fit_s']:.0f} s wall ({au.get('fit_cpu_s', float('nan')):.0f} s CPU)"
            + (f", skforecast {p['fit_s']:.0f} s" if p else "")
            + (
                f"; predict_one median gbt {g['predict_one_median_ms']:.2f} ms wall"
                if g
                else "; predict_one median"
            )
            + (f" ({g['predict_one_cpu_median_ms']:.2f} ms CPU)" if "predict_one_cpu_median_ms" in g else "")
            + f", auto {au['predict_one_median_ms']:.2f} ms wall"
            + (
                f" ({au['predict_one_cpu_median_ms']:.2f} ms CPU)."
                if "predict_one_cpu_median_ms" in au
                else "."
            )
            + ("" if p else f" {cmp['peer_note']}"),
            "",
        ]
    if rain:
        lines += [
            "## Rain on the virtual station (2 min): CRPS gain per lead",
            "",
            f"Calibrated GBT, same split (every valid issue row of the last 30 %: {rain['scored_rows']} rows); "
            "past rain = gauge sums over 1, 3, 12 h; rain forecast = forecast depth from issue to target time "
            "(the virtual station's noisy forecast: storms moved by N(0, 0.5 h), amounts x lognormal(0.4), "
            "10 % missed). Ratio to the GBT without rain, 95 % day-block interval; gain = 1 − ratio. "
            "'with forecast / past rain only': the two GBTs with rain, paired. The last two columns: `auto` "
            "with every rain input, which chooses per lead on its window whether its GBT reads the forecast "
            "(LQR: the LQR alone was chosen, which reads it).",
            "",
            "| lead | CRPS no rain (m³/h) | past rain / no rain | past rain + forecast / no rain | "
            "with forecast / past rain only | auto's GBT reads the forecast | auto / no rain |",
            "|---|---|---|---|---|---|---|",
        ]
        base = rain["crps_per_lead_m3h"]["no rain"]
        auto_label = "auto, rain forecast chosen per lead"
        chosen = rain.get("auto_rain_fc_per_lead") or []
        for a in range(len(base)):
            pick = chosen[a] if a < len(chosen) else "–"
            lines.append(
                f"| {a + 1} | {base[a]:.0f} | {_interval(rain['ratio_to_no_rain']['past rain'], a)} | "
                f"{_interval(rain['ratio_to_no_rain']['past rain + rain forecast'], a)} | "
                + (
                    _interval(rain["forecast_over_past_only"], a)
                    if "forecast_over_past_only" in rain
                    else "–"
                )
                + f" | {'yes' if pick is True else 'no' if pick is False else 'LQR' if pick is None else '–'} | "
                + (
                    _interval(rain["ratio_to_no_rain"][auto_label], a)
                    if auto_label in rain["ratio_to_no_rain"]
                    else "–"
                )
                + " |"
            )
        t = rain["timing"]
        lines += [
            "",
            "predict_one with all inputs (median): "
            + ", ".join(f"{k} {v['predict_one_median_ms']:.2f} ms" for k, v in t.items()),
            "",
        ]
    if year:
        lines += [
            f"## A year's fit ({year['days']:g} days of 2-min data, H = 20, 7 quantiles, rain inputs)",
            "",
            "| model | fit wall (s) | fit CPU (s) | predict_one wall median / p95 (ms) | "
            "predict_one CPU median / p95 (ms) | load after |",
            "|---|---|---|---|---|---|",
            *[
                f"| {k} (tracking 0.02) | {year[k]['fit_s']:.0f} | {year[k]['fit_cpu_s']:.0f} | "
                f"{year[k]['predict_one_median_ms']:.2f} / {year[k]['predict_one_p95_ms']:.2f} | "
                + (
                    f"{year[k]['predict_one_cpu_median_ms']:.2f} / {year[k]['predict_one_cpu_p95_ms']:.2f}"
                    if "predict_one_cpu_median_ms" in year[k]
                    else "–"
                )
                + f" | {year[k].get('load', '–')} |"
                for k in ("gbt", "auto")
                if k in year
            ],
            "",
        ]
        for k in ("gbt", "auto"):
            stages = (year.get(k) or {}).get("fit_cpu_s_by_stage")
            if stages:  # runs before the stages were timed have none
                lines.append(
                    f"{k}: fit CPU by stage "
                    + ", ".join(f"{name} {v:.0f} s" for name, v in stages.items())
                    + (
                        f"; candidates on every {year[k]['choice']['stride']}th fit row"
                        if (year[k].get("choice") or {}).get("stride", 1) > 1
                        else "; candidates on every fit row"
                    )
                    + (f"; {year[k]['n_boosters']} boosters kept" if "n_boosters" in year[k] else "")
                    + (
                        f"; choice per lead {', '.join(year[k]['choice_per_lead'])}"
                        if year[k].get("choice_per_lead")
                        else ""
                    )
                    + "."
                )
                lines.append("")
    return "\n".join(lines)


def tracker_cost(horizon: int = 20, n_quantiles: int = 7, calls: int = 2000) -> dict[str, float]:
    """CPU per ``OnlineTracker.issue`` call (what tracking adds to ``predict_one``) [ms]."""
    from wetwell.forecast.conformal import OnlineTracker

    step_ns = 120 * 10**9
    tr = OnlineTracker(
        np.linspace(0.05, 0.95, n_quantiles),
        np.arange(1, horizon + 1, dtype=np.int64),
        np.zeros((horizon, n_quantiles)),
        np.full(horizon, 5.0),
        step_ns,
    )
    rng = np.random.default_rng(0)
    history = rng.normal(1000.0, 50.0, 100)
    cpu = []
    for i in range(calls):
        q = np.sort(rng.normal(1000.0, 50.0, (horizon, n_quantiles)), axis=1)
        c = time.thread_time()
        tr.issue(q, history, i * step_ns)
        cpu.append(time.thread_time() - c)
    ms = 1e3 * np.asarray(cpu[100:])  # after the pending forecasts filled up
    return {"median_ms": float(np.median(ms)), "p95_ms": float(np.percentile(ms, 95))}


def run_study(args: argparse.Namespace) -> None:
    """The issue-21 study on three series; writes ``benchmarks/results/forecast_study.md`` and ``.json``."""
    from wetwell.forecast.io import virtual_intake_and_rain
    from wetwell.forecast.models import GBT_DEFAULTS
    from wetwell.station.intake import RainGauge

    base_model = load_station(ROOT / "stations" / "default.yaml").virtual.intake
    quantiles = [0.05, 0.1, 0.25, 0.5, 0.75, 0.9, 0.95]
    results: list[dict] = []
    rain_res = None
    out = args.study_out

    def write(results: list[dict], rain_res: dict | None, year: dict | None) -> None:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.with_suffix(".json").write_text(  # first: a table that fails to render keeps its figures
            json.dumps(
                {"command": " ".join(sys.argv[1:]), "results": results, "rain": rain_res, "year": year},
                indent=1,
                default=str,
            )
        )
        out.write_text(study_markdown(results, rain_res, year, args))
        print(f"wrote {out}", flush=True)

    for j, case in enumerate(STUDY_CASES):
        if args.study_only and case["label"] not in args.study_only:
            continue
        model = base_model.model_copy(update=case["intake"])
        days = {
            120.0: args.study_days,
            900.0: args.study_days_15min or 3 * args.study_days,
            3600.0: args.study_days_1h or 6 * args.study_days,
        }[case["step_s"]]
        s, rain = virtual_intake_and_rain(
            model,
            "2023-01-01",
            days,
            case["step_s"],
            np.random.default_rng(100 + j),
            gauge=RainGauge() if case["rain"] else None,
            timezone=case["tz"],
        )
        s = with_gaps(s, 8, 3.0, np.random.default_rng(200 + j))
        n_fit = int(0.7 * len(s))
        params = {**GBT_DEFAULTS, "min_data_in_leaf": int(min(500, max(20, n_fit // 100)))}
        if args.bags > 1:  # our side only: the peer's LGBMRegressor has no such parameter
            params["n_bags"] = args.bags
        n_lags = 4
        print(f"[study] {case['label']}: {len(s)} rows", flush=True)
        cmp = peer(
            s,
            n_lags,
            case["horizon"],
            quantiles,
            params,
            args.work / f"study{j}",
            None,
            None if args.every_row or args.issue_stride else args.peer_issues,
            timezone=case["tz"],
            ours_kinds=tuple(args.study_kinds),
            calibration_frac=0.2,
            issue_stride=args.issue_stride or (1 if args.every_row else None),
            track_rates=tuple(args.track_rates),
            # single-thread LightGBM on the peer side: skforecast's default threads spin in
            # OpenMP on a shared machine (docs/forecast.md: 21 s to 424 s for one fit)
            peer_configs=(1,),
        )
        results.append({"case": case, "cmp": cmp, "n_lags": n_lags, "load": load_avg()})
        write(results, rain_res, None)  # after each case: a stopped run keeps what it measured
        if case["rain"] and rain is not None and not args.no_rain_gains:
            print("[study] rain gains", flush=True)
            rain_res = rain_gains(s, rain, 3, case["horizon"], quantiles, params, case["tz"])
            write(results, rain_res, None)
    year = year_fit({**GBT_DEFAULTS}, 365.0, tuple(args.year_fit_kinds)) if args.year_fit else None
    write(results, rain_res, year)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--days", type=float, default=365.0, help="2-min case; the GBT fit is timed at this size")
    ap.add_argument("--days-15min", type=float, default=120.0)
    ap.add_argument("--trials", type=int, default=2, help="Optuna trials of the 2-min case")
    ap.add_argument(
        "--episodes",
        action="store_true",
        help="also write the 2-min episode forecasts (3 more full-size GBT fits; off by default for time)",
    )
    ap.add_argument("--peer-days", type=float, default=14.0, help="reduced size of the skforecast comparison")
    ap.add_argument("--peer-issues", type=int, default=150, help="out-of-sample issue times scored there")
    ap.add_argument("--work", type=Path, default=Path("/tmp/wetwell-bench-forecast"))
    ap.add_argument(
        "--resume", action="store_true", help="reuse models saved by a stopped run (skips episodes)"
    )
    ap.add_argument("--study", action="store_true", help="the issue-21 study instead (forecast_study.md)")
    ap.add_argument("--study-days", type=float, default=30.0, help="2-min days; 15-min x3, 1-h x6")
    ap.add_argument(
        "--study-days-15min", type=float, default=None, help="15-min days (default 3 x --study-days)"
    )
    ap.add_argument("--study-days-1h", type=float, default=None, help="1-h days (default 6 x --study-days)")
    ap.add_argument(
        "--every-row",
        action="store_true",
        help="score every valid issue row of the last 30 %% (not --peer-issues)",
    )
    ap.add_argument(
        "--study-out",
        type=Path,
        default=ROOT / "benchmarks" / "results" / "forecast_study.md",
        help="study table",
    )
    ap.add_argument(
        "--track-rates", type=float, nargs="*", default=[0.02, 0.05, 0.1], help="tracked-shift rates to score"
    )
    ap.add_argument("--tracker-cost", action="store_true", help="CPU per tracked-shift update (H 20, 7 q)")
    ap.add_argument("--headline", default="auto+track0.02", help="the study's per-lead model")
    ap.add_argument(
        "--render",
        type=Path,
        nargs="*",
        default=None,
        help="re-render --study-out from these forecast_study.json files (merged), no run",
    )
    ap.add_argument(
        "--issue-stride", type=int, default=None, help="score every N-th issue row of the last 30 %%"
    )
    ap.add_argument("--study-kinds", nargs="*", default=["gbt", "auto"], help="our models in the study")
    ap.add_argument(
        "--bags", type=int, default=1, help="study: GBT members averaged per quantile (params n_bags)"
    )
    ap.add_argument("--no-rain-gains", action="store_true", help="skip the rain table (3 more GBT fits)")
    ap.add_argument(
        "--year-fit-kinds", nargs="*", default=["auto"], help="models --year-fit times (auto: what fit saves)"
    )
    ap.add_argument("--study-only", nargs="*", default=None, help="labels of the study cases to run")
    ap.add_argument("--year-fit", action="store_true", help="with --study: time a year's fit with rain")
    ap.add_argument(
        "--choice-check",
        type=int,
        default=None,
        metavar="STRIDE",
        help="auto choosing on every STRIDE-th fit row vs every row (forecast_choice.md)",
    )
    ap.add_argument("--choice-days", type=float, nargs=2, default=[60.0, 180.0], help="2-min and 15-min days")
    args = ap.parse_args()
    if args.choice_check:
        res = choice_check(args.choice_days[0], args.choice_days[1], args.choice_check)
        path = ROOT / "benchmarks" / "results" / "forecast_choice.md"
        path.with_suffix(".json").write_text(json.dumps(res, indent=1, default=str))
        path.write_text(choice_markdown(res, "benchmarks/bench_forecast.py " + " ".join(sys.argv[1:])))
        print(f"wrote {path}", flush=True)
        return
    if args.tracker_cost:
        print(json.dumps(tracker_cost()))
        return
    if args.render:
        # several runs' JSON files into one table: cases in the order given, the last rain and
        # year sections; each run's command is named
        runs = [json.loads(path.read_text()) for path in args.render]
        results = [r for run in runs for r in run["results"]]
        rain_res = next((run["rain"] for run in reversed(runs) if run.get("rain")), None)
        year = next((run["year"] for run in reversed(runs) if run.get("year")), None)
        command = " and ".join(f"`{run['command']}`" for run in runs).strip("`")
        text = study_markdown(results, rain_res, year, args, command)
        names = ", ".join(f"`{path.name}`" for path in args.render)
        note = f"Tables re-rendered from {names} (`--headline {args.headline}`); the runs were p"
        args.study_out.write_text(text.replace("P", note, 1))
        if len(runs) > 1:
            merged = {"command": command, "results": results, "rain": rain_res, "year": year}
            args.study_out.with_suffix(".json").write_text(json.dumps(merged, indent=1, default=str))
        return
    if args.study:
        run_study(args)
        return
    t_run = time.perf_counter()
    info = machine()
    model = load_station(ROOT / "stations" / "default.yaml").virtual.intake

    s2 = virtual_inflow(model, "2023-01-01", args.days, 120.0, np.random.default_rng(2024))
    main_case = run_case(
        "2min", args.work / "2min", s2, args.trials, 20, resume=args.resume, episodes=args.episodes
    )
    lat = latency(main_case["models"], s2)
    s15 = virtual_inflow(model, "2023-01-01", args.days_15min, 900.0, np.random.default_rng(7))
    case15 = run_case("15min", args.work / "15min", s15, 0, 8)
    r, suite = main_case["result"], main_case["suite"]
    print("[peer] skforecast comparison", flush=True)
    cmp = peer(
        s2,
        int(suite["n_lags"]),
        20,
        [float(q) for q in suite["quantiles"]],
        suite["gbt_params"],
        args.work,
        args.peer_days,
        args.peer_issues,
    )
    g = r["models"]["gbt"]
    jobs = default_jobs()
    wall = time.perf_counter() - t_run
    ep = suite["seconds"].get("episodes")
    lines = [
        "# Forecast benchmark (issue 4)",
        "",
        "Produced by `benchmarks/bench_forecast.py` "
        f"(`--days {args.days:g} --trials {args.trials} --days-15min {args.days_15min:g} --peer-days "
        f"{args.peer_days:g}{' --episodes' if args.episodes else ''}`). Virtual-station intake (default "
        "station, 1.5 % white meter noise), stand-in ingest folder with 2-day episodes, a seeded random "
        "20 % of them test (the out-of-sample period); in-sample = the rest, purged.",
        "",
        "## Machine",
        "",
        *[f"- {k}: {v}" for k, v in info.items()],
        f"- load average at end (1/5/15 min): {load_avg()}",
        f"- whole benchmark: {wall:.0f} s wall",
        "- the machine may be shared with other jobs: wall times are then upper bounds; CPU times are "
        "the fairer figure.",
        "",
        "## Speed",
        "",
        "| what | measured | target |",
        "|---|---|---|",
        f"| GBT fit, {len(g['mae_m3h'])} leads x {len(suite['quantiles'])} quantiles, "
        f"{suite['in_sample_rows']} in-sample rows (full size) | {suite['fit_seconds']['gbt']:.0f} s wall, "
        f"{suite['fit_cpu_seconds']['gbt']:.0f} s CPU ({jobs} leads side by side, 1 LightGBM thread each) "
        "| < 600 s |",
        f"| lag choice (LQR median, 1…16 lags) | {suite['seconds'].get('lags', 0):.0f} s | – |",
        f"| Optuna tuning ({args.trials} trials x 3 folds, leads 1 and H, 3 quantiles, <= 40k rows) | "
        f"{suite['seconds'].get('tuning', 0):.0f} s | – |",
        "| episode forecasts (test + 3 out-of-fold GBT fits, q25/q50/q75) | "
        + (f"{ep:.0f} s" if ep is not None else "not run (`--episodes`; tested at small size)")
        + " | – |",
        f"| LQR fit (20k rows per lead) | {suite['fit_seconds']['lqr']:.0f} s | – |",
        f"| whole `fit` | {main_case['fit_s']:.0f} s | – |",
        f"| whole `evaluate` (scores, ablation, lag curve, figures) | {main_case['eval_s']:.0f} s | – |",
        f"| `predict_one`, {lat['n_boosters']} boosters, one issue time | median {lat['median_ms']:.2f} ms, "
        f"p95 {lat['p95_ms']:.2f} ms, max {lat['max_ms']:.2f} ms | < 5 ms |",
        f"| same with `Booster.predict` per booster | {lat['booster_predict_ms']:.1f} ms | – |",
        "",
        f"Chosen lags: {suite['n_lags']}; GBT hyper-parameters: `{json.dumps(suite['gbt_params'])}`.",
        "",
        "## Scores out of sample (2-min, m³/h)",
        "",
        table(r),
        "",
        "GBT calibration deviation (empirical − nominal, points): "
        + ", ".join(f"{k}: {100 * v:+.2f}" for k, v in g["calibration_dev"].items()),
        "",
        "## Acceptance checks",
        "",
        *[
            f"- [{'x' if ok else ' '}] {name}" + (f" — {note}" if note else "")
            for name, ok, note in main_case["checks"]
        ],
        "",
        "## Ablation, lead 1, LQR (this data vs the paper)",
        "",
        markdown(main_case["ablation"].round(1)),
        "",
        f"## Same command on a 15-min series ({args.days_15min:g} days, H = 8, defaults, no tuning)",
        "",
        table(case15["result"]),
        "",
        *[
            f"- [{'x' if ok else ' '}] {name}" + (f" — {note}" if note else "")
            for name, ok, note in case15["checks"]
        ],
        "",
        "## Peer: skforecast (issue 10, comparison 2)",
        "",
        peer_markdown(cmp),
        "",
    ]
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text("\n".join(lines))
    (args.work / "peer_comparison.json").write_text(json.dumps(cmp, indent=1))
    print(f"wrote {RESULTS} ({wall:.0f} s)")


if __name__ == "__main__":
    main()
