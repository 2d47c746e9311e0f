"""What one sweep job does, on whichever Ray worker runs it: prepare, train, evaluate, record.

* :func:`prepare_station` — the shared stages of a ``pipeline`` job, once per station:
  history (given, or simulated) → ingest → forecast fit → emulator fit, into
  ``DIR/stations/<name>-<id>/`` with a marker per finished stage, so a re-run redoes only what
  is missing.
* :func:`run_job` — build the training and evaluation environments (:func:`build_envs`),
  train (:func:`wetwell.control.ppo.train.train`), evaluate the final policy on the test
  episodes, and write ``DIR/jobs/<id>/result.json`` atomically. An MPC job
  (``controller: mpc``) skips training: :func:`controller_evaluation` runs model-predictive
  control on the same emulator over the same test episodes, from their recorded levels, and
  its result has the same ``eval`` figures, so it sits in the same tables and figure.

Both count their attempts in ``attempts.jsonl`` beside their output (the folder must be on a
filesystem every worker sees: this machine, or a shared mount on a cluster).
"""

from __future__ import annotations

import json
import math
import os
import socket
import time
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from wetwell.config import Station
from wetwell.control.ppo.train import train
from wetwell.errors import ConfigError, WetwellError
from wetwell.stages import write_json_atomic
from wetwell.sweep.spec import Job

RESULT_JSON = "result.json"
ATTEMPTS = "attempts.jsonl"
#: Share of the run whose evaluations give a job's quartiles: the paper reports the last
#: 5,000 of 15,000 iterations (DIGEST §6).
TAIL_FRAC = 1.0 / 3.0


def read_result(job_dir: Path) -> dict[str, Any] | None:
    """The finished result in ``job_dir``, or None when there is none (or it is unreadable)."""
    path = job_dir / RESULT_JSON
    try:
        doc: dict[str, Any] = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return doc if doc.get("status") == "done" else None


def note_attempt(folder: Path) -> int:
    """Append this attempt (time, host, pid) to ``folder/attempts.jsonl``; returns its number (1-based)."""
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / ATTEMPTS
    line = json.dumps({"at": datetime.now(UTC).isoformat(), "host": socket.gethostname(), "pid": os.getpid()})
    with path.open("a") as f:
        f.write(line + "\n")
    return count_attempts(folder)


def count_attempts(folder: Path) -> int:
    try:
        return sum(1 for line in (folder / ATTEMPTS).read_text().splitlines() if line.strip())
    except OSError:
        return 0


# ---------------------------------------------------------------- environments


def build_envs(
    job: Job, data_dir: str | Path | None = None, emulator_dir: str | Path | None = None
) -> tuple[Any, Any]:
    """The training and evaluation environments of ``job``, as ``wetwell train`` builds them.

    :func:`wetwell.stages.build_envs`: ``toy`` on the job's station; ``emulator`` / ``pipeline``
    over ``data_dir`` and ``emulator_dir`` (the job's own folders unless a preparation gave them).
    """
    from wetwell.stages import build_envs as build

    if job.source == "toy":
        return build(job.ppo, toy=True, station=job.station)
    data = data_dir or job.config.get("data")
    model = emulator_dir or job.config.get("emulator")
    if data is None or model is None:
        raise ConfigError(f"job {job.label!r}: no data/emulator folders (source {job.source!r})")
    options = dict(job.config["env_options"])
    inputs = options.pop("forecast_inputs", None)
    if inputs is not None:  # another form of the forecast block (wetwell.sweep.inputs)
        from wetwell.emulator.episodes import read_forecasts
        from wetwell.sweep.inputs import forecast_input_layout

        if job.config["forecasts"] != "probabilistic":
            raise ConfigError(
                f"job {job.label!r}: env_options.forecast_inputs={inputs!r} needs forecasts: probabilistic, "
                f"the job has {job.config['forecasts']!r}"
            )
        _, horizon = read_forecasts(data, options.get("horizon"))
        options["horizon"] = horizon
        options["layout"] = forecast_input_layout(job.station, horizon, inputs)
    return build(
        job.ppo,
        station=job.station,
        data_dir=data,
        emulator_dir=model,
        forecasts=job.config["forecasts"],
        **options,
    )


