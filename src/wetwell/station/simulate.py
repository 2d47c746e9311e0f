"""Closed-loop runs: any controller on any plant, and the virtual station's SCADA history.

:func:`run_closed_loop` is the one loop every scenario uses — the rule control on the
virtual station writing history, a learned policy on the emulator, the same policy on the
physics — so results differ only in the plant and the controller passed in.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pandas as pd
from rich.progress import Progress

from wetwell.config import Station
from wetwell.control.base import Controller, Observation
from wetwell.control.rules import RuleController
from wetwell.errors import DataError
from wetwell.plant import Plant
from wetwell.station.intake import RainGauge, generate_intake
from wetwell.station.plant import VirtualStation
from wetwell.station.scada import record, sampling_shares, station_online

FloatArray = npt.NDArray[np.float64]
ForecastFn = Callable[[int], FloatArray | None]


def run_closed_loop(
    plant: Plant,
    controller: Controller,
    inflow_m3h: npt.ArrayLike,
    online: npt.ArrayLike,
    initial_level_m: float,
    forecast_fn: ForecastFn | None = None,
    progress: Callable[[int], None] | None = None,
    start_utc: pd.Timestamp | None = None,
    price_fn: ForecastFn | None = None,
) -> pd.DataFrame:
    """Drive ``plant`` with ``controller`` for ``len(inflow_m3h)`` control steps.

    Step ``k``: the controller sees the level at the start of the step, the intake of step
    ``k`` and (optionally) ``forecast_fn(k)``, the step's start time (``start_utc`` + k steps)
    and the known prices ``price_fn(k)``; the plant advances one step. One row per step
    with the end-of-step state: ``level_m``, ``inflow_m3h``, ``outflow_m3h``, ``energy_kwh``,
    ``bypass_m3``, ``overflow_m3``, ``starts`` (pumps started this step) and per pump
    ``pumpN_power_kw``, ``pumpN_freq_hz``, ``pumpN_online``, ``pumpN_command``.
    """
    st = plant.station
    q_in = np.asarray(inflow_m3h, dtype=float)
    avail = np.asarray(online, dtype=bool)
    n, n_p = q_in.size, st.n_pumps
    if avail.shape != (n, n_p):
        raise ValueError(f"online must have shape ({n}, {n_p}), got {avail.shape}")
    controller.reset(st)
    state = plant.reset(initial_level_m, avail[0])
    level = np.empty(n)
    outflow = np.empty(n)
    energy = np.empty(n)
    bypass = np.empty(n)
    spill = np.empty(n)
    starts = np.zeros(n, dtype=np.int16)
    power = np.empty((n, n_p))
    freq = np.empty((n, n_p))
    command = np.empty((n, n_p))
    was_running = np.zeros(n_p, dtype=bool)
    for k in range(n):
        obs = Observation(
            step=k,
            level_m=state.level_m,
            inflow_m3h=float(q_in[k]),
            online=avail[k],
            power_kw=state.power_kw,
            freq_hz=state.freq_hz,
            forecast_m3h=forecast_fn(k) if forecast_fn is not None else None,
            time_utc=None if start_utc is None else start_utc + pd.Timedelta(seconds=k * st.step_s),
            price_per_kwh=price_fn(k) if price_fn is not None else None,
        )
        cmd = controller.act(obs)
        state = plant.step(cmd, float(q_in[k]), avail[k])
        running = state.power_kw > 0
        starts[k] = int(np.count_nonzero(running & ~was_running))
        was_running = running
        level[k], outflow[k], energy[k] = state.level_m, state.outflow_m3h, state.energy_kwh
        bypass[k], spill[k] = state.bypass_m3, state.overflow_m3
        power[k], freq[k], command[k] = state.power_kw, state.freq_hz, cmd.values
        if progress is not None and k % 1000 == 0:
            progress(k)
    data: dict[str, npt.ArrayLike] = {
        "level_m": level,
        "inflow_m3h": q_in,
        "outflow_m3h": outflow,
        "energy_kwh": energy,
        "bypass_m3": bypass,
        "overflow_m3": spill,
        "starts": starts,
    }
    for i in range(n_p):
        pcol, fcol, ocol = st.pump_columns(i)
        data[pcol], data[fcol], data[ocol] = power[:, i], freq[:, i], avail[:, i].astype(np.int8)
        data[f"pump{i + 1}_command"] = command[:, i]
    return pd.DataFrame(data)


@dataclass(frozen=True)
class SimulationResult:
    history: pd.DataFrame  # the SCADA record (irregular, noisy)
    trajectory: pd.DataFrame  # the true state, one row per control step, indexed by time
    summary: dict[str, float]
    # The rain behind the storms (gauge, forecast) [mm/h] on the control grid, if asked for.
    rain: pd.DataFrame | None = None


def summarise(station: Station, history: pd.DataFrame, trajectory: pd.DataFrame) -> dict[str, float]:
    """The figures of a run: level statistics and alarms from the record, energy from the plant."""
    level = history["level_m"].to_numpy()
    pumped_m3 = float(trajectory["outflow_m3h"].sum() * station.step_s / 3600.0)
    energy = float(trajectory["energy_kwh"].sum())
    return {
        "level_mean_m": float(np.mean(level)),
        "level_std_m": float(np.std(level)),
        "alarm_fraction": float(np.mean(level > station.levels.alarm_m)),
        "overflow_records": int(np.count_nonzero(level > station.levels.overflow_m - 1e-9)),
        "overflow_m3": float(trajectory["overflow_m3"].sum()),
        "energy_kwh": energy,
        "kwh_per_m3": energy / pumped_m3 if pumped_m3 > 0 else float("nan"),
        **sampling_shares(history["timestamp"]),
        "inflow_mean_m3h": float(trajectory["inflow_m3h"].mean()),
        "records": len(history),
        "pump_starts_per_day": float(
            trajectory["starts"].sum() / (len(trajectory) * station.step_s / 86400.0)
        ),
    }


def simulate_history(
    station: Station,
    days: float,
    seed: int = 0,
    start: str | pd.Timestamp = "2024-01-01",
    inflow_m3h: pd.Series | None = None,
    show_progress: bool = False,
    gauge: RainGauge | None = None,
) -> SimulationResult:
    """Run the virtual station under today's rules for ``days`` and record its SCADA history.

    The intake is generated (seeded) unless ``inflow_m3h`` — a measured series [m³/h] with a
    time index — is given, in which case it is averaged onto the control grid and drives the
    station instead. With ``gauge`` (generated intake only) the result also holds the rain
    gauge and rain forecast of its storms (``rain``; drawn from a generator of its own, so
    the history of a seed does not change).
    """
    rng = np.random.default_rng(seed)
    step_s = station.step_s
    t0 = pd.Timestamp(start)
    t0 = t0.tz_localize("UTC") if t0.tzinfo is None else t0.tz_convert("UTC")
    n = int(round(days * 86400.0 / step_s))
    rain = None
    if inflow_m3h is None:
        frame = generate_intake(
            station.virtual.intake,
            t0,
            n,
            step_s,
            rng,
            gauge=gauge,
            gauge_rng=np.random.default_rng([seed, 21]),
        )
        intake = frame["inflow_m3h"]
        if gauge is not None:
            rain = frame[["rain_mm_h", "rain_fc_mm_h"]]
    else:
        grid = pd.date_range(t0, periods=n, freq=pd.Timedelta(seconds=step_s))
        intake = (
            inflow_m3h.resample(pd.Timedelta(seconds=step_s), origin=t0)
            .mean()
            .reindex(grid)
            .interpolate(limit_direction="both")
        )
    online = station_online(station, n, rng)
    plant = VirtualStation(station)
    level0 = station.virtual.initial_level_m or station.levels.setpoint_m
    if show_progress:
        with Progress() as bar:
            task = bar.add_task(f"simulating {days:g} days", total=n)
            traj = run_closed_loop(
                plant,
                RuleController(),
                intake.to_numpy(),
                online,
                level0,
                progress=lambda k: bar.update(task, completed=k),
            )
            bar.update(task, completed=n)
    else:
        traj = run_closed_loop(plant, RuleController(), intake.to_numpy(), online, level0)
    traj.index = pd.date_range(
        t0 + pd.Timedelta(seconds=step_s), periods=n, freq=pd.Timedelta(seconds=step_s), name="timestamp"
    )
    history = record(station, t0, traj.reset_index(drop=True), online, rng)
    return SimulationResult(
        history=history, trajectory=traj, summary=summarise(station, history, traj), rain=rain
    )


def check_output_format(out: str | Path) -> str:
    """The record's format from its extension; a clear error before any work is done."""
    suffix = Path(out).suffix.lower()
    if suffix in {".parquet", ".pq"}:
        return "parquet"
    if suffix == ".csv":
        return "csv"
    if suffix == ".xlsx":
        return "xlsx"
    raise DataError(
        f"{out}: unknown output format {suffix!r}; use .parquet, .csv, or .xlsx (the utility's export "
        f"laid out by the station's scada map, station/export.py)"
    )


