"""Shared by the benchmark scripts: machine header, timing, results writer, a small emulator workspace.

Every script runs as ``.venv/bin/python benchmarks/bench_<name>.py`` (its folder is then on
``sys.path``, so ``from common import ...`` works) and writes ``benchmarks/results/<name>.md``.
Peers (Stable-Baselines3, skforecast) are imported by the scripts only, never by ``wetwell``.
"""

from __future__ import annotations

import os
import platform
import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass
from datetime import UTC, datetime
from importlib import metadata
from pathlib import Path

import numpy as np
import pandas as pd

from wetwell.config import Station

RESULTS_DIR = Path(__file__).parent / "results"


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def load_average() -> str:
    """The 1-, 5- and 15-min load averages, e.g. ``"2.80 3.54 3.10"`` (``n/a`` where unknown)."""
    try:
        return " ".join(f"{x:.2f}" for x in os.getloadavg())
    except OSError:
        return "n/a"


def versions(*packages: str) -> str:
    out = [f"python {platform.python_version()}"]
    for name in packages:
        try:
            out.append(f"{name} {metadata.version(name)}")
        except metadata.PackageNotFoundError:
            out.append(f"{name} (not installed)")
    return ", ".join(out)


def machine_header(title: str, command: str, *packages: str) -> str:
    """Markdown title, date, machine, load average at the call, versions of ``packages``, command."""
    now = datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC")
    return (
        f"# {title}\n\n"
        f"Date: {now}  \n"
        f"Machine: {cpu_model()}, {os.cpu_count()} cores, {platform.system()} {platform.release()}  \n"
        f"Load average at start (1/5/15 min): {load_average()} "
        f"(on {os.cpu_count()} cores; above that, other work competes for the CPU)  \n"
        f"Versions: {versions(*packages)}  \n"
        f"Command: `{command}`\n"
    )


def median_time(fn: Callable[[], object], repeats: int = 3) -> tuple[float, list[float]]:
    """Median wall time [s] of ``repeats`` calls, and every run."""
    runs = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        runs.append(time.perf_counter() - t0)
    return statistics.median(runs), runs


def write_result(name: str, text: str, path: Path | None = None) -> Path:
    """Write ``benchmarks/results/<name>.md`` (or ``path``) and print it."""
    path = path if path is not None else RESULTS_DIR / f"{name}.md"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    print(text, flush=True)
    return path


# ---------------------------------------------------------------- a small emulator workspace


@dataclass(frozen=True)
class Workspace:
    """An ingest folder with forecasts and a fitted emulator, built from a simulated history."""

    station: Station
    data_dir: Path
    emulator_dir: Path
    days: float
    seed: int
    build_s: float
    train_steps: int
    test_steps: int
    n_train: int
    n_test: int


def write_standin_forecasts(data_dir: Path, horizon: int, rng: np.random.Generator) -> None:
    """``forecasts.parquet`` (contract of docs/architecture.md) from the recorded intake.

    q50 = the recorded intake k steps ahead (held at the episode's last step), q25/q75 = 0.95/1.05
    of it, each with 1 % multiplicative noise: a stand-in with the right layout, for benchmarks
    that time the controller, not the forecast.
    """
    ep = pd.read_parquet(data_dir / "episodes.parquet").sort_values(["episode_id", "step"])
    q = ep["inflow_m3h"].to_numpy(dtype=float)
    step = ep["step"].to_numpy()
    last = ep.groupby("episode_id")["step"].transform("max").to_numpy()
    first_row = np.arange(len(ep)) - step
    out: dict[str, np.ndarray] = {"episode_id": ep["episode_id"].to_numpy(), "step": step}
    for tag, factor in (("q25", 0.95), ("q50", 1.0), ("q75", 1.05)):
        for k in range(1, horizon + 1):
            ahead = q[first_row + np.minimum(step + k, last)]
            out[f"fc_{tag}_k{k}"] = ahead * factor * (1.0 + 0.01 * rng.standard_normal(len(ep)))
    pd.DataFrame(out).to_parquet(data_dir / "forecasts.parquet", index=False)


def build_emulator_workspace(station: Station, root: Path, days: float = 40.0, seed: int = 0) -> Workspace:
    """Simulate ``days`` of the virtual station, ingest, write stand-in forecasts, fit the emulator.

    The pipeline ``wetwell`` users run (simulate → ingest → emulator fit), at a size that takes
    ~15 s; the emulator's scoring checks are skipped (they do not change the fitted model).
    """
    from wetwell.data.ingest import ingest
    from wetwell.emulator.episodes import DEFAULT_HORIZON
    from wetwell.emulator.fit import fit_emulator
    from wetwell.station.simulate import simulate_history, write_history

    t0 = time.perf_counter()
    root.mkdir(parents=True, exist_ok=True)
    sim = simulate_history(station, days, seed=seed)
    write_history(sim, root / "history.parquet")
    data_dir, emulator_dir = root / "data", root / "emulator"
    ingest(root / "history.parquet", station, data_dir, overwrite=True)
    write_standin_forecasts(data_dir, DEFAULT_HORIZON, np.random.default_rng(seed))
    fit_emulator(data_dir, station, emulator_dir, checks=False, drift=False)
    ep = pd.read_parquet(data_dir / "episodes.parquet", columns=["episode_id", "split"])
    per_split = ep.groupby("split")["episode_id"]
    sizes, counts = per_split.size(), per_split.nunique()
    return Workspace(
        station=station,
        data_dir=data_dir,
        emulator_dir=emulator_dir,
        days=days,
        seed=seed,
        build_s=time.perf_counter() - t0,
        train_steps=int(sizes.get("train", 0)),
        test_steps=int(sizes.get("test", 0)),
        n_train=int(counts.get("train", 0)),
        n_test=int(counts.get("test", 0)),
    )