def rules_point(data_dir: str | Path, emulator_dir: str | Path, station: Station) -> dict[str, float]:
    """Today's rule control on the emulator over the test episodes: alarm records, energy [kWh].

    Read from the emulator's fit report (``emulator.json`` → ``rules_vs_record.emulator``) when it
    has one; otherwise run :func:`wetwell.emulator.checks.rules_vs_record` (seconds).
    """
    from wetwell.emulator.model import SCORES_JSON

    try:
        scores = json.loads((Path(emulator_dir) / SCORES_JSON).read_text())
        emu = scores["rules_vs_record"]["emulator"]
        return {"alarms": float(emu["alarm_records"]), "energy_kwh": float(emu["energy_kwh"])}
    except (OSError, ValueError, KeyError, TypeError):
        pass
    from wetwell.emulator.checks import rules_vs_record
    from wetwell.emulator.episodes import load_bank
    from wetwell.emulator.model import load_emulator

    emulator = load_emulator(emulator_dir, station)
    emu = rules_vs_record(emulator, load_bank(data_dir, station, "none").select("test"))["emulator"]
    return {"alarms": float(emu["alarm_records"]), "energy_kwh": float(emu["energy_kwh"])}


# ---------------------------------------------------------------- the fleet's stages


def prepare_station(prepare: dict[str, Any], folder: str | Path, need_forecasts: bool) -> dict[str, str]:
    """Run the pipeline stages of one station into ``folder``; returns its ``data``/``emulator`` paths.

    ``prepare``: ``Job.config["prepare"]`` (station file, overrides, :class:`PipelineSpec` fields).
    The stages are :func:`wetwell.stages.prepare_station`'s: those marked done in ``folder`` are
    skipped. Forecasts are fitted only when ``need_forecasts`` (``data/forecasts.parquet``),
    one core per job unless the spec says otherwise (sweep jobs run side by side on Ray).
    """
    from wetwell.stages import prepare_station as run_stages
    from wetwell.sweep.spec import load_station_with

    root = Path(folder)
    note_attempt(root)
    st_cfg, pl = prepare["station"], prepare["pipeline"]
    station = load_station_with(Path(st_cfg["path"]), st_cfg["overrides"], str(root))
    run_stages(
        root,
        station,
        days=float(pl.get("days") or 0.0),  # unused when a history is given
        seed=int(pl.get("sim_seed") or 0),
        history=pl.get("history") or None,
        ingest_options={"seed": 0, **pl["ingest"]},
        forecast_options={"n_jobs": 1, **pl["forecast"]} if need_forecasts else None,
        emulator_options=pl["emulator"],
    )
    return {"data": str(root / "data"), "emulator": str(root / "emulator"), "station": station.name}


# ---------------------------------------------------------------- one job


def _quartiles(values: np.ndarray) -> list[float]:
    v = values[np.isfinite(values)]
    return [math.nan] * 3 if v.size == 0 else [float(x) for x in np.percentile(v, [25, 50, 75])]


def tail_quartiles(curves_csv: Path, iterations: int) -> dict[str, float]:
    """Quartiles of the deterministic evaluations in the last :data:`TAIL_FRAC` of the run."""
    import pandas as pd

    c = pd.read_csv(curves_csv)
    tail = c[c["iteration"] > iterations * (1.0 - TAIL_FRAC)]
    out: dict[str, float] = {"tail_evals": int(tail["eval_alarms"].notna().sum())}
    for col, name in (("eval_alarms", "alarms"), ("eval_energy_kwh", "energy_kwh")):
        q25, q50, q75 = _quartiles(tail[col].to_numpy(dtype=float))
        out |= {f"{name}_q25": q25, f"{name}_q50": q50, f"{name}_q75": q75}
    return out


def mpc_controller(job: Job, emulator: Any) -> Any:
    """The job's :class:`~wetwell.control.mpc.ModelPredictiveController`, planning on ``emulator``
    under the station file's motor limits."""
    from wetwell.control.mpc import ModelPredictiveController
    from wetwell.emulator.plant import EmulatorStepModel

    m = job.config["mpc"]
    return ModelPredictiveController(
        EmulatorStepModel(emulator),
        horizon_steps=m["horizon_steps"],
        uncertainty=m["uncertainty"],
        alarm_margin_m=m["alarm_margin_m"],
        replan_every_steps=m["replan_every_steps"],
        start_cost_kwh=m["start_cost_kwh"],
        limits_station=job.station,
    )


