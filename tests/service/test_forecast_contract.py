"""The forecaster → policy contract and the history that fills the window, without a server."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from wetwell.config import Station
from wetwell.control.ppo.policy import (
    ForecastSpec,
    PolicyMeta,
    forecast_spec_from_obs_names,
    load_policy,
    save_policy,
)
from wetwell.errors import ConfigError, ModelError
from wetwell.service.forecasting import RollingForecast, forecast_selection
from wetwell.service.history import History, fill_window, join

STEP_S = 120.0


def _names(quantiles: tuple[int, ...], horizon: int) -> list[str]:
    base = ["level_m", "online1", "inflow_m3h", "setpoint1"]
    return base + [f"fc_q{q}_k{k}" for q in quantiles for k in range(1, horizon + 1)]


class SevenQuantiles:
    """A forecaster that describes itself like ``forecast fit``'s and issues row i + lead/100."""

    quantiles = (0.05, 0.1, 0.25, 0.5, 0.75, 0.9, 0.95)
    history_steps = 3

    def __init__(self, horizon: int = 20, step_s: float = STEP_S) -> None:
        self.leads = list(range(1, horizon + 1))
        self.step_s = step_s

    def predict_one(self, history_m3h: np.ndarray, issue_time: pd.Timestamp) -> np.ndarray:
        rows = np.arange(len(self.quantiles), dtype=float)[:, None]
        return rows + np.asarray(self.leads, dtype=float)[None, :] / 100.0


def test_old_artifacts_get_the_contract_from_their_obs_names() -> None:
    spec = forecast_spec_from_obs_names(_names((25, 50, 75), 20), STEP_S)
    assert spec == ForecastSpec("quantiles", (0.25, 0.5, 0.75), 20, STEP_S)
    assert forecast_spec_from_obs_names(_names((), 0), STEP_S) is None
    perfect = forecast_spec_from_obs_names(["level_m"] + [f"fc_true_k{k}" for k in range(1, 6)], STEP_S)
    assert perfect == ForecastSpec("perfect", (), 5, STEP_S)
    with pytest.raises(ModelError, match="leads 1…H"):
        forecast_spec_from_obs_names(["fc_q25_k1", "fc_q25_k2", "fc_q50_k1"], STEP_S)


def test_rows_are_selected_and_bridges_and_refusals_name_both_sides() -> None:
    spec = ForecastSpec("quantiles", (0.25, 0.5, 0.75), 10, STEP_S)
    sel = forecast_selection(spec, SevenQuantiles(horizon=20))  # more quantiles, longer horizon
    assert sel.rows == (2, 3, 4) and sel.leads == tuple(range(10))
    rolling = RollingForecast(SevenQuantiles(horizon=20), sel)
    rolling.prefill([100.0, 110.0, 120.0])
    out = rolling.forecast(pd.Timestamp("2024-01-01", tz="UTC"))
    assert out is not None and out.shape == (3, 10)
    np.testing.assert_allclose(out[:, 0], [2.01, 3.01, 4.01])  # rows q25, q50, q75 at lead 1
    with pytest.raises(ConfigError, match=r"leads 1…20.*but the policy reads.*leads 21…30 are missing"):
        forecast_selection(ForecastSpec("quantiles", (0.25, 0.5, 0.75), 30, STEP_S), SevenQuantiles(20))
    with pytest.raises(ConfigError, match=r"at 900 s but the policy reads.*at 120 s"):
        forecast_selection(spec, SevenQuantiles(20, step_s=900.0))
    with pytest.raises(ConfigError, match="only a simulation has the future intake"):
        forecast_selection(ForecastSpec("perfect", (), 10, STEP_S), SevenQuantiles(20))


def test_a_policy_json_whose_forecast_contradicts_its_layout_is_refused(
    station: Station, tmp_path: Path
) -> None:
    names = _names((25, 50, 75), 4)
    meta = PolicyMeta(station.name, 1, STEP_S, tuple(names), (8,), 5.0)
    rng = np.random.default_rng(0)
    weights = {
        "pi_w0": rng.normal(size=(len(names), 8)),
        "pi_b0": np.zeros(8),
        "pi_out_w": rng.normal(size=(8, 2)),
        "pi_out_b": np.zeros(2),
    }
    d = save_policy(tmp_path / "policy", weights, np.zeros(len(names)), np.ones(len(names)), meta)
    doc = json.loads((d / "policy.json").read_text())
    assert doc["forecast"] == {
        "kind": "quantiles",
        "quantiles": [0.25, 0.5, 0.75],
        "horizon": 4,
        "step_s": STEP_S,
    }
    assert load_policy(d).meta.forecast == ForecastSpec("quantiles", (0.25, 0.5, 0.75), 4, STEP_S)
    doc["forecast"]["horizon"] = 20
    (d / "policy.json").write_text(json.dumps(doc))
    with pytest.raises(ModelError, match="'forecast' says .*20 leads.* but obs_names read .*4 leads"):
        load_policy(d)


def _history(start: str, values: list[float], name: str = "export") -> History:
    times = pd.date_range(pd.Timestamp(start, tz="UTC"), periods=len(values), freq=f"{int(STEP_S)}s")
    return History(np.asarray(values, dtype=float), pd.DatetimeIndex(times), name)


def test_a_history_joins_within_the_gap_tolerance_and_holds_the_missing_steps(station: Station) -> None:
    tol_steps = int(station.scada.gap_tolerance_s // STEP_S)
    h = _history("2024-01-01 00:00", [1.0, 2.0, 3.0])
    start = h.end + pd.Timedelta(seconds=STEP_S * (1 + tol_steps))  # tol_steps missing
    values, note = join(h, start, station)
    assert values is not None and values.tolist() == [1.0, 2.0, 3.0] + [3.0] * tol_steps
    assert f"+{tol_steps} held steps" in note
    values, note = join(h, start + pd.Timedelta(seconds=STEP_S), station)
    assert values is None and "more than scada.gap_tolerance_s" in note
    # Values at or after the start are not history (an export that covers the served days).
    values, _ = join(h, h.times[1], station)
    assert values is not None and values.tolist() == [1.0]


def test_a_short_log_is_completed_from_the_export_before_it(station: Station) -> None:
    export = _history("2024-01-01 00:00", [float(v) for v in range(10)])
    log = _history(str(export.end + pd.Timedelta(seconds=STEP_S)), [100.0, 101.0], "transition log")
    start = log.end + pd.Timedelta(seconds=STEP_S)
    values, note = fill_window([log, export], start, station, need=6)
    assert values.tolist() == [6.0, 7.0, 8.0, 9.0, 100.0, 101.0]
    assert note.startswith("6/6 steps of intake history from transition log") and "before it export" in note
    values, note = fill_window([], start, station, need=6)
    assert values.size == 0 and "the rules run until the window fills" in note
