"""CLI: ``wetwell train`` and ``wetwell demo``, the commands that run the stage chain.

They sit beside :mod:`wetwell.stages` (above ``control/``, ``emulator/`` and ``evaluate/``),
so no stage imports back up the layers to reach them.
"""

from __future__ import annotations

import json
from enum import StrEnum
from pathlib import Path
from typing import Any

import typer
import yaml
from rich.console import Console

from wetwell.errors import ConfigError, WetwellError


class Forecasts(StrEnum):
    none = "none"
    probabilistic = "probabilistic"
    perfect = "perfect"
    all = "all"


class Objective(StrEnum):
    energy = "energy"
    cost = "cost"


def train_layout(
    emulator_dir: Path, data_dir: Path, variant: str, clock: bool, price_steps: int | None
) -> Any | None:
    """The observation layout ``--clock`` / ``--price-steps`` ask for (None: the standard one).

    :meth:`wetwell.observation.ObsLayout.standard` of the emulator's station, with the
    forecast horizon the episode bank will have (the file's for ``probabilistic``).
    """
    if not clock and price_steps is None:
        return None
    from wetwell.emulator.episodes import DEFAULT_HORIZON, read_forecasts
    from wetwell.emulator.model import load_emulator
    from wetwell.observation import ObsLayout

    station = load_emulator(emulator_dir).station
    horizon = {"none": 0, "perfect": DEFAULT_HORIZON}.get(variant)
    if horizon is None:
        horizon = read_forecasts(data_dir)[1]
    return ObsLayout.standard(station, variant, horizon, clock=clock, price_steps=price_steps)


