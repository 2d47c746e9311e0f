"""The nights MPC's clean-out timing is tested on: ``default_motors`` from Sunday 22:00 to Monday
07:00 UTC (Lisbon = UTC in January), so the clean-out falls due at the window's opening (02:00:
four hours after the start, which counts as one), under a seeded day-ahead price series whose
cheapest hour of the 02:00-06:00 window is 04:00, or under the station's own two-rate tariff.

``python -m tests.control.mpc_cleanout_cases`` writes ``data/mpc_cleanout_before.json``: MPC's
commands and cost on these nights before it chose when to clean out (commit e84fd67)."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from tests.control.cleanout_helpers import station
from wetwell.config import Station
from wetwell.control.base import Controller, Observation, PumpCommand
from wetwell.control.mpc import ModelPredictiveController
from wetwell.station.intake import generate_intake
from wetwell.station.plant import PhysicsStepModel, VirtualStation
from wetwell.station.simulate import run_closed_loop
from wetwell.tariff import DayAheadShape, PriceBook, day_ahead_prices, price_rows, write_price_series

BEFORE = Path(__file__).parent / "data" / "mpc_cleanout_before.json"
START = pd.Timestamp("2024-01-14 22:00", tz="UTC")  # Sunday 22:00 Lisbon
HOURS = 9.0
H = 20  # the forecast's leads [steps]
# the generator's shape with the night trough moved to 04:00-05:00 local (the window's third hour)
NIGHT_AT_4 = DayAheadShape().hourly_shape[:2] + (0.80, 0.78, 0.52, 0.74) + DayAheadShape().hourly_shape[6:]


def day_ahead_station(folder: Path, step_s: float = 120.0) -> Station:
    """``default_motors`` priced by a seeded day-ahead series (hourly, Lisbon) written to ``folder``."""
    frame = day_ahead_prices(
        "2024-01-13",
        4,
        3600,
        np.random.default_rng(7),
        timezone="Europe/Lisbon",
        shape=DayAheadShape(hourly_shape=NIGHT_AT_4),
    )
    path = write_price_series(frame, folder / "prices.csv")
    d = station("default_motors.yaml").model_dump()
    d["tariff"] = {
        "currency": "EUR",
        "timezone": "Europe/Lisbon",
        "series": {"file": str(path), "column": "price_eur_per_mwh", "unit": "per_mwh"},
    }
    return Station.model_validate(_step(d, step_s))


def _step(d: dict, step_s: float) -> dict:
    """The station's dict at ``control.step_s`` = ``step_s`` (a changed step takes the derived
    physics sub-steps, as a station file that gives only ``step_s`` would)."""
    if step_s != d["control"]["step_s"]:
        d["control"] = {k: v for k, v in d["control"].items() if k != "physics_substeps"} | {"step_s": step_s}
    return d


def two_rate_station(step_s: float = 120.0) -> Station:
    return Station.model_validate(_step(station("default_motors.yaml").model_dump(), step_s))


class CommandLog:
    """``inner`` in a closed loop, keeping every command it sent."""

    def __init__(self, inner: Controller) -> None:
        self.inner, self.commands = inner, []

    def reset(self, station: Station) -> None:
        self.inner.reset(station)
        self.commands = []

    def act(self, obs: Observation) -> PumpCommand:
        cmd = self.inner.act(obs)
        self.commands.append([float(x) for x in cmd.values])
        return cmd


@dataclass
class Night:
    station: Station
    traj: pd.DataFrame
    commands: np.ndarray  # (N, n_pumps) MPC's own power shares
    step_start_utc: pd.DatetimeIndex  # (N,)
    cost: float  # [EUR] the plant's energy log × the step prices


def night(st: Station, prices_ahead: int | None = None, hours: float = HOURS, **mpc_kwargs: object) -> Night:
    """MPC (upper quantile of three forecast rows, the physics, unsupervised) over the night;
    the observation carries the next ``prices_ahead`` prices (default: the plan's ``H``)."""
    n = int(round(hours * 3600 / st.step_s))
    q = generate_intake(
        st.virtual.intake, START.tz_localize(None), n + H + 1, st.step_s, np.random.default_rng(3)
    )["inflow_m3h"].to_numpy()
    k = np.arange(n)[:, None] + 1 + np.arange(H)[None, :]
    rows = np.stack([0.9 * q[k], q[k], 1.1 * q[k]], axis=1)  # (N, 3, H): q25, q50, q75 stand-ins
    times = pd.date_range(START, periods=n, freq=pd.Timedelta(seconds=st.step_s))
    assert st.tariff is not None
    book = PriceBook.of(st.tariff)
    prices = price_rows(book, times, st.step_s, H if prices_ahead is None else prices_ahead)
    log = CommandLog(
        ModelPredictiveController(PhysicsStepModel(st), uncertainty="upper", limits_station=st, **mpc_kwargs)  # type: ignore[arg-type]
    )
    traj = run_closed_loop(
        VirtualStation(st),
        log,
        q[:n],
        np.ones((n, st.n_pumps), dtype=bool),
        st.levels.setpoint_m,
        forecast_fn=lambda i: rows[i],
        start_utc=START,
        price_fn=lambda i: prices[i],
    )
    cost = float(np.sum(traj["energy_kwh"].to_numpy() * book.step_prices(times, st.step_s)))
    return Night(st, traj, np.array(log.commands), times, cost)


if __name__ == "__main__":
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        out = {}
        for name, st in [("day_ahead", day_ahead_station(Path(tmp))), ("two_rate", two_rate_station())]:
            r = night(st)
            out[name] = {
                "cost": r.cost,
                "energy_kwh": float(r.traj["energy_kwh"].sum()),
                "commands": r.commands.tolist(),
            }
            print(name, r.cost, out[name]["energy_kwh"])
        BEFORE.write_text(json.dumps(out))
