"""`wetwell forecast fit` and `evaluate` end to end on a 15-min ingest folder (step from the data)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
from typer.testing import CliRunner

from wetwell.cli import app
from wetwell.forecast import io
from wetwell.forecast.forecaster import load_forecaster

from .conftest import intake

H = 4


def test_fit_and_evaluate_on_15_min_data(tmp_path: Path) -> None:
    data, model, report = tmp_path / "data", tmp_path / "model", tmp_path / "report"
    series = intake(36, step_s=900.0, seed=5)
    eps = io.write_virtual_ingest(data, series, episode_days=2.0, gaps=2, seed=2)
    runner = CliRunner()
    res = runner.invoke(
        app,
        [
            "forecast",
            "fit",
            "--data",
            str(data),
            "--out",
            str(model),
            "--horizon",
            str(H),
            "--trials",
            "1",
            "--episode-folds",
            "2",
            "--lags",
            "4",
            "--quantiles",
            "0.05,0.1,0.25,0.5,0.75,0.9,0.95",
        ],
    )
    assert res.exit_code == 0, res.output
    man = json.loads((model / "gbt" / "forecaster.json").read_text())
    assert man["step_s"] == 900.0 and man["history_steps"] == 96  # 24 h = 86400 / 900 steps
    assert man["tuning"]["trials"] == 1 and set(man["params"]) >= {"learning_rate", "num_leaves"}
    assert (model / "gbt" / "k01_q0.50.txt").is_file()

    fc = pd.read_parquet(data / "forecasts.parquet")
    assert len(fc) == len(eps)
    assert list(fc.columns[:2]) == ["episode_id", "step"] and f"fc_q75_k{H}" in fc.columns
    assert not fc.isna().any().any()

    res = runner.invoke(
        app,
        [
            "forecast",
            "evaluate",
            "--data",
            str(data),
            "--model",
            str(model),
            "--out",
            str(report),
            "--max-lags",
            "5",
        ],
    )
    assert res.exit_code == 0, res.output
    out = json.loads((report / "forecast.json").read_text())
    assert set(out) == {"leads", "models", "choice"} and out["leads"] == list(range(1, H + 1))
    assert set(out["models"]) == {"gbt", "lqr", "cond_by_hour", "persistence", "auto"}
    weights = out["choice"]["weight_gbt_per_lead"]
    assert len(weights) == H and set(weights) <= {0.0, 0.5, 1.0}
    starts = out["choice"]["gbt_start_per_lead"]
    assert [s is None for s in starts] == [w == 0.0 for w in weights] and set(starts) <= {
        "linear",
        "flat",
        None,
    }
    for name, m in out["models"].items():
        assert len(m["mae_m3h"]) == H
        if name == "persistence":
            assert set(m) == {"mae_m3h", "crps_m3h", "calibration_dev"}
            assert m["crps_m3h"] is None and m["calibration_dev"] is None
        else:
            assert {"mae_m3h", "crps_m3h", "calibration_dev", "worst_calibration_points_per_lead"} <= set(m)
            assert len(m["crps_m3h"]) == H and len(m["worst_calibration_points_per_lead"]) == H
            assert list(m["calibration_dev"]) == ["0.05", "0.10", "0.25", "0.50", "0.75", "0.90", "0.95"]
            # the worst deviation of a lead bounds the mean deviation over leads at no quantile
            assert (
                max(abs(v) for v in m["calibration_dev"].values())
                <= max(m["worst_calibration_points_per_lead"]) / 100 + 1e-9
            )
    for name in ("scores_per_lead", "calibration", "sharpness", "ablation", "lag_curve"):
        assert (report / f"{name}.csv").stat().st_size > 0
    for name in ("skill", "lags", "fan_chart"):
        assert (report / f"{name}.png").read_bytes()[:4] == b"\x89PNG"

    # The saved model serves the control loop on its own.
    f = load_forecaster(model)
    w = series.to_numpy()
    q = f.predict_one(w[-f.history_steps :], series.index[-1])
    assert q.shape == (7, H) and (np.diff(q, axis=0) >= 0).all()


def test_missing_folder_is_a_clear_error(tmp_path: Path) -> None:
    res = CliRunner().invoke(app, ["forecast", "fit", "--data", str(tmp_path), "--out", str(tmp_path / "m")])
    assert res.exit_code == 2
    text = " ".join(res.output.split())
    assert "grid.parquet" in text and "not found" in text and "ingest" in text
