"""Out-of-sample scores of fitted forecasters, the ablation, and the report files.

``evaluate`` scores each forecaster per lead on the out-of-sample rows (a row counts
when the forecast and its target are known and the target also lies out of sample):
MAE of the median, CRPS (quantile-score approximation, see :mod:`.metrics`),
calibration deviation per nominal proportion (over all leads, per lead, and per
meteorological season of the issue time in the station's time zone) and sharpness per
central coverage.
``write_report`` writes ``forecast.json`` (the contract shape), CSV tables and PNG figures.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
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


SEASONS = {12: "DJF", 1: "DJF", 2: "DJF", 3: "MAM", 4: "MAM", 5: "MAM", 6: "JJA", 7: "JJA", 8: "JJA"}
# Seasons with fewer scored (row, lead) pairs than this are left out of the season table.
MIN_SEASON_PAIRS = 500


def season_of(t_ns: npt.NDArray[np.int64], timezone: str) -> npt.NDArray[np.str_]:
    """Meteorological season (DJF, MAM, JJA, SON) of epoch-ns times on the station's clock."""
    month = ft.calendar_of(t_ns, timezone)["month"].astype(int)
    return np.array([SEASONS.get(int(m), "SON") for m in month])


def score_forecaster(
    f: Forecaster, series: pd.Series, test: BoolArray, exog: pd.DataFrame | None = None
) -> dict[str, Any]:
    """Per-lead MAE, CRPS and calibration, per-season calibration, sharpness [m³/h]."""
    q, y, ok = score_rows(f, series, test, exog)
    taus = f.quantiles
    med = taus.index(0.5) if 0.5 in taus else int(np.argmin(np.abs(np.asarray(taus) - 0.5)))
    rows, cal, sharp = [], [], []
    for a, k in enumerate(f.leads):
        m = ok[:, a]
        ya, qa = y[m, a], q[m, a, :]
        row: dict[str, Any] = {
            "lead": k,
            "n_scored": int(m.sum()),
            "n_excluded": int((~m).sum()),
            "mae_m3h": mt.mae(ya, qa[:, med]),
            "crps_m3h": None if f.point_only else mt.crps_quantiles(ya, qa, taus),
        }
        if not f.point_only:
            dev = mt.calibration_deviation(ya, qa, taus)
            row["worst_calibration_points"] = float(100 * np.abs(dev).max())
            row["calibration_dev"] = [round(float(d), 5) for d in dev]
            cal.append(dev)
            sharp.append(mt.sharpness(qa, taus))
        rows.append(row)
    out: dict[str, Any] = {"per_lead": rows}
    if f.point_only:
        out["calibration_dev"] = None
        out["sharpness_m3h"] = None
        out["calibration_by_season"] = None
        return out
    dev = np.mean(cal, axis=0)
    out["calibration_dev"] = {f"{t:.2f}": float(d) for t, d in zip(taus, dev, strict=True)}
    out["sharpness_m3h"] = {f"{c:.2f}": float(np.mean([s[c] for s in sharp])) for c in sharp[0]}
    s_uniform, _ = ft.uniform_series(series)
    issue_ns = pd.DatetimeIndex(s_uniform.index).as_unit("ns").asi8[np.flatnonzero(test)]
    out["calibration_by_season"] = calibration_by_season(y, q, ok, season_of(issue_ns, f.timezone), taus)
    return out


def calibration_by_season(
    y: npt.NDArray[np.float64],
    q: npt.NDArray[np.float64],
    ok: BoolArray,
    season: npt.NDArray[np.str_],
    taus: Sequence[float],
) -> dict[str, dict[str, Any]]:
    """Worst calibration per lead [points] in each season with enough scored pairs.

    ``y``, ``ok`` are ``(n, H)`` (observations, scored or not), ``q`` is ``(n, H, n_q)``,
    ``season`` labels each issue row (``season_of``). A season enters only if every lead
    has at least ``MIN_SEASON_PAIRS / H`` scored rows in it (a share measured on fewer
    pairs is too coarse to judge a few points).
    """
    horizon = y.shape[1]
    by_season: dict[str, dict[str, Any]] = {}
    for name in ("DJF", "MAM", "JJA", "SON"):
        at = season == name
        worst = []
        for a in range(horizon):
            m = ok[:, a] & at
            if m.sum() * horizon < MIN_SEASON_PAIRS:
                break
            worst.append(float(100 * np.abs(mt.calibration_deviation(y[m, a], q[m, a, :], taus)).max()))
        if len(worst) == horizon:
            by_season[name] = {"issue_rows": int(at.sum()), "worst_calibration_points_per_lead": worst}
    return by_season


