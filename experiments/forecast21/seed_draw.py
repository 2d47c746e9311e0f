"""Issue 21, the hourly study's last gap: how much of it is the draw of one LightGBM seed?

Reads the hourly study's series and split as ``benchmarks/bench_forecast.py --study`` builds
them ("other town, 1 h", 3 years, 8 gaps of 3 h), and the skforecast side's saved quantiles
from that run's work folder. Fits our flat GBT (no base, no calibration: the peer's own set-up,
same features, rows and hyper-parameters) at the chosen leads, once per LightGBM seed, and
prints each fit's CRPS over the peer's on every scored issue row of the last 30 %; then, per
lead, each seed's CRPS over the mean of the seeds on the calibration window (the latest 20 %
of the fit rows, fitted on the rest) and on the scored rows, to see whether a seed that wins
on the test rows also wins where a fit could have chosen it. Writes JSON to ``--out``.

    python benchmarks/bench_forecast.py --study --every-row --study-days-1h 1095 \\
        --study-only "other town, 1 h" --study-kinds auto --track-rates 0.02 --work W --study-out …
    python experiments/forecast21/seed_draw.py --work W --leads 3 10 18 --seeds 0 1 2 3 4 5 \\
        --out experiments/forecast21/results/seed_draw.json
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "benchmarks"))

import bench_forecast as bf  # noqa: E402

from wetwell.config import load_station  # noqa: E402
from wetwell.forecast import features as ft  # noqa: E402
from wetwell.forecast.forecaster import Forecaster  # noqa: E402
from wetwell.forecast.io import virtual_intake_and_rain  # noqa: E402
from wetwell.forecast.metrics import crps_quantiles, rearrange  # noqa: E402
from wetwell.forecast.models import GBT_DEFAULTS, GradientBoosted  # noqa: E402

QUANTILES = [0.05, 0.1, 0.25, 0.5, 0.75, 0.9, 0.95]
CASE = 2  # STUDY_CASES index of "other town, 1 h" (its seeds: 100 + 2, 200 + 2)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--work", type=Path, required=True, help="the study's --work folder (its study2/peer)")
    ap.add_argument("--days", type=float, default=1095.0)
    ap.add_argument("--leads", type=int, nargs="+", default=[3, 10, 18])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4, 5])
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args()

    case = bf.STUDY_CASES[CASE]
    intake = load_station(ROOT / "stations" / "default.yaml").virtual.intake.model_copy(update=case["intake"])
    s, _ = virtual_intake_and_rain(
        intake,
        "2023-01-01",
        args.days,
        case["step_s"],
        np.random.default_rng(100 + CASE),
        gauge=None,
        timezone=case["tz"],
    )
    s, step_s = ft.uniform_series(bf.with_gaps(s, 8, 3.0, np.random.default_rng(200 + CASE)))
    w, t0 = s.to_numpy(dtype=float), int(s.index[0].value)
    day, horizon, n_lags = ft.steps_per_day(step_s), case["horizon"], 4
    fit_rows = int(0.7 * (len(w) - day))
    feats = (*ft.CALENDAR, *ft.lag_names(n_lags), "day_lag")
    params = {**GBT_DEFAULTS, "min_data_in_leaf": int(min(500, max(20, fit_rows // 100)))}
    f = Forecaster(
        "gbt",
        horizon=horizon,
        quantiles=QUANTILES,
        n_lags=n_lags,
        features=feats,
        params=params,
        timezone=case["tz"],
    )
    f.step_s = step_s
    fit_idx = np.arange(day + n_lags - 1, day + fit_rows)
    cand = np.arange(fit_rows, len(w) - day - horizon) + day
    ok = np.array([np.isfinite(w[i - max(n_lags, day) + 1 : i + horizon + 1]).all() for i in cand])
    scored = cand[ok]
    peer_file = args.work / f"study{CASE}" / "peer" / "peer_quantiles_0.parquet"
    got = pd.read_parquet(peer_file).sort_values(["issue", "lead"])
    if not np.array_equal(got["issue"].unique() + day, scored):
        raise SystemExit(
            f"{peer_file}: its issue rows are not this split's; rerun the study with --days {args.days:g}"
        )
    cols = [f"q{q:g}" for q in QUANTILES]
    q_peer = rearrange(got[cols].to_numpy().reshape(len(scored), horizon, len(QUANTILES)))
    n_cal = int(round(0.2 * fit_idx.size))
    cut = fit_idx[fit_idx.size - n_cal]
    window_fit, window = fit_idx[fit_idx < cut - horizon], fit_idx[fit_idx >= cut]

    def crps_of(k: int, seed: int, rows_fit: np.ndarray, rows_score: np.ndarray) -> float:
        x, y = f.design(w, t0, rows_fit, k), ft.targets(w, rows_fit, k)
        m = np.isfinite(x).all(axis=1) & np.isfinite(y)
        xs, ys = f.design(w, t0, rows_score, k), ft.targets(w, rows_score, k)
        ms = np.isfinite(xs).all(axis=1) & np.isfinite(ys)
        g = GradientBoosted(QUANTILES, params, seed=seed, linear_base=False)
        g.fit(x[m], y[m])
        return crps_quantiles(ys[ms], g.predict(xs[ms]), QUANTILES)

    out: dict = {"command": " ".join(sys.argv[1:]), "seeds": args.seeds, "leads": {}}
    for k in args.leads:
        peer_crps = crps_quantiles(ft.targets(w, scored, k), q_peer[:, k - 1, :], QUANTILES)
        test = np.array([crps_of(k, sd, fit_idx, scored) for sd in args.seeds])
        win = np.array([crps_of(k, sd, window_fit, window) for sd in args.seeds])
        out["leads"][str(k)] = {
            "peer_crps_m3h": peer_crps,
            "over_peer": (test / peer_crps).round(4).tolist(),
            "test_over_seed_mean": (test / test.mean()).round(4).tolist(),
            "window_over_seed_mean": (win / win.mean()).round(4).tolist(),
        }
        print(
            f"lead {k}: over the peer "
            + " ".join(f"{v:.3f}" for v in test / peer_crps)
            + " | window "
            + " ".join(f"{v:.3f}" for v in win / win.mean()),
            flush=True,
        )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(out, indent=1))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
