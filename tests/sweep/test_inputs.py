"""The other forms of the forecast inputs (wetwell.sweep.inputs) and a sweep job that trains on one.

The layouts are checked column by column against the standard layout's own columns (an
independent reading: by name, not by slice); the job test builds real environments on a short
simulated history with a fitted emulator and trains two iterations.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from wetwell.config import Station
from wetwell.control.base import Observation
from wetwell.errors import ConfigError
from wetwell.observation import ObsLayout, ObsSource
from wetwell.sweep.inputs import forecast_input_layout
from wetwell.sweep.job import build_envs, run_job
from wetwell.sweep.spec import expand, parse_sweep

H = 4


def _source(station: Station, rng: np.random.Generator, n: int = 5) -> ObsSource:
    p = station.n_pumps
    return ObsSource(
        level_m=rng.uniform(3, 7, n),
        online=(rng.uniform(size=(n, p)) > 0.2).astype(float),
        inflow_m3h=rng.uniform(2000, 12000, n),
        setpoint=rng.uniform(size=(n, p)),
        forecast_m3h=rng.uniform(2000, 12000, (n, 3 * H)),
    )


def _by_name(layout: ObsLayout, rows: np.ndarray) -> dict[str, np.ndarray]:
    return {name: rows[:, j] for j, name in enumerate(layout.names)}


def test_q50_and_delta_read_the_standard_columns(station: Station) -> None:
    rng = np.random.default_rng(0)
    src = _source(station, rng)
    std = ObsLayout.standard(station, "probabilistic", H)
    ref = _by_name(std, std.fill(np.empty((5, std.obs_dim)), src))

    q50 = forecast_input_layout(station, H, "q50")
    got = _by_name(q50, q50.fill(np.empty((5, q50.obs_dim)), src))
    assert q50.obs_dim == std.obs_dim - 2 * H
    assert [n for n in q50.names if n.startswith("fc_")] == [f"fc_q50_k{k}" for k in range(1, H + 1)]
    for name, col in got.items():
        np.testing.assert_array_equal(col, ref[name])

    delta = forecast_input_layout(station, H, "delta")
    got = _by_name(delta, delta.fill(np.empty((5, delta.obs_dim)), src))
    assert delta.obs_dim == std.obs_dim
    for q in (25, 50, 75):
        for k in range(1, H + 1):
            np.testing.assert_allclose(got[f"fcd_q{q}_k{k}"], ref[f"fc_q{q}_k{k}"] - ref["inflow_m3h"])
    low, _ = delta.bounds
    assert low[delta.slices["forecast"]].min() < 0  # a forecast below the intake is in the box
    # the non-forecast columns are the standard ones
    for name in ("level_m", "inflow_m3h", "online1", "setpoint1"):
        np.testing.assert_array_equal(got[name], ref[name])

    assert forecast_input_layout(station, H, "quantiles").names == std.names


def test_encode_matches_fill(station: Station) -> None:
    rng = np.random.default_rng(1)
    src = _source(station, rng, n=1)
    layout = forecast_input_layout(station, H, "delta")
    obs = Observation(
        step=0,
        level_m=float(src.level_m[0]),
        online=src.online[0].astype(bool),
        inflow_m3h=float(src.inflow_m3h[0]),
        power_kw=src.setpoint[0] * np.array(layout.rated_kw),
        freq_hz=np.zeros(station.n_pumps),
        forecast_m3h=src.forecast_m3h[0].reshape(3, H),
    )
    np.testing.assert_allclose(layout.encode(obs), layout.fill(np.empty((1, layout.obs_dim)), src)[0])


def test_unknown_inputs_are_refused(station: Station) -> None:
    with pytest.raises(ConfigError, match="forecast_inputs='q90'.*quantiles, q50, delta"):
        forecast_input_layout(station, H, "q90")


@pytest.mark.timeout(300)
def test_a_sweep_job_trains_on_delta_inputs(folders: tuple[Path, Path], tmp_path: Path) -> None:
    data, model = folders
    base = {"source": "emulator", "data": str(data), "emulator": str(model), "forecasts": "probabilistic"}
    fast = {"iterations": 2, "eval_every": 1, "epochs": 1, "checkpoint_every": 1000}
    spec = parse_sweep(
        {"base": {**base, **fast}, "jobs": [{}, {"env_options": {"forecast_inputs": "delta"}}]}
    )
    std_job, delta_job = expand(spec, tmp_path)
    assert std_job.job_id != delta_job.job_id
    env_s, _ = build_envs(std_job)
    env_d, eval_d = build_envs(delta_job)
    assert env_d.obs_names == eval_d.obs_names and env_d.obs_names[-1] == "fcd_q75_k20"
    # the same seed draws the same episodes and levels: the delta columns are the standard ones less the intake
    o_s, o_d = env_s.reset(), env_d.reset()
    s, d = _by_name(env_s.layout, o_s), _by_name(env_d.layout, o_d)
    np.testing.assert_allclose(d["fcd_q50_k7"], s["fc_q50_k7"] - s["inflow_m3h"], rtol=1e-6)
    np.testing.assert_array_equal(d["level_m"], s["level_m"])

    result = run_job(delta_job, tmp_path / "job", None)
    assert result["status"] == "done" and result["train"]["iterations"] == 2
    assert np.isfinite(result["eval"]["energy_kwh"]) and result["eval"]["steps"] > 0

    perfect = parse_sweep(
        {"base": {**base, **fast, "forecasts": "perfect", "env_options": {"forecast_inputs": "q50"}}}
    )
    with pytest.raises(ConfigError, match="needs forecasts: probabilistic"):
        build_envs(expand(perfect, tmp_path)[0])
