"""The main job: the whole chain on one station, laid out as the stages' own commands write it.

``DIR/history.parquet`` (+ ``.summary.json``) → ``DIR/data/`` (ingest) → ``DIR/forecast/``
(models, ``forecast.json``) and ``DIR/data/forecasts.parquet`` → ``DIR/emulator/`` →
``DIR/runs/{none,probabilistic,perfect}/`` → ``DIR/report/`` (``evaluation.json``,
``index.html``). Every stage is called as a function, so the demo and the stage commands
cannot drift apart.
"""

from __future__ import annotations

import json
import shutil
import time
from pathlib import Path
from typing import Any

from rich.console import Console

from wetwell.config import Station, default_station_path, load_station

#: Default budget: enough training for the agents to pass the rules on a 2-core machine in
#: well under 30 minutes for the whole chain (docs/evaluation.md has the timings).
DEMO_DAYS = 150.0
DEMO_ITERATIONS = 2000
FULL_DAYS = 365.0
FULL_ITERATIONS = 15_000
#: The demo's training overrides of the paper's Appendix B (``--full`` uses Appendix B as it
#: is). A larger step size, annealed further (5e-4 → 1e-5 instead of 1.5e-4 → 1.5e-5), because
#: the demo runs 2,000 iterations rather than 15,000, and a heavier energy weight c2 = 4 (the paper: 0.4,
#: its "energy" trade-off 1 against c1 = 0.5): with the paper's weight the energy term is
#: ~1 % of the reward, and at this budget the agents learned to stay in the band but not to
#: save; and a price of 0.5 per pump start (ours; the paper's reward has none), without which
#: the agents started pumps 70–200 times a day against the rules' 3 (docs/ppo.md, "Reward
#: weight and step size at the demo's budget", has the runs).
DEMO_TRAINING: dict[str, Any] = {
    "learning_rate": 5e-4,
    "lr_final_frac": 0.02,
    "reward.c2": 4.0,
    "reward.start_cost": 0.5,
}
#: What ``--full`` is: the paper's configuration as written, run for comparison. It does not
#: reproduce the paper's result here (issue 23; docs/ppo.md, "Appendix B here").
FULL_TITLE = "the paper's Appendix B as written, for comparison (not the demo's training; docs/ppo.md)"


def _stage(console: Console, title: str) -> float:
    console.rule(f"[bold]{title}")
    return time.perf_counter()


def run_demo(
    out: str | Path,
    station: str | Path | Station | None = None,
    *,
    days: float | None = None,
    budget: float = 1.0,
    seed: int = 0,
    full: bool = False,
    forecast_trials: int | None = None,
    supervised: bool | None = None,
    console: Console | None = None,
) -> dict[str, Any]:
    """Simulate → ingest → forecast → emulate → train three agents → evaluate; returns evaluation.json.

    ``supervised`` (default: True, and False with ``full``): the agents train under the deployed
    supervisor's limits (:func:`~wetwell.evaluate.evaluate.deployed_limits`, the built-in tag
    map's ``safety:``), as ``wetwell train --supervised`` does, so what is evaluated and served
    is what was trained (docs/ppo.md, "Training under the supervisor").
    """
    from wetwell.control.ppo.train import PPOConfig, train
    from wetwell.evaluate.evaluate import deployed_limits, evaluate
    from wetwell.stages import build_envs, prepare_station

    con = console or Console()
    root = Path(out)
    st = station if isinstance(station, Station) else load_station(station or default_station_path())
    days = days if days is not None else (FULL_DAYS if full else DEMO_DAYS)
    iterations = max(1, int(round((FULL_ITERATIONS if full else DEMO_ITERATIONS) * budget)))
    supervised = (not full) if supervised is None else supervised
    limits = deployed_limits(st)[0] if supervised else None
    timings: dict[str, float] = {}
    if root.exists():  # a demo starts afresh (prepare_station clears its own stages)
        for sub in ("runs", "report"):
            shutil.rmtree(root / sub, ignore_errors=True)

    con.rule(
        f"[bold]1–4/6 virtual station ({days:g} days under today's rules) → ingest → forecasts → emulator"
    )
    stages = prepare_station(
        root,
        st,
        days=days,
        seed=seed,
        forecast_options={
            "trials": forecast_trials if forecast_trials is not None else (8 if full else 0),
            # The default budget caps GBT's training rows per lead (a random subsample); --full uses all.
            "max_rows_gbt": None if full else 40_000,
            "progress": con.log,
        },
        forecast_report=True,
        emulator_options={"progress": con.log},
        fresh=True,
        progress=con.log,
    )
    timings.update({stage: float(info["seconds"]) for stage, info in stages.items()})

    t = _stage(
        con,
        f"5/6 PPO: three agents × {iterations:,} iterations"
        + (", under the supervisor" if supervised else "")
        + (f", {FULL_TITLE}" if full else ""),
    )
    run_dirs = []
    for variant in ("none", "probabilistic", "perfect"):
        cfg = PPOConfig.validated(
            {
                **({} if full else DEMO_TRAINING),
                "iterations": iterations,
                "seed": seed,
                "eval_every": max(1, iterations // 40),
            },
            "demo",
        )
        env, eval_env = build_envs(
            cfg,
            data_dir=root / "data",
            emulator_dir=root / "emulator",
            forecasts=variant,
            supervisor=limits,
        )
        con.log(f"training the agent with forecasts = {variant}")
        train(env, eval_env, cfg, root / "runs" / variant, progress=True)
        run_dirs.append(root / "runs" / variant)
    timings["train"] = time.perf_counter() - t

    t = _stage(con, "6/6 evaluation on the emulator and on the physics")
    doc = evaluate(root / "data", root / "emulator", run_dirs, root / "report", st, progress=None)
    timings["evaluate"] = time.perf_counter() - t
    timings["total"] = sum(timings.values())
    doc["demo"] = {
        "days": days,
        "iterations_per_agent": iterations,
        "seed": seed,
        "training": FULL_TITLE if full else "the demo's: Appendix B with the overrides in training_overrides",
        "training_overrides": {} if full else dict(DEMO_TRAINING),
        "supervised": None if limits is None else limits.model_dump(mode="json"),
        "seconds": timings,
    }
    (root / "report" / "evaluation.json").write_text(json.dumps(doc, indent=2, default=float) + "\n")
    return doc
