"""Full-size forecast benchmark: a year of 2-min virtual intake, H = 20, 7 quantiles.

Runs the stage as the CLI does (``fit_suite`` then ``evaluate_suite`` on a stand-in ingest
folder), then measures

* GBT fit time for 20 leads x 7 quantiles (target: < 10 min on the 2-core machine);
* ``predict_one`` latency, all quantiles for all leads at one issue time (target: < 5 ms);
* the issue's acceptance checks on held-out data (CRPS ranking, MAE vs persistence,
  calibration within ±3 points, ablation);
* the same command on a 15-min series (step from the data);
* when ``skforecast`` is importable, its ForecasterDirect + LGBMRegressor(objective=
  "quantile") on the same features and leads; otherwise "peer not installed".

Writes ``benchmarks/results/forecast.md``. Usage::

    .venv/bin/python benchmarks/bench_forecast.py [--days 365] [--trials 4] [--work /tmp/wetwell-bench-forecast]
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import platform
import time
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import pandas as pd
from common import cpu_model  # noqa: E402

from wetwell.config import load_station
from wetwell.forecast import features as ft
from wetwell.forecast.forecaster import load_forecaster
from wetwell.forecast.io import virtual_inflow, write_virtual_ingest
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


def one_lead_cpu(data: Path, suite: dict) -> dict[str, float]:
    """Wall and CPU time of fitting one lead (all quantiles) of the GBT, single thread."""
    from wetwell.forecast import io
    from wetwell.forecast.episodes import out_of_sample_rows, training_rows
    from wetwell.forecast.forecaster import Forecaster

    series, _ = io.load_grid_inflow(data)
    s, step_s = ft.uniform_series(series)
    test, _ = out_of_sample_rows(pd.DatetimeIndex(s.index), io.load_episodes(data))
    train = training_rows(test, int(suite["horizon"]), ft.history_steps(step_s, 16))
    f = Forecaster(
        "gbt",
        horizon=int(suite["horizon"]),
        quantiles=suite["quantiles"],
        n_lags=int(suite["n_lags"]),
        params=suite["gbt_params"],
        only_leads=[int(suite["horizon"])],
    )
    t, c = time.perf_counter(), time.process_time()
    f.fit(s, train)
    return {"wall_s": time.perf_counter() - t, "cpu_s": time.process_time() - c}


def peer(series: pd.Series, n_lags: int, horizon: int, quantiles: list[float], n_issue: int = 200) -> str:
    """skforecast ForecasterDirect + LGBMRegressor(objective="quantile") on the same inputs.

    One ForecasterDirect per quantile, lags 1…L, exog = calendar of the target time and the
    value 24 h before it (cot/god are functions of the lags and are not passed). Both sides
    fit on the first 70 % of the series (gaps forward-filled for skforecast, which needs a
    complete series) and forecast ``n_issue`` issue times from the rest.
    """
    if importlib.util.find_spec("skforecast") is None:
        return "peer not installed (skforecast is not importable here; `make bench` installs it)"
    try:
        from lightgbm import LGBMRegressor

        try:
            from skforecast.direct import ForecasterDirect
        except ImportError:  # skforecast < 0.14
            from skforecast.ForecasterAutoregDirect import ForecasterAutoregDirect as ForecasterDirect

        from wetwell.forecast.forecaster import Forecaster
        from wetwell.forecast.metrics import crps_quantiles, mae

        s, step_s = ft.uniform_series(series)
        y = s.ffill().bfill()
        y.index = pd.RangeIndex(len(y))  # skforecast works on positions here
        day = ft.steps_per_day(step_s)
        t_ns = s.index.as_unit("ns").asi8
        exog = pd.DataFrame(ft.calendar_of(t_ns), index=y.index)
        exog["day_lag"] = y.shift(day).bfill()
        cut = int(0.7 * len(y))
        f_ours = Forecaster("gbt", horizon=horizon, quantiles=quantiles, n_lags=n_lags)
        rows = np.zeros(len(s), dtype=bool)
        rows[:cut] = True
        t = time.perf_counter()
        f_ours.fit(s, rows)
        ours_fit = time.perf_counter() - t
        peers, t = [], time.perf_counter()
        for tau in quantiles:
            reg = LGBMRegressor(
                objective="quantile",
                alpha=tau,
                n_estimators=120,
                learning_rate=0.12,
                num_leaves=15,
                min_child_samples=500,
                n_jobs=1,
                verbose=-1,
            )
            fd = ForecasterDirect(regressor=reg, steps=horizon, lags=n_lags)
            fd.fit(y=y.iloc[:cut], exog=exog.iloc[:cut])
            peers.append(fd)
        peer_fit = time.perf_counter() - t
        rng = np.random.default_rng(0)
        issues = np.sort(rng.integers(cut + day, len(y) - horizon - 1, size=n_issue))
        w = s.to_numpy()
        qs_p, qs_o, obs, lat_p, lat_o = [], [], [], [], []
        for i in issues:
            last = y.iloc[i - max(n_lags, day) + 1 : i + 1]
            ex = exog.iloc[i + 1 : i + 1 + horizon]
            t = time.perf_counter()
            qp = np.column_stack(
                [np.asarray(fd.predict(steps=horizon, last_window=last, exog=ex)) for fd in peers]
            )
            lat_p.append(time.perf_counter() - t)
            t = time.perf_counter()
            qo = f_ours.predict_one(w[i - f_ours.history_steps + 1 : i + 1], s.index[i]).T
            lat_o.append(time.perf_counter() - t)
            qs_p.append(np.sort(qp, axis=1))
            qs_o.append(qo)
            obs.append(w[i + 1 : i + 1 + horizon])
        yv = np.concatenate(obs)
        ok = np.isfinite(yv)
        med = quantiles.index(0.5)
        res = {}
        for name, q in (("skforecast", np.concatenate(qs_p)), ("wetwell", np.concatenate(qs_o))):
            res[name] = (mae(yv[ok], q[ok, med]), crps_quantiles(yv[ok], q[ok], quantiles))
        return "\n".join(
            [
                "| | fit (s) | single predict (ms, median) | MAE | CRPS |",
                "|---|---|---|---|---|",
                f"| skforecast ForecasterDirect x {len(quantiles)} | {peer_fit:.0f} | {1e3 * np.median(lat_p):.1f} | "
                f"{res['skforecast'][0]:.1f} | {res['skforecast'][1]:.1f} |",
                f"| wetwell gbt | {ours_fit:.0f} | {1e3 * np.median(lat_o):.2f} | {res['wetwell'][0]:.1f} | {res['wetwell'][1]:.1f} |",
                f"(first 70 % of the series to fit, {n_issue} issue times from the rest, {horizon} leads)",
            ]
        )
    except Exception as err:  # report, do not hide, a peer API mismatch
        return f"skforecast importable but the comparison failed: {err!r}"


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
    label: str, work: Path, series: pd.Series, trials: int, horizon: int, resume: bool = False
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


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--days", type=float, default=365.0)
    ap.add_argument("--days-15min", type=float, default=180.0)
    ap.add_argument("--trials", type=int, default=4)
    ap.add_argument("--work", type=Path, default=Path("/tmp/wetwell-bench-forecast"))
    ap.add_argument(
        "--resume", action="store_true", help="reuse models saved by a stopped run (skips episodes)"
    )
    args = ap.parse_args()
    info = machine()
    model = load_station(ROOT / "stations" / "default.yaml").virtual.intake

    s2 = virtual_inflow(model, "2023-01-01", args.days, 120.0, np.random.default_rng(2024))
    main_case = run_case("2min", args.work / "2min", s2, args.trials, 20, resume=args.resume)
    lat = latency(main_case["models"], s2)
    lead_cost = one_lead_cpu(main_case["data"], main_case["suite"])
    s15 = virtual_inflow(model, "2023-01-01", args.days_15min, 900.0, np.random.default_rng(7))
    case15 = run_case("15min", args.work / "15min", s15, 0, 8)

    r, suite = main_case["result"], main_case["suite"]
    g = r["models"]["gbt"]
    lines = [
        "# Forecast benchmark (issue 4)",
        "",
        "Produced by `benchmarks/bench_forecast.py` "
        f"(`--days {args.days:g} --trials {args.trials}`). Virtual-station intake (default station, "
        "1.5 % white meter noise), stand-in ingest folder with 2-day episodes, a seeded random 20 % "
        "of them test (the out-of-sample period); in-sample = the rest, purged.",
        "",
        "## Machine",
        "",
        *[f"- {k}: {v}" for k, v in info.items()],
        "- note: the machine was shared with other jobs while this ran; times are upper bounds.",
        "",
        "## Speed",
        "",
        "| what | measured | target |",
        "|---|---|---|",
        f"| GBT fit, {len(g['mae_m3h'])} leads x {len(suite['quantiles'])} quantiles, "
        f"{suite['in_sample_rows']} in-sample rows | {suite['fit_seconds']['gbt']:.0f} s wall, "
        f"{suite['fit_cpu_seconds']['gbt']:.0f} s CPU (1 thread) | < 600 s |",
        f"| lag choice (LQR median, 1…16 lags) | {suite['seconds'].get('lags', 0):.0f} s | – |",
        f"| Optuna tuning ({args.trials} trials x 3 folds, leads 1 and H, 3 quantiles, <= 40k rows) | "
        f"{suite['seconds'].get('tuning', 0):.0f} s | – |",
        f"| episode forecasts (test + 3 out-of-fold GBT fits, q25/q50/q75) | {suite['seconds'].get('episodes', 0):.0f} s | – |",
        f"| GBT fit of one lead (7 quantiles), x {len(g['mae_m3h'])} | {lead_cost['wall_s']:.1f} s wall, "
        f"{lead_cost['cpu_s']:.1f} s CPU -> {len(g['mae_m3h']) * lead_cost['cpu_s']:.0f} s CPU for all leads | < 600 s |",
        f"| LQR fit (20k rows per lead) | {suite['fit_seconds']['lqr']:.0f} s | – |",
        f"| whole `fit` (lags, tuning, 4 models, episode forecasts) | {main_case['fit_s']:.0f} s | – |",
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
        "## Peer: skforecast",
        "",
        peer(s2, int(suite["n_lags"]), 20, [float(q) for q in suite["quantiles"]]),
        "",
    ]
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text("\n".join(lines))
    print(f"wrote {RESULTS}")


if __name__ == "__main__":
    main()