def controller_evaluation(
    make: Any,
    data_dir: str | Path,
    emulator_dir: str | Path,
    station: Station,
    forecasts: str,
    prices: bool = False,
) -> dict[str, Any]:
    """A controller (``make(emulator)`` builds it) on the emulator over the test episodes of
    ``data_dir``, each from its recorded level with its recorded intake and pumps online, seeing
    the ``forecasts`` variant — the episodes and steps the PPO jobs' evaluation environment runs.

    ``prices``: the controller's observations carry each step's prices as known then, over the
    forecast's horizon (:func:`wetwell.evaluate.scenarios.episode_prices`, as in the evaluation). Returns the ``eval`` figures of a result
    (alarm records and entries into alarm by :mod:`wetwell.alarm`, energy [kWh], steps, level
    mean and spread; ``reward`` NaN: no PPO reward applies; with a tariff, ``cost`` — the energy
    of each step at its price [currency]) and, for MPC, the CPU time of its plans.
    """

    from wetwell.alarm import above_alarm
    from wetwell.control.mpc import ModelPredictiveController
    from wetwell.emulator.model import load_emulator
    from wetwell.emulator.plant import EmulatorPlant
    from wetwell.evaluate.scenarios import episode_prices, load_test_episodes, run_episode
    from wetwell.tariff import PriceBook, energy_cost

    emulator = load_emulator(emulator_dir, station)
    variant = None if forecasts == "none" else forecasts
    episodes = load_test_episodes(data_dir, station, [variant] if variant else [])
    ctl = make(emulator)
    book = PriceBook.of(station.tariff) if station.tariff is not None else None
    levels, energy, events, solve, cost = [], 0.0, 0, [], 0.0
    for ep in episodes:
        seen = None
        if prices:
            assert book is not None, "mpc.prices needs a tariff (checked when the job is resolved)"
            ahead = max((f.shape[-1] for f in ep.forecasts.values()), default=0)
            seen = episode_prices(station, ep, ahead, book)
        res = run_episode(EmulatorPlant(emulator), ctl, ep, variant, estimates_spill=False, prices=seen)
        if book is not None:
            cost += energy_cost(
                res.energy_kwh, book.step_prices(ep.timestamp[: res.energy_kwh.size], station.step_s)
            )
        above = above_alarm(res.level_m, station.levels)
        levels.append(res.level_m[1:])
        energy += float(res.energy_kwh.sum())
        events += int(np.count_nonzero(above[1:] & ~above[:-1]))
        if isinstance(ctl, ModelPredictiveController):
            solve.extend(ctl.solve_cpu_s)
    lv = np.concatenate(levels)
    out: dict[str, Any] = {
        "reward": math.nan,
        "alarms": float(np.count_nonzero(above_alarm(lv, station.levels))),
        "alarm_events": float(events),
        "energy_kwh": energy,
        "steps": int(lv.size),
        "level_mean_m": float(lv.mean()),
        "level_std_m": float(lv.std()),
        "episodes": len(episodes),
    }
    if book is not None:
        out["cost"] = cost
    if solve:
        c = np.asarray(solve)
        out |= {"plans": int(c.size), "solve_cpu_ms_p50": float(np.median(c) * 1e3)}
        out["solve_cpu_ms_p99"] = float(np.quantile(c, 0.99) * 1e3)
    return out


def run_mpc_job(job: Job, folder: Path, data: str | Path, model: str | Path) -> dict[str, Any]:
    """The ``eval`` figures of an MPC job (:func:`controller_evaluation` of :func:`mpc_controller`)."""
    return controller_evaluation(
        lambda emulator: mpc_controller(job, emulator),
        data,
        model,
        job.station,
        job.config["forecasts"],
        prices=bool(job.config["mpc"].get("prices", False)),
    )


