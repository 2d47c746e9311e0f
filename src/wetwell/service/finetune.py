"""Continuous learning from the transition log: refit, continue training, promote or keep.

``wetwell control finetune --log LOG --policy POLICY --emulator MODEL_DIR --out OUT``:

1. **Record.** The log's raw reads (``raw_json``) become a SCADA record in the canonical
   schema (``timestamp``, ``level_m``, ``inflow_m3h``, ``outflow_m3h``, per pump
   ``pumpN_power_kw``, ``pumpN_freq_hz``, ``pumpN_online``) through the tag map's unit
   conversion; a reading that was bad or invalid at run time is NaN, never the held value.
   Rows are placed on the control grid, ``step × step_s`` after the log's first time: the
   service runs one step per station step, and under a speed-up the wall clock is compressed.
   Each restart (a new ``runs`` row) adds a gap longer than ``scada.gap_tolerance_s``, so no
   episode bridges a time the service was not running. With ``history`` the older record
   (same schema) is put in front.
2. **Refit.** The record is ingested (chronological split: the last part held out) and the
   emulator refitted on it by :func:`wetwell.emulator.fit.fit_emulator`. ``MODEL_DIR`` is only
   used to check the station; the refit replaces its models, it does not update them.
3. **Continue PPO** from the running policy's weights (``train(..., init_policy=...)``) with its
   own training config, at the learning rate its schedule ended on, on the train episodes; a
   policy trained under the deployed supervisor (``policy.json`` → ``supervisor``, from
   ``wetwell train --supervised``) continues under the same limits, and is judged under them.
4. **Promote** iff, on the held-out episodes of the refitted emulator, the new policy has fewer
   alarm records, or as many and no more energy [kWh] (:func:`promotion_decision`).

``OUT/promotion.json`` is always written (both figures, decision, reason); ``OUT/policy/`` only
on promotion, so ``wetwell control run --policy OUT`` runs the promoted policy.
"""

from __future__ import annotations

import json
import math
import sqlite3
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from wetwell.config import Station
from wetwell.control.ppo.policy import load_policy, policy_folder
from wetwell.control.ppo.protocol import EvalStats
from wetwell.emulator.env import make_batched_env, make_eval_env
from wetwell.emulator.model import load_emulator
from wetwell.errors import ConfigError, DataError
from wetwell.observation import variant_of
from wetwell.service.log import SCHEMA, utc_iso
from wetwell.service.tags import TagMap

DECISION_JSON = "promotion.json"
MIN_DAYS = 7.0  # *ours*: a week of complete steps before anything is refitted


@dataclass(frozen=True)
class FinetuneResult:
    out_dir: Path
    promoted: bool
    decision: dict[str, Any]
    policy_dir: Path | None


def promotion_decision(old: EvalStats, new: EvalStats) -> tuple[bool, str]:
    """Alarms first, then energy: promote iff fewer alarm records, or as many and ≤ energy [kWh]."""
    if new.alarms < old.alarms:
        return True, f"fewer alarm records ({new.alarms:g} < {old.alarms:g})"
    if new.alarms > old.alarms:
        return False, f"more alarm records ({new.alarms:g} > {old.alarms:g})"
    if new.energy_kwh <= old.energy_kwh:
        return (
            True,
            f"same alarm records ({new.alarms:g}), energy {new.energy_kwh:.1f} ≤ {old.energy_kwh:.1f} kWh",
        )
    return (
        False,
        f"same alarm records ({new.alarms:g}), energy {new.energy_kwh:.1f} > {old.energy_kwh:.1f} kWh",
    )


def log_record(log_path: str | Path, station: Station, tagmap: TagMap) -> pd.DataFrame:
    """The log's raw reads as a canonical SCADA record (see the module docstring, step 1)."""
    path = Path(log_path)
    if not path.is_file():
        raise DataError(f"{path}: transition log not found; give the --log of `wetwell control run`")
    db = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
    try:
        rows = db.execute("SELECT step, run_id, time_utc, raw_json FROM transitions ORDER BY step").fetchall()
    except sqlite3.DatabaseError as err:
        raise DataError(f"{path}: not a wetwell transition log ({err})") from None
    finally:
        db.close()
    if not rows:
        raise DataError(f"{path}: the transitions table is empty; run `wetwell control run` first")
    values = {c: np.full(len(rows), np.nan) for c in station.canonical_columns}
    run_ids = np.empty(len(rows), dtype=np.int64)
    steps = np.empty(len(rows), dtype=np.int64)
    for k, (step, run_id, _, raw_json) in enumerate(rows):
        steps[k], run_ids[k] = step, run_id
        raw: dict[str, Any] = json.loads(raw_json)
        for c in values:
            r = raw.get(c)
            if r is not None and r.get("good", False) and "invalid" not in r and c in tagmap.reads:
                values[c][k] = tagmap.to_canonical(c, r.get("value"))
        for i in range(station.n_pumps):  # a tripped pump counts as offline, as at run time
            alarm = raw.get(f"pump{i + 1}_alarm")
            if alarm is not None and alarm.get("good") and alarm.get("value") is True:
                values[station.pump_columns(i)[2]][k] = 0.0
    restarts = np.concatenate([[0], np.cumsum(np.diff(run_ids) != 0)])
    offset_s = steps.astype(float) * station.step_s + restarts * (
        station.scada.gap_tolerance_s + station.step_s
    )
    t0 = pd.Timestamp(rows[0][2]).tz_convert("UTC")
    return pd.DataFrame({"timestamp": t0 + pd.to_timedelta(offset_s, unit="s"), **values})


