"""The rolling-window forecast: warm-up, invalid windows, a failing model, a good model."""

from __future__ import annotations

import numpy as np
import pandas as pd

from wetwell.service.forecasting import Forecaster, RollingForecast


class Persistence:
    """The persistence forecast (DIGEST §3 benchmark): every lead and quantile = last value."""

    history_steps = 4
    horizon = 3

    def __init__(self) -> None:
        self.fail = False
        self.seen: list[np.ndarray] = []

    def predict_one(self, history_m3h: np.ndarray, issue_time: pd.Timestamp) -> np.ndarray:
        if self.fail:
            raise RuntimeError("model file corrupt")
        self.seen.append(np.array(history_m3h))
        return np.full((3, self.horizon), history_m3h[-1])


def test_rolling_forecast() -> None:
    model = Persistence()
    assert isinstance(model, Forecaster)
    fc = RollingForecast(model)
    t = pd.Timestamp("2014-01-06T10:00Z")
    for x in [100.0, 110.0, 120.0]:
        fc.push(x)
        assert fc.forecast(t) is None
    assert fc.reason == "warm-up 3/4 steps"
    fc.push(130.0)
    out = fc.forecast(t)
    assert out is not None and out.shape == (3, 3) and (out == 130.0).all()
    np.testing.assert_array_equal(model.seen[-1], [100.0, 110.0, 120.0, 130.0])  # oldest first
    fc.push(140.0)
    np.testing.assert_array_equal(fc.forecast(t)[0], [140.0] * 3)  # type: ignore[index]
    np.testing.assert_array_equal(model.seen[-1], [110.0, 120.0, 130.0, 140.0])  # window rolls
    fc.push(float("nan"))
    assert fc.forecast(t) is None and "invalid" in fc.reason
    for x in [1.0, 2.0, 3.0, 4.0]:
        fc.push(x)
    model.fail = True
    assert fc.forecast(t) is None and "model file corrupt" in fc.reason