def rain_ablation(
    series: pd.Series,
    train: BoolArray,
    test: BoolArray,
    exog: pd.DataFrame,
    gbt: Forecaster,
    calibration_frac: float,
) -> pd.DataFrame:
    """The GBT without rain, with past rain, and with past rain and the rain forecast, per lead.

    Same hyper-parameters, lags, rows and calibration as ``gbt``; columns ``variant``,
    ``lead``, ``crps_m3h``, ``gain_pct`` (CRPS gain against the variant without rain [%]).
    """
    base = ft.all_features(gbt.n_lags)
    rain = [n for n in gbt.features if n.startswith("rain_") and n != ft.RAIN_FORECAST]
    variants = {"no rain": base, "past rain": (*base, *rain)}
    if ft.EXOG_RAIN_FORECAST in exog.columns:
        variants["past rain + rain forecast"] = (*base, *rain, ft.RAIN_FORECAST)
    rows = []
    ref: list[float] = []
    for label, feats in variants.items():
        f = Forecaster(
            "gbt",
            horizon=gbt.horizon,
            quantiles=gbt.quantiles,
            n_lags=gbt.n_lags,
            features=feats,
            params=gbt.params,
            n_jobs=gbt.n_jobs,
            max_rows=gbt.max_rows,
            timezone=gbt.timezone,
            calibration_frac=calibration_frac,
        ).fit(series, train, exog=exog)
        per = [r["crps_m3h"] for r in score_forecaster(f, series, test, exog)["per_lead"]]
        ref = ref or per
        rows += [
            {"variant": label, "lead": k, "crps_m3h": c, "gain_pct": 100 * (1 - c / r)}
            for k, c, r in zip(f.leads, per, ref, strict=True)
        ]
    return pd.DataFrame(rows)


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


def forecast_json(
    leads: list[int],
    scores: Mapping[str, dict[str, Any]],
    calibration: Mapping[str, dict[str, Any]] | None = None,
) -> dict[str, Any]:
    """The contract shape of ``forecast.json``: per model ``mae_m3h``, ``crps_m3h``,
    ``calibration_dev`` (all leads), and, for quantile models, the worst calibration per
    lead and per season [points]; ``choice`` holds auto's GBT weight and start per lead."""
    models = {}
    for name, s in scores.items():
        crps = [r["crps_m3h"] for r in s["per_lead"]]
        models[name] = {
            "mae_m3h": [r["mae_m3h"] for r in s["per_lead"]],
            "crps_m3h": None if all(c is None for c in crps) else crps,
            "calibration_dev": s["calibration_dev"],
        }
        if s["calibration_dev"] is not None:
            models[name]["worst_calibration_points_per_lead"] = [
                r["worst_calibration_points"] for r in s["per_lead"]
            ]
            models[name]["calibration_by_season"] = s["calibration_by_season"]
    out: dict[str, Any] = {"leads": leads, "models": models}
    auto = (calibration or {}).get("auto")
    if auto:
        out["choice"] = {
            "model": "auto",
            "weight_gbt_per_lead": [e.get("weight_gbt") for e in auto["per_lead"]],
            "gbt_start_per_lead": [e.get("gbt_start") for e in auto["per_lead"]],
            "rule": "per lead, the weight of the GBT in w*GBT + (1-w)*LQR (1 = GBT, 0 = LQR) and the GBT's "
            "start (linear: from the least-squares base; flat: from LightGBM's own) with the lowest CRPS on "
            "the calibration window after the conformal shift; with a rain forecast among the features, also "
            "whether the GBT reads it; the chosen members then refitted on every row",
            "window": auto.get("window"),
        }
        if any("rain_fc" in e for e in auto["per_lead"]):
            # True: the kept GBT reads the rain forecast; False: not; None: the LQR alone (it does)
            out["choice"]["rain_fc_per_lead"] = [e.get("rain_fc") for e in auto["per_lead"]]
    return out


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
    calibration: Mapping[str, dict[str, Any]] | None = None,
) -> Path:
    """Write ``forecast.json``, ``forecast_meta.json`` and one CSV per table; returns the folder."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    (out / "forecast.json").write_text(json.dumps(forecast_json(leads, scores, calibration), indent=1))
    (out / "forecast_meta.json").write_text(json.dumps(meta, indent=1, default=str))
    for name, frame in {**tables(scores), **extra_tables}.items():
        frame.to_csv(out / f"{name}.csv", index=False)
    return out