def trajectory_record(traj: pd.DataFrame, station: Station, start: str | pd.Timestamp) -> pd.DataFrame:
    """A canonical record from :func:`~wetwell.station.simulate.run_closed_loop`'s per-step frame."""
    t0 = pd.Timestamp(start)
    t0 = t0.tz_localize("UTC") if t0.tzinfo is None else t0.tz_convert("UTC")
    frame = traj.reset_index(drop=True)
    ts = t0 + pd.to_timedelta((np.arange(len(frame)) + 1) * station.step_s, unit="s")
    return pd.concat([pd.DataFrame({"timestamp": ts}), frame[list(station.canonical_columns)]], axis=1)


def write_service_log(
    path: str | Path, record: pd.DataFrame, station: Station, policy: str = "rules"
) -> Path:
    """Write ``record`` as the control service logs it (raw reads, canonical units), in ONE transaction.

    For the virtual station's tag map (canonical units); demonstrations and tests use it to
    produce months of log without months of OPC UA traffic. An existing file is replaced.
    """
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    p.unlink(missing_ok=True)  # a fresh log each time: these logs are made, not resumed
    db = sqlite3.connect(str(p))
    try:
        db.executescript(SCHEMA)
        db.execute("INSERT OR IGNORE INTO meta(key, value) VALUES ('schema_version', '1')")
        epoch = pd.Timestamp(0, tz="UTC")
        t_s = (pd.to_datetime(record["timestamp"], utc=True) - epoch).dt.total_seconds().to_numpy()
        db.execute(
            "INSERT INTO runs(started_utc, first_step, policy, shadow, endpoint, config_json) "
            "VALUES (?, 0, ?, 0, 'simulated', '{}')",
            (utc_iso(float(t_s[0])), policy),
        )
        cols = [c for c in record.columns if c != "timestamp"]
        arr = record[cols].to_numpy(dtype=float)
        online_cols = {station.pump_columns(i)[2] for i in range(station.n_pumps)}
        rows = []
        for k in range(len(record)):
            raw = {
                c: {
                    "value": (bool(arr[k, j] > 0) if c in online_cols else float(arr[k, j]))
                    if math.isfinite(arr[k, j])
                    else None,
                    "source_time_s": float(t_s[k]),
                    "good": math.isfinite(arr[k, j]),
                }
                for j, c in enumerate(cols)
            }
            rows.append((k, 1, utc_iso(float(t_s[k])), json.dumps(raw), "{}", 0, 0, ""))
        db.executemany(
            "INSERT INTO transitions(step, run_id, time_utc, raw_json, state_json, wrote, fallback, reason) "
            "VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
            rows,
        )
        db.commit()
    finally:
        db.close()
    return p


