"""The one observation layout: names, slices, bounds, the encoder and the policy check."""

from __future__ import annotations

import numpy as np
import pytest

from wetwell.control.base import Observation
from wetwell.emulator.env import observation_encoder
from wetwell.emulator.episodes import obs_names
from wetwell.errors import ConfigError, ModelError
from wetwell.observation import ObsLayout, variant_of


def _obs(station, forecast=None):
    n = station.n_pumps
    return Observation(
        step=0,
        level_m=6.0,
        inflow_m3h=5000.0,
        online=np.array([True] * (n - 1) + [False]),
        power_kw=np.full(n, 55.0),
        freq_hz=np.zeros(n),
        forecast_m3h=forecast,
    )


def test_standard_layout_by_hand(station):
    lay = ObsLayout.standard(station, "probabilistic", 4)
    n = station.n_pumps
    assert lay.obs_dim == 1 + n + 1 + n + 12 and lay.names == obs_names(station, "probabilistic", 4)
    assert lay.slices["setpoint"] == slice(2 + n, 2 + 2 * n) and lay.slices["forecast"].stop == lay.obs_dim
    low, high = lay.bounds
    assert (
        high[0] == station.levels.overflow_m and (high[lay.slices["online"]] == 1).all() and (low == 0).all()
    )
    fc = np.arange(12.0).reshape(3, 4)
    x = lay.encode(_obs(station, fc))
    rated = station.pumps[0].rated_power_kw
    np.testing.assert_allclose(x[: 2 + 2 * n], [6.0, *([1.0] * (n - 1)), 0.0, 5000.0, *([55.0 / rated] * n)])
    np.testing.assert_array_equal(x[lay.slices["forecast"]], fc.ravel())
    np.testing.assert_array_equal(observation_encoder(station, "probabilistic", 4)(_obs(station, fc)), x)
    with pytest.raises(ConfigError, match=r"shape \(3, 4\)"):
        lay.encode(_obs(station, fc[:1]))


def test_policy_layout_is_read_back_or_refused(station):
    for variant, h in (("none", 0), ("perfect", 6), ("probabilistic", 20)):
        names = ObsLayout.standard(station, variant, h).names
        assert variant_of(names) == (variant, h)
        assert ObsLayout.for_names(station, names).names == names
    with pytest.raises(ModelError, match="not the standard layout"):
        ObsLayout.for_names(station, ("level_m", "inflow_m3h"))


def test_clock_and_prices_are_read_from_the_observation_in_local_time():
    import dataclasses

    import pandas as pd

    from wetwell.config import load_station

    motors = load_station("stations/default_motors.yaml")  # tariff in Europe/Lisbon
    lay = ObsLayout.standard(motors, "none", 0, clock=True, price_steps=3)
    assert lay.names[-6:] == ("tod_sin", "tod_cos", "price_k0", "price_k1", "price_k2", "price_k3")
    low, high = lay.bounds
    assert low[lay.slices["clock"]].tolist() == [-1, -1] and high[lay.slices["price"]].min() > 1
    prices = np.array([0.08, 0.16, 0.16, 0.16])
    # 18:00 local in summer is 17:00 UTC (WEST = UTC+1): the clock reads 18 h.
    obs = dataclasses.replace(
        _obs(motors), time_utc=pd.Timestamp("2024-07-01 17:00", tz="UTC"), price_per_kwh=prices
    )
    x = lay.encode(obs)
    np.testing.assert_allclose(
        x[lay.slices["clock"]], [np.sin(2 * np.pi * 18 / 24), np.cos(2 * np.pi * 18 / 24)]
    )
    np.testing.assert_array_equal(x[lay.slices["price"]], prices)
    # the old layout is the new one's prefix, and both are read back from their names
    old = ObsLayout.standard(motors, "none", 0)
    assert lay.names[: old.obs_dim] == old.names
    assert ObsLayout.for_names(motors, lay.names).names == lay.names
    assert ObsLayout.for_names(motors, old.names).names == old.names
    with pytest.raises(ConfigError, match="no time_utc"):
        lay.encode(_obs(motors))
    with pytest.raises(ConfigError, match="reads 4 prices"):
        lay.encode(dataclasses.replace(obs, price_per_kwh=prices[:2]))
    with pytest.raises(ModelError, match="needs a tariff"):
        ObsLayout.for_names(load_station("stations/default.yaml"), lay.names)
