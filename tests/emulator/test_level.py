"""The level fit: unbiased on a tank with noisy flow meters, the paper's one-step fit attenuated."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from wetwell.config import default_station_path, load_station
from wetwell.emulator.level import fit_level, open_loop_level_errors_m, window_starts
from wetwell.errors import DataError


def _closed_loop_record(
    n: int, area_m2: float, step_s: float, rng: np.random.Generator
) -> tuple[pd.DataFrame, pd.DataFrame]:
    """A tank under a proportional controller, flows recorded with 1.5 % noise, level with 1 cm.

    The exact balance h' = h + (Q_in − Q_out)·step_s/3600/area holds for the true flows;
    the controller keeps the net inflow small, the case that attenuates a least-squares fit.
    Returns (record, truth).
    """
    c = step_s / 3600.0 / area_m2
    q_in = 9000.0 + 2500.0 * np.sin(np.arange(n) * 2 * np.pi / 720) + np.cumsum(rng.normal(0, 20, n))
    h = np.empty(n)
    q_out = np.empty(n)
    h[0] = 6.0
    for k in range(n):
        q_out[k] = q_in[k] + 2500.0 * (h[k] - 6.0) + rng.normal(0, 150)
        if k + 1 < n:
            h[k + 1] = h[k] + c * (q_in[k] - q_out[k])
    ep = np.repeat([0, 1], [n // 2, n - n // 2])
    truth = pd.DataFrame({"episode_id": ep, "level_m": h, "inflow_m3h": q_in, "outflow_m3h": q_out})
    record = truth.assign(
        level_m=h + rng.normal(0, 0.01, n),
        inflow_m3h=q_in * (1 + rng.normal(0, 0.015, n)),
        outflow_m3h=q_out * (1 + rng.normal(0, 0.015, n)),
    )
    return record, truth


def test_windows_fit_finds_the_tank_the_one_step_fit_does_not():
    st = load_station(default_station_path())
    area, step = st.tank.plan_area_m2, st.step_s
    truth = step / 3600.0 / area
    frame, truth_frame = _closed_loop_record(20_000, area, step, np.random.default_rng(0))
    unbiased = fit_level(frame, st)
    paper = fit_level(frame, st, method="one_step")
    assert unbiased.coef[1] == 1.0 and unbiased.coef[2] == unbiased.coef[3] == 0.0
    assert unbiased.net_inflow_slope_m_per_m3h == pytest.approx(truth, rel=0.05)
    assert paper.net_inflow_slope_m_per_m3h < 0.8 * truth  # errors in variables
    # 50 steps of 1000 m³/h more intake than outflow: the true tank rises by 50·1000·c; the
    # paper's fit sees a tank about twice as large (and pulled back to its mean level).
    h_u, h_p = np.array(6.0), np.array(6.0)
    for _ in range(50):
        h_u = unbiased.next_level_m(h_u, 10_000.0, 9_000.0)
        h_p = paper.next_level_m(h_p, 10_000.0, 9_000.0)
    assert h_u - 6.0 == pytest.approx(50 * 1000.0 * truth, rel=0.05)
    assert h_p - 6.0 < 0.6 * 50 * 1000.0 * truth
    assert np.abs(open_loop_level_errors_m(unbiased, truth_frame, st, 100)).max() < 0.01


def test_windows_stay_inside_one_episode_and_below_the_alarm():
    st = load_station(default_station_path())
    frame = pd.DataFrame(
        {
            "episode_id": [0] * 6 + [1] * 6,
            "level_m": [6.0, 6.0, 7.5, 6.0, 6.0, 6.0] + [6.0] * 6,
            "inflow_m3h": 1000.0,
            "outflow_m3h": 1000.0,
        }
    )
    # Spans t-1 … t+2+1 (4 rows): episode 0 has none clear of row 2; episode 1 has rows 7, 8.
    assert window_starts(frame, st, 2, pad=1).tolist() == [7, 8]
    assert window_starts(frame, st, 1).tolist() == [0, 3, 4, 6, 7, 8, 9, 10]
    with pytest.raises(DataError, match="windows of 4 steps below the alarm level"):
        fit_level(frame, st, "tiny.parquet", window_steps=2, pad_steps=1)
    with pytest.raises(ValueError, match="level method"):
        fit_level(frame, st, method="two_step")  # type: ignore[arg-type]