def _parse_sets(sets: list[str]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for item in sets:
        if "=" not in item:
            raise ConfigError(
                f"--set {item!r}: expected KEY=VALUE, e.g. --set epochs=4 or --set reward.c2=0.5"
            )
        key, raw = item.split("=", 1)
        out[key.strip()] = yaml.safe_load(raw)  # "4" → 4, "null" → None, "[64, 64]" → list
    return out


def register(app: typer.Typer) -> None:
    """Add this stage's commands to ``app``."""

    @app.command("train")
    def train_cmd(
        out: Path = typer.Option(..., "--out", help="run folder: curves, checkpoints, policy/"),
        data: Path | None = typer.Option(None, "--data", help="ingest output folder (episodes, forecasts)"),
        emulator: Path | None = typer.Option(None, "--emulator", help="fitted emulator folder"),
        forecasts: Forecasts = typer.Option(
            Forecasts.probabilistic, "--forecasts", help="state variant; all = one run each"
        ),
        config: Path | None = typer.Option(
            None, "--config", help="YAML file of PPOConfig fields (docs/ppo.md)"
        ),
        sets: list[str] = typer.Option([], "--set", help="override a config field, KEY=VALUE (repeatable)"),
        iterations: int | None = typer.Option(None, "--iterations", help="shortcut for --set iterations=N"),
        seed: int | None = typer.Option(None, "--seed", help="shortcut for --set seed=N"),
        resume: bool = typer.Option(False, "--resume", help="continue from RUN_DIR/checkpoint.pkl"),
        toy: bool = typer.Option(False, "--toy", help="train on the built-in toy tank (no data needed)"),
        progress: bool = typer.Option(True, "--progress/--no-progress"),
        accept_unfit: bool = typer.Option(
            False, "--accept-unfit", help="train even on an emulator its fitness checks call unfit"
        ),
        objective: Objective | None = typer.Option(
            None,
            "--objective",
            help="what the reward's power term weighs: energy (the paper) or cost at the station's tariff "
            "(shortcut for --set reward.objective=…; docs/tariffs.md)",
        ),
        clock: bool = typer.Option(
            False, "--clock", help="observe the local time of day (tod_sin, tod_cos; the tariff's zone)"
        ),
        price_steps: int | None = typer.Option(
            None,
            "--price-steps",
            min=0,
            help="observe the energy price of this step and the next P as published (price_k0 … price_kP)",
        ),
        supervised: bool = typer.Option(
            False,
            "--supervised",
            help="train under the deployed supervisor: the tag map's safety: limits shape every action "
            "(rate limit, level guards) as in service (also --set supervised=true; docs/ppo.md)",
        ),
        tags: Path | None = typer.Option(
            None, "--tags", help="tag map whose safety: block --supervised reads (default: the built-in one)"
        ),
        init_policy: Path | None = typer.Option(
            None,
            "--init-policy",
            help="start from a saved policy's weights (a run's policy/ folder): one with these inputs, or "
            "a subset of them (e.g. the agent without forecasts, for one with them: the new inputs start "
            "at zero weight; docs/ppo.md)",
        ),
    ) -> None:
        """Train the PPO controller (DIGEST §6) on the learned emulator; writes RUN_DIR."""
        from wetwell.control.ppo.train import PPOConfig, train
        from wetwell.stages import build_envs

        try:
            overrides = _parse_sets(sets)
            supervised = bool(overrides.pop("supervised", supervised))
            if toy and supervised:
                raise ConfigError(
                    "--supervised trains under the deployed supervisor on the learned emulator; the toy "
                    "tank has no supervisor: drop --toy, or drop --supervised"
                )
            if tags is not None and not supervised:
                raise ConfigError(f"--tags {tags} is read only with --supervised; add --supervised")
            if iterations is not None:
                overrides["iterations"] = iterations
            if seed is not None:
                overrides["seed"] = seed
            if objective is not None:
                overrides["reward.objective"] = objective.value
            if toy and (clock or price_steps is not None):
                raise ConfigError(
                    "--clock and --price-steps need the emulator's episodes (timestamps); not --toy"
                )
            cfg = (
                PPOConfig.from_yaml(config, overrides)
                if config is not None
                else PPOConfig.validated(overrides, "--set")
            )
            variants = (
                ["none", "probabilistic", "perfect"] if forecasts is Forecasts.all else [forecasts.value]
            )
            for variant in variants:
                run_dir = out / variant if len(variants) > 1 else out
                if not toy and emulator is not None:
                    from wetwell.emulator.checks import require_fit

                    require_fit(emulator, accept_unfit)  # emulator.json → fitness (issue 15)
                options: dict[str, Any] = {}
                if not toy and emulator is not None and data is not None:
                    layout = train_layout(emulator, data, variant, clock, price_steps)
                    if layout is not None:
                        options["layout"] = layout
                limits_from = None
                if supervised and emulator is not None:
                    from wetwell.emulator.model import load_emulator
                    from wetwell.evaluate.evaluate import deployed_limits

                    # the limits as the evaluation and the service read them (the tag map's safety:)
                    options["supervisor"], limits_from = deployed_limits(
                        load_emulator(emulator).station, tags
                    )
                env, eval_env = build_envs(
                    cfg, toy=toy, data_dir=data, emulator_dir=emulator, forecasts=variant, **options
                )
                watch = None
                if not toy and getattr(getattr(env, "core", None), "emulator", None) is not None:
                    from wetwell.emulator.checks import EnvelopeWatch

                    # the training episodes' share of steps outside the emulator's envelope
                    watch = env = EnvelopeWatch(env)  # type: ignore[assignment]
                result = train(
                    env, eval_env, cfg, run_dir, progress=progress, resume=resume, init_policy=init_policy
                )
                fe = result.final_eval
                summary = {
                    "run": str(run_dir),
                    "forecasts": variant,
                    "objective": cfg.reward.objective,
                    "time_features": [n for n in env.obs_names if n.startswith(("tod_", "price_k"))],
                    "iterations": result.iterations,
                    "env_steps": result.env_steps,
                    "steps_per_s": round(result.steps_per_s),
                    "supervised": limits_from,
                    "init_policy": None if init_policy is None else str(init_policy),
                    "policy": str(result.policy_dir),
                    "eval": None
                    if fe is None
                    else {"reward": fe.reward, "alarms": fe.alarms, "energy_kwh": fe.energy_kwh},
                }
                if watch is not None and watch.emulator.envelope is not None:
                    summary["outside_envelope"] = watch.share()
                typer.echo(json.dumps(summary))
        except WetwellError as err:
            typer.echo(f"error: {err}", err=True)
            raise typer.Exit(2) from None

    @app.command("demo")
    def demo_cmd(
        out: Path = typer.Option(
            Path("demo-out"), "--out", help="output folder (laid out like the stages' own commands)"
        ),
        station: Path | None = typer.Option(
            None, "--station", help="station file (default: the built-in station)"
        ),
        days: float | None = typer.Option(
            None, "--days", help="simulated history [days] (default 150; --full 365)"
        ),
        budget: float = typer.Option(
            1.0, "--budget", min=0.01, help="scales the training steps of each agent"
        ),
        seed: int = typer.Option(0, "--seed", help="fixes every random draw of the chain"),
        full: bool = typer.Option(
            False,
            "--full",
            help="the paper's configuration as written, for comparison: Appendix B (15k iterations per agent, "
            "c2 = 0.4, no start price), a year of history; it does not reproduce the paper's result here "
            "(docs/ppo.md)",
        ),
        supervised: bool | None = typer.Option(
            None,
            "--supervised/--unsupervised",
            help="train the agents under the deployed supervisor's limits, as they are evaluated and "
            "served (default: supervised; --full: unsupervised, as the paper)",
        ),
    ) -> None:
        """Run the whole chain on the built-in station: simulate → ingest → forecast → emulate → train → evaluate."""
        from wetwell.evaluate.commands import headline_table, print_warnings
        from wetwell.pipeline import run_demo

        console = Console()
        try:
            doc = run_demo(
                out,
                station,
                days=days,
                budget=budget,
                seed=seed,
                full=full,
                supervised=supervised,
                console=console,
            )
        except WetwellError as err:
            console.print(f"[red]error:[/red] {err}")
            raise typer.Exit(2) from None
        console.print(headline_table(doc, "emulator"))
        console.print(headline_table(doc, "plant"))
        print_warnings(console, doc)
        console.print(f"report: {out / 'report' / 'index.html'}")