def run_job(job: Job, job_dir: str | Path, prepared: dict[str, str] | None = None) -> dict[str, Any]:
    """Train and evaluate ``job`` in ``job_dir``; write and return its result (``status: done``).

    A run that left a checkpoint in ``job_dir/run`` (an earlier attempt whose worker died) is
    resumed from it. A :class:`WetwellError` (bad config or data — the same on every attempt) is returned as a
    ``status: failed`` record instead of raised, so it is reported without retries; any other
    exception propagates and the runner retries it.
    """
    folder = Path(job_dir)
    attempt = note_attempt(folder)
    write_json_atomic(folder / "job.json", {"job_id": job.job_id, "label": job.label, "config": job.config})
    t0 = time.perf_counter()
    try:
        data = prepared["data"] if prepared else None
        model = prepared["emulator"] if prepared else None
        if job.controller == "mpc":
            return _finish_mpc_job(
                job, folder, data or job.config["data"], model or job.config["emulator"], attempt, t0
            )
        env, eval_env = build_envs(job, data, model)
        # A retried job (its worker died) continues from its last checkpoint, bit-identically.
        resume = (folder / "run" / "checkpoint.pkl").is_file()
        result = train(env, eval_env, job.ppo, folder / "run", progress=False, resume=resume)
        evaluation = final_evaluation(eval_env, result.policy_dir, job.station)
        rules = None
        if job.source != "toy":
            rules = rules_point(data or job.config["data"], model or job.config["emulator"], job.station)
    except WetwellError as err:
        return {
            "status": "failed",
            "job_id": job.job_id,
            "label": job.label,
            "error": f"{type(err).__name__}: {err}",
            "retryable": False,
            "attempts": attempt,
        }
    doc = {
        **_result_head(job, "ppo"),
        "forecasts": job.config["forecasts"] if job.source != "toy" else "toy",
        "seed": job.ppo.seed,
        "c1": job.ppo.reward.c1,
        "c2": job.ppo.reward.c2,
        "eval": evaluation,
        "tail": tail_quartiles(result.curves_csv, result.iterations),
        "rules": rules,
        "train": {
            "iterations": result.iterations,
            "env_steps": result.env_steps,
            "wall_s": result.wall_s,
            "cpu_s": result.cpu_s,
            "steps_per_s": result.steps_per_s,
        },
        "job_wall_s": time.perf_counter() - t0,
        "resumed": resume,
        **_result_tail(attempt),
        "run_dir": str(folder / "run"),
    }
    write_json_atomic(folder / RESULT_JSON, doc)
    return doc


def _result_head(job: Job, controller: str) -> dict[str, Any]:
    """The first keys of every finished job's ``result.json``: what ran, on which station."""
    return {
        "status": "done",
        "job_id": job.job_id,
        "label": job.label,
        "axes": job.axes,
        "station": job.station.name,
        "source": job.source,
        "controller": controller,
    }


def _result_tail(attempt: int) -> dict[str, Any]:
    """Where and when a job finished, and on which attempt."""
    return {
        "attempts": attempt,
        "host": socket.gethostname(),
        "pid": os.getpid(),
        "finished_at": datetime.now(UTC).isoformat(),
    }


def _finish_mpc_job(
    job: Job, folder: Path, data: str | Path, model: str | Path, attempt: int, t0: float
) -> dict[str, Any]:
    """Evaluate an MPC job and write its ``result.json`` (the PPO result's keys; no training)."""
    t_cpu = time.process_time()
    evaluation = run_mpc_job(job, folder, data, model)
    wall, cpu = time.perf_counter() - t0, time.process_time() - t_cpu
    doc = {
        **_result_head(job, "mpc"),
        "mpc": job.config["mpc"],
        "forecasts": job.config["forecasts"],
        "seed": None,
        "c1": math.nan,
        "c2": math.nan,
        "eval": evaluation,
        "tail": None,
        "rules": rules_point(data, model, job.station),
        "train": {"iterations": 0, "env_steps": 0, "wall_s": wall, "cpu_s": cpu, "steps_per_s": math.nan},
        "job_wall_s": wall,
        "resumed": False,
        **_result_tail(attempt),
        "run_dir": None,
    }
    write_json_atomic(folder / RESULT_JSON, doc)
    return doc


def final_evaluation(eval_env: Any, policy_dir: Path, station: Station) -> dict[str, float]:
    """The saved policy's deterministic pass over the test episodes (with level and event figures
    where the environment gives them)."""
    from wetwell.control.ppo.policy import load_policy

    policy = load_policy(policy_dir, station, eval_env.obs_names)
    detail = getattr(eval_env, "evaluate_detail", None)
    if detail is not None:
        d = detail(policy.act)
        keys = ("reward", "alarms", "alarm_events", "energy_kwh", "steps", "level_mean_m", "level_std_m")
        return {k: d[k] for k in keys}
    s = eval_env.evaluate(policy.act)
    return {"reward": s.reward, "alarms": s.alarms, "energy_kwh": s.energy_kwh, "steps": s.steps}