def write_history(
    result: SimulationResult, out: str | Path, station: Station | None = None
) -> tuple[Path, Path]:
    """Write the record (Parquet or CSV by extension; ``.xlsx``: the utility's export of
    ``station``, ``station/export.py``) and ``<stem>.summary.json``, atomically.

    A result with rain also writes ``<stem>.rain.<ext>`` (``timestamp``, ``rain_mm_h``,
    ``rain_fc_mm_h``; CSV beside an ``.xlsx`` export), the file a station's ``rain.file`` can name.
    """
    path = Path(out)
    fmt = check_output_format(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    if fmt == "xlsx":
        from wetwell.station.export import write_export

        if station is None:
            raise DataError(f"{path}: an .xlsx export needs the station (its scada map)")
        write_export(result.history, station, path)
    elif fmt == "parquet":
        result.history.to_parquet(tmp, index=False)
    else:
        result.history.to_csv(tmp, index=False, date_format="%Y-%m-%dT%H:%M:%SZ")
    if fmt != "xlsx":
        tmp.replace(path)
    if result.rain is not None:
        rain_ext = ".csv" if fmt == "xlsx" else path.suffix
        rain_path = path.with_name(f"{path.stem}.rain{rain_ext}")
        frame = result.rain.reset_index()
        tmp = rain_path.with_name(rain_path.name + ".tmp")
        if fmt == "parquet":
            frame.to_parquet(tmp, index=False)
        else:
            frame.to_csv(tmp, index=False, date_format="%Y-%m-%dT%H:%M:%SZ")
        tmp.replace(rain_path)
    summary_path = path.with_name(path.stem + ".summary.json")
    summary_path.write_text(json.dumps(result.summary, indent=2) + "\n")
    return path, summary_path
