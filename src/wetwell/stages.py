"""The stage chain's shared steps, written once for ``wetwell train``, the demo and sweep jobs.

* :func:`build_envs` — the training and evaluation environments of one PPO run: the toy tank,
  or the learned emulator over an ingest folder, with the run's reward bound to the station.
* :func:`prepare_station` — a station folder from its history: simulate (or a given export)
  → ingest → forecast fit → emulator fit, each stage marked ``STAGE.done`` (with its seconds
  and figures) when it finished, so a rerun skips what is done (the demo and sweep jobs).

It sits above ``control/`` and ``emulator/`` (it imports both), so neither has to import
the other.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from wetwell.config import Station, default_station_path, load_station
from wetwell.control.ppo.protocol import BatchedEnv, EvalEnv
from wetwell.control.ppo.train import PPOConfig
from wetwell.errors import ConfigError
from wetwell.reward import Reward


def build_envs(
    cfg: PPOConfig,
    *,
    toy: bool = False,
    station: Station | None = None,
    data_dir: str | Path | None = None,
    emulator_dir: str | Path | None = None,
    forecasts: str = "probabilistic",
    horizon: int | None = None,
    **env_options: Any,
) -> tuple[BatchedEnv, EvalEnv]:
    """The training env (``cfg.n_envs`` slots, seeded by ``cfg.seed``) and the evaluation env of one run.

    ``toy``: :class:`~wetwell.control.ppo.toy.ToyTankEnv` / ``ToyTankEval`` on ``station``
    (default: the built-in one). Otherwise the learned emulator of ``emulator_dir`` over the
    episodes of ``data_dir`` with the ``forecasts`` variant; ``env_options`` are
    :class:`~wetwell.emulator.env.EnvConfig` fields. Both envs pay ``cfg.reward``.
    """
    if toy:
        from wetwell.control.ppo.toy import ToyTankEnv, ToyTankEval

        st = station if station is not None else load_station(default_station_path())
        reward = Reward.for_station(st, cfg.reward)
        env = ToyTankEnv(st, cfg.n_envs, horizon=cfg.gae_horizon, reward=reward)
        return env, ToyTankEval(st, horizon=cfg.gae_horizon, reward=reward)
    from wetwell.emulator.env import make_batched_env, make_eval_env

    if data_dir is None or emulator_dir is None:
        raise ConfigError("give --data DIR and --emulator MODEL_DIR (or --toy for the toy tank)")
    common: dict[str, Any] = dict(
        data_dir=data_dir,
        emulator_dir=emulator_dir,
        forecasts=forecasts,
        station=station,
        horizon=horizon,
        **cfg.reward.model_dump(),
        **env_options,
    )
    return make_batched_env(n_envs=cfg.n_envs, seed=cfg.seed, **common), make_eval_env(**common)


STAGES = ("simulate", "ingest", "forecast", "emulator")


def write_json_atomic(path: Path, obj: Any) -> Path:
    """Write ``obj`` as JSON to ``path`` via a temporary file and a rename (never half a file)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(obj, indent=2, default=str) + "\n")
    os.replace(tmp, path)
    return path


def prepare_station(
    folder: str | Path,
    station: Station,
    *,
    days: float = 150.0,
    seed: int = 0,
    history: str | Path | None = None,
    ingest_options: dict[str, Any] | None = None,
    forecast_options: dict[str, Any] | None = None,
    forecast_report: bool = False,
    emulator_options: dict[str, Any] | None = None,
    fresh: bool = False,
    progress: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Run the stages of one station into ``folder``; returns what each did (the ``.done`` files).

    ``history``: a SCADA export to start from (default: ``days`` of the virtual station under
    the rules, seeded by ``seed``, written to ``folder/history.parquet``). ``forecast_options``:
    keyword arguments of :func:`wetwell.forecast.pipeline.fit_suite`; None skips the forecast
    stage. ``forecast_report`` also scores the forecasters (``evaluate_suite``). ``fresh``
    forgets the markers (and the stages' folders) of an earlier run. Layout: ``history.parquet``,
    ``data/``, ``forecast/``, ``emulator/`` and ``{simulate,ingest,forecast,emulator}.done``.
    """
    from wetwell.data.ingest import ingest
    from wetwell.emulator.fit import fit_emulator
    from wetwell.station.simulate import simulate_history, write_history

    root = Path(folder)
    data, forecast, model = root / "data", root / "forecast", root / "emulator"
    if fresh:
        import shutil

        for stage in STAGES:
            (root / f"{stage}.done").unlink(missing_ok=True)
        for sub in (data, forecast, model):
            shutil.rmtree(sub, ignore_errors=True)
    root.mkdir(parents=True, exist_ok=True)
    say = progress or (lambda _m: None)
    done: dict[str, Any] = {}

    def run(stage: str, work: Callable[[], dict[str, Any]]) -> None:
        marker = root / f"{stage}.done"
        if marker.is_file():
            done[stage] = {**json.loads(marker.read_text()), "skipped": True}
            say(f"{stage}: done before ({marker.name})")
            return
        t0 = time.perf_counter()
        info = {"seconds": 0.0, **work()}
        info["seconds"] = time.perf_counter() - t0
        write_json_atomic(marker, info)
        done[stage] = info

    src = Path(history) if history is not None else root / "history.parquet"
    if history is None:

        def simulate() -> dict[str, Any]:
            sim = simulate_history(station, days, seed=seed, show_progress=progress is not None)
            write_history(sim, src)
            return {"days": days, "seed": seed, "summary": sim.summary}

        run("simulate", simulate)

    def ingest_stage() -> dict[str, Any]:
        result = ingest(src, station, data, overwrite=True, **{"seed": seed, **(ingest_options or {})})
        say(f"{result.summary['n_episodes']} episodes ({result.summary['n_test']} test)")
        return {
            "history": str(src),
            "n_episodes": result.summary["n_episodes"],
            "n_test": result.summary["n_test"],
        }

    run("ingest", ingest_stage)
    if forecast_options is not None:

        def forecast_stage() -> dict[str, Any]:
            from wetwell.forecast.pipeline import evaluate_suite, fit_suite

            suite = fit_suite(data, forecast, **{"seed": seed, **forecast_options})
            if forecast_report:
                evaluate_suite(data, forecast, forecast, progress=progress)
            return {"n_lags": suite.get("n_lags")}

        run("forecast", forecast_stage)

    def emulator_stage() -> dict[str, Any]:
        fit = fit_emulator(data, station, model, **(emulator_options or {}))
        keep = ("outflow_mae_m3h", "outflow_nmae", "level_mae_cm")
        return {k: fit.scores.get(k) for k in keep}

    run("emulator", emulator_stage)
    return done
