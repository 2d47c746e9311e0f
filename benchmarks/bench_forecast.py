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


def peer(
    series: pd.Series,
    n_lags: int,
    horizon: int,
    quantiles: list[float],
    params: dict,
    work: Path,
    days: float,
    n_issue: int = 300,
) -> dict:
    """Our GBT and skforecast's ForecasterDirect + LGBMRegressor(objective="quantile") on the same data.

    The first ``days`` of ``series`` (complete, no gaps). Both sides see the same rows:
    day one only feeds the 24-h-before value; of the rest, the first 70 % are in sample
    (both fit on the same issue rows, targets inside that span) and ``n_issue`` issue times
    every H steps in the last 30 % are scored with our metric functions. Features on both
    sides: lags 1…L (ours chosen), and for the target time hour, weekday, month and the
    value 24 h before it (skforecast takes the last four as ``exog``; ``cot`` and ``god``
    are left out of both because skforecast has no built-in window feature for them —
    on this data they change the ablation's CRPS by < 0.1 %). Our side runs in this
    process, skforecast in ``.venv-peer`` (``benchmarks/peer_forecast.py``) on Parquet files.
    """
    from wetwell.forecast.forecaster import Forecaster
    from wetwell.forecast.metrics import calibration_deviation, crps_quantiles, mae, rearrange

    s, step_s = ft.uniform_series(series)
    day = ft.steps_per_day(step_s)
    s = s.iloc[: int(round(days * 86400 / step_s))]
    w = s.to_numpy(dtype=float)
    if not np.isfinite(w).all():
        raise ValueError("peer comparison needs a complete series (no NaN)")
    n_p = len(w) - day  # rows the peer sees: day .. end
    fit_rows = int(0.7 * n_p)
    all_issues = np.arange(fit_rows, n_p - horizon, horizon)
    pick = np.unique(np.linspace(0, len(all_issues) - 1, min(n_issue, len(all_issues))).round().astype(int))
    issues = all_issues[pick]
    feats = (*ft.CALENDAR, *ft.lag_names(n_lags), "day_lag")
    exog_names = [*ft.CALENDAR, "day_lag"]
    info = {
        "rows": n_p,
        "fit_rows": fit_rows,
        "n_issues": len(issues),
        "days": days,
        "features": " ".join(feats),
        "n_quantiles": len(quantiles),
        "params": params,
    }

    # Ours: the same in-sample issue rows (the peer's first usable row is lags - 1).
    rows = np.zeros(day + fit_rows, dtype=bool)
    rows[day + n_lags - 1 :] = True
    ours = Forecaster(
        "gbt", horizon=horizon, quantiles=quantiles, n_lags=n_lags, features=feats, params=params
    )
    t, c = time.perf_counter(), time.process_time()
    ours.fit(s.iloc[: day + fit_rows], rows)
    ours_fit = {"fit_s": time.perf_counter() - t, "fit_cpu_s": time.process_time() - c}
    at = np.zeros(len(w), dtype=bool)
    at[day + issues] = True
    _, q_ours, n_missing = ours.predict_array(s, at)
    assert n_missing == 0
    lat = []
    for i in day + issues[:200]:
        t = time.perf_counter()
        ours.predict_one(w[i - ours.history_steps + 1 : i + 1], s.index[i])
        lat.append(time.perf_counter() - t)
    ours_fit["predict_one_median_ms"] = float(1e3 * np.median(lat))
    obs = w[day + issues[:, None] + np.arange(1, horizon + 1)[None, :]]

    def score(q: np.ndarray) -> dict:
        per_lead = [crps_quantiles(obs[:, a], q[:, a, :], quantiles) for a in range(horizon)]
        med = quantiles.index(0.5)
        dev = calibration_deviation(obs.ravel(), q.reshape(-1, len(quantiles)), quantiles)
        return {
            "mae_m3h": mae(obs.ravel(), q[:, :, med].ravel()),
            "crps_m3h": crps_quantiles(obs.ravel(), q.reshape(-1, len(quantiles)), quantiles),
            "crps_per_lead_m3h": per_lead,
            "worst_calibration_points": float(100 * np.abs(dev).max()),
        }

    out = {"info": info, "ours": {**ours_fit, **score(q_ours)}, "peer": None, "peer_note": ""}
    if not PEER_PY.is_file():
        out["peer_note"] = "peer venv absent (.venv-peer; `make bench` builds it): skforecast side not run"
        return out
    folder = work / "peer"
    folder.mkdir(parents=True, exist_ok=True)
    t_ns = s.index.as_unit("ns").asi8[day:]
    cal = ft.calendar_of(t_ns)
    frame = pd.DataFrame({"time_ns": t_ns, "inflow_m3h": w[day:], **cal, "day_lag": w[:-day]})
    frame.to_parquet(folder / "series.parquet", index=False)
    spec = {
        "step_s": step_s,
        "lags": n_lags,
        "steps": horizon,
        "quantiles": quantiles,
        "exog": exog_names,
        "lgbm_params": lgbm_sklearn_params(params),
        "fit_rows": fit_rows,
        "issues": issues.tolist(),
        "configs": PEER_CONFIGS,
    }
    (folder / "spec.json").write_text(json.dumps(spec, indent=1))
    for old in folder.glob("peer_*"):
        old.unlink()
    proc = subprocess.run(
        [str(PEER_PY), str(PEER_SCRIPT), str(folder)], capture_output=True, text=True, timeout=1800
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
        out["peer"].append({**config, **score(q_peer)})
    out["peer_versions"] = res["versions"]
    return out


def peer_markdown(cmp: dict) -> str:
    """The comparison table, ratios ours/peer from the same run."""
    info, o, p = cmp["info"], cmp["ours"], cmp["info"]["params"]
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
    args = ap.parse_args()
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
