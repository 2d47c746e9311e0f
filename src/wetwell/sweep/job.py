"""What one sweep job does, on whichever Ray worker runs it: prepare, train, evaluate, record.

* :func:`prepare_station` — the shared stages of a ``pipeline`` job, once per station:
  history (given, or simulated) → ingest → forecast fit → emulator fit, into
  ``DIR/stations/<name>-<id>/`` with a marker per finished stage, so a re-run redoes only what
  is missing.
* :func:`run_job` — build the training and evaluation environments (:func:`build_envs`),
  train (:func:`wetwell.control.ppo.train.train`), evaluate the final policy on the test
  episodes, and write ``DIR/jobs/<id>/result.json`` atomically.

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
        "status": "done",
        "job_id": job.job_id,
        "label": job.label,
        "axes": job.axes,
        "station": job.station.name,
        "source": job.source,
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
        "attempts": attempt,
        "host": socket.gethostname(),
        "pid": os.getpid(),
        "finished_at": datetime.now(UTC).isoformat(),
        "run_dir": str(folder / "run"),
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