def finetune(
    log: str | Path,
    policy: str | Path,
    emulator_dir: str | Path,
    out: str | Path,
    station: Station,
    tagmap: TagMap,
    *,
    history: str | Path | None = None,
    iterations: int = 50,
    seed: int = 0,
    min_days: float = MIN_DAYS,
    progress: Callable[[str], None] | None = None,
) -> FinetuneResult:
    """Refit, continue training, decide; see the module docstring. Writes ``out``."""
    from wetwell.control.ppo.train import PPOConfig, train
    from wetwell.data.ingest import ingest
    from wetwell.emulator.fit import fit_emulator

    say = progress or (lambda _msg: None)
    out_dir = Path(out)
    pol_path = policy_folder(policy)
    running = load_policy(pol_path, station=station)
    variant, horizon = variant_of(running.meta.obs_names)
    if variant == "probabilistic":
        raise ConfigError(
            f"{pol_path}: the policy takes probabilistic intake forecasts; fine-tuning needs forecasts of the "
            "logged period (`wetwell forecast fit`), which this version does not produce. Fine-tune a policy "
            "trained with --forecasts none or perfect"
        )
    load_emulator(emulator_dir, station)  # the running emulator must be this station's

    say("reading the transition log")
    record = log_record(log, station, tagmap)
    complete = int(record[list(station.canonical_columns)].notna().all(axis=1).sum())
    min_steps = int(math.ceil(min_days * 86400.0 / station.step_s))
    if complete < min_steps:
        raise DataError(
            f"{log}: {complete} logged steps with every read valid ({complete * station.step_s / 86400:.2f} days); "
            f"fine-tuning needs at least {min_steps} ({min_days:g} days at step_s={station.step_s:g} s). "
            "Let the service log longer, or lower --min-days"
        )
    if history is not None:
        hist = _read_record(Path(history), station)
        record = pd.concat([hist, record], ignore_index=True)
    out_dir.mkdir(parents=True, exist_ok=True)
    rec_path = out_dir / "record.parquet"
    record.to_parquet(rec_path, index=False)

    say("ingesting the record")
    data_dir = out_dir / "data"
    ingest(rec_path, station, data_dir, overwrite=True)
    say("refitting the emulator")
    fit = fit_emulator(data_dir, station, out_dir / "emulator", checks=False, progress=say)
    model_dir = out_dir / "emulator"

    base = PPOConfig.validated(dict(running.meta.config), f"{pol_path}/policy.json config")
    cfg = PPOConfig.validated(
        {
            **base.model_dump(mode="json"),
            "iterations": iterations,
            "learning_rate": base.learning_rate * base.lr_final_frac,
            "lr_final_frac": 1.0,
            "seed": seed,
            "checkpoint_every": iterations,
        },
        "finetune",
    )
    # a policy trained under the deployed supervisor (policy.json "supervisor") keeps training,
    # and is judged, under the same limits
    supervisor = json.loads((pol_path / "policy.json").read_text()).get("supervisor")
    common: dict[str, Any] = dict(
        data_dir=data_dir,
        emulator_dir=model_dir,
        forecasts=variant,
        station=station,
        horizon=horizon or None,
        supervisor=supervisor,
        **cfg.reward.model_dump(),
    )
    env = make_batched_env(n_envs=cfg.n_envs, seed=cfg.seed, **common)
    eval_env = make_eval_env(**common)
    say(f"continuing PPO for {iterations} iterations")
    result = train(env, None, cfg, out_dir / "train", progress=False, init_policy=pol_path)

    say("evaluating both policies on the held-out episodes")
    candidate = load_policy(result.policy_dir, station=station)
    old = eval_env.evaluate(running.act)
    new = eval_env.evaluate(candidate.act)
    promoted, reason = promotion_decision(old, new)
    policy_dir = None
    if promoted:
        import shutil

        policy_dir = out_dir / "policy"
        if policy_dir.exists():
            shutil.rmtree(policy_dir)
        shutil.copytree(result.policy_dir, policy_dir)
    decision: dict[str, Any] = {
        "promoted": promoted,
        "reason": reason,
        "rule": "promote iff new.alarms < old.alarms, or equal and new.energy_kwh <= old.energy_kwh",
        "running": {"policy": str(pol_path), **_stats(old)},
        "candidate": {"policy": str(result.policy_dir), **_stats(new)},
        "held_out_episodes": int(eval_env.bank.n_episodes),
        "supervised": supervisor is not None,
        "log": str(log),
        "log_steps_complete": complete,
        "history": None if history is None else str(history),
        "emulator_refit": str(model_dir),
        "emulator_scores": {k: v for k, v in fit.scores.items() if isinstance(v, int | float | str)},
        "ppo": {
            "iterations": result.iterations,
            "learning_rate": cfg.learning_rate,
            "env_steps": result.env_steps,
        },
        "written_policy": None if policy_dir is None else str(policy_dir),
    }
    (out_dir / DECISION_JSON).write_text(json.dumps(decision, indent=2) + "\n")
    return FinetuneResult(out_dir, promoted, decision, policy_dir)


def _stats(s: EvalStats) -> dict[str, float]:
    return {
        "alarms": float(s.alarms),
        "energy_kwh": float(s.energy_kwh),
        "reward": float(s.reward),
        "steps": float(s.steps),
    }


def _read_record(path: Path, station: Station) -> pd.DataFrame:
    """An older record in the canonical schema (Parquet or CSV), to put in front of the log's."""
    if not path.is_file():
        raise DataError(f"{path}: history record not found")
    frame = pd.read_parquet(path) if path.suffix.lower() in {".parquet", ".pq"} else pd.read_csv(path)
    cols = ["timestamp", *station.canonical_columns]
    missing = [c for c in cols if c not in frame.columns]
    if missing:
        raise DataError(
            f"{path}: history lacks canonical columns {missing}; give a record in the canonical schema "
            "(docs/architecture.md), e.g. the output of `wetwell simulate`"
        )
    frame = frame[cols].copy()
    frame["timestamp"] = pd.to_datetime(frame["timestamp"], utc=True)
    return frame
