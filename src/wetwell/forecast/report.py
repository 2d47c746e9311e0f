"""Out-of-sample scores of fitted forecasters, the ablation, and the report files.

``evaluate`` scores each forecaster per lead on the out-of-sample rows (a row counts
when the forecast and its target are known and the target also lies out of sample):
MAE of the median, CRPS (quantile-score approximation, see :mod:`.metrics`),
calibration deviation per nominal proportion and sharpness per central coverage.
``write_report`` writes ``forecast.json`` (the contract shape), CSV tables and PNG figures.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import pandas as pd

from wetwell.forecast import features as ft
from wetwell.forecast import metrics as mt
from wetwell.forecast.forecaster import Forecaster
from wetwell.forecast.tuning import score_rows

BoolArray = npt.NDArray[np.bool_]


def score_forecaster(f: Forecaster, series: pd.Series, test: BoolArray) -> dict[str, Any]:
    """Per-lead MAE and CRPS, calibration and sharpness (averaged over leads) [m³/h]."""
    q, y, ok = score_rows(f, series, test)
    taus = f.quantiles
    med = taus.index(0.5) if 0.5 in taus else int(np.argmin(np.abs(np.asarray(taus) - 0.5)))
    rows, cal, sharp = [], [], []
    for a, k in enumerate(f.leads):
        m = ok[:, a]
        ya, qa = y[m, a], q[m, a, :]
        rows.append(
            {
                "lead": k,
                "n_scored": int(m.sum()),
                "n_excluded": int((~m).sum()),
                "mae_m3h": mt.mae(ya, qa[:, med]),
                "crps_m3h": None if f.point_only else mt.crps_quantiles(ya, qa, taus),
            }
        )
        if not f.point_only:
            cal.append(mt.calibration_deviation(ya, qa, taus))
            sharp.append(mt.sharpness(qa, taus))
    out: dict[str, Any] = {"per_lead": rows}
    if f.point_only:
        out["calibration_dev"] = None
        out["sharpness_m3h"] = None
    else:
        dev = np.mean(cal, axis=0)
        out["calibration_dev"] = {f"{t:.2f}": float(d) for t, d in zip(taus, dev, strict=True)}
        out["sharpness_m3h"] = {f"{c:.2f}": float(np.mean([s[c] for s in sharp])) for c in sharp[0]}
    return out


def ablation(
    series: pd.Series,
    train: BoolArray,
    test: BoolArray,
    n_lags: int,
    quantiles: tuple[float, ...],
    max_rows: int | None,
) -> pd.DataFrame:
    """Lead-1 LQR with the feature sets M1–M10, beside the paper's numbers [m³/h]."""
    rows = []
    for name, feats in ft.ablation_sets(n_lags).items():
        f = Forecaster(
            "lqr", horizon=1, quantiles=quantiles, n_lags=n_lags, features=feats, max_rows=max_rows
        )
        f.fit(series, train)
        s = score_forecaster(f, series, test)["per_lead"][0]
        paper = ft.PAPER_ABLATION_M3H[name]
        rows.append(
            {
                "model": name,
                "features": " ".join(feats)
                if len(feats) <= 4
                else f"{' '.join(x for x in feats if not x.startswith('lag'))} lag1-{n_lags}",
                "mae_m3h": s["mae_m3h"],
                "crps_m3h": s["crps_m3h"],
                "paper_mae_m3h": paper[0],
                "paper_crps_m3h": paper[1],
            }
        )
    return pd.DataFrame(rows)


def forecast_json(leads: list[int], scores: Mapping[str, dict[str, Any]]) -> dict[str, Any]:
    """The contract shape of ``forecast.json``."""
    models = {}
    for name, s in scores.items():
        crps = [r["crps_m3h"] for r in s["per_lead"]]
        models[name] = {
            "mae_m3h": [r["mae_m3h"] for r in s["per_lead"]],
            "crps_m3h": None if all(c is None for c in crps) else crps,
            "calibration_dev": s["calibration_dev"],
        }
    return {"leads": leads, "models": models}


def tables(scores: Mapping[str, dict[str, Any]]) -> dict[str, pd.DataFrame]:
    """Long CSV tables: per-lead scores, calibration, sharpness."""
    per_lead = pd.concat(
        [pd.DataFrame(s["per_lead"]).assign(model=name) for name, s in scores.items()], ignore_index=True
    )
    cal = [
        {"model": name, "nominal": float(t), "deviation": d, "empirical": float(t) + d}
        for name, s in scores.items()
        if s["calibration_dev"]
        for t, d in s["calibration_dev"].items()
    ]
    sharp = [
        {"model": name, "coverage": float(c), "mean_width_m3h": w}
        for name, s in scores.items()
        if s["sharpness_m3h"]
        for c, w in s["sharpness_m3h"].items()
    ]
    return {
        "scores_per_lead": per_lead[["model", "lead", "mae_m3h", "crps_m3h", "n_scored", "n_excluded"]],
        "calibration": pd.DataFrame(cal),
        "sharpness": pd.DataFrame(sharp),
    }


def write_report(
    out_dir: str | Path,
    leads: list[int],
    scores: Mapping[str, dict[str, Any]],
    extra_tables: Mapping[str, pd.DataFrame],
    meta: dict[str, Any],
) -> Path:
    """Write ``forecast.json``, ``forecast_meta.json`` and one CSV per table; returns the folder."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    (out / "forecast.json").write_text(json.dumps(forecast_json(leads, scores), indent=1))
    (out / "forecast_meta.json").write_text(json.dumps(meta, indent=1, default=str))
    for name, frame in {**tables(scores), **extra_tables}.items():
        frame.to_csv(out / f"{name}.csv", index=False)
    return out
