"""Every controller on the same test days, on the learned emulator and on the physics.

Scenarios (issue 7): ``history`` (today's rules as they ran — the record itself, plant side
only), ``rules`` (the rule controller), ``ppo_none`` / ``ppo_probabilistic`` /
``ppo_perfect`` (trained policies, found in the run folders given) as they would be
deployed — under the :class:`~wetwell.control.safety.SafetySupervisor` with the limits of
the service's tag map and today's rules as the fallback, exactly as
``wetwell.service.runner.build_service`` assembles them — with ``ppo_*_raw`` the same
policies unsupervised, ``mpc_probabilistic`` / ``mpc_perfect`` (model-predictive control
planning on the learned emulator — the only model a real station has — against the
probabilistic or the perfect forecasts, under the same supervisor; :class:`MpcSettings`), and
``optimum`` (the perfect-information optimum solved on the same model it runs on). A station
with motor limits adds ``constrained_optimum`` (:mod:`wetwell.control.constrained`: the
optimum whose schedule honours them); one with a tariff adds ``optimum_cost`` and
``constrained_optimum_cost``, the same optima minimising cost at the tariff's step prices
instead of energy. Every step's start time and, with a tariff, its prices as published
(:func:`wetwell.tariff.price_rows`) reach the controllers' observations. Each runs
on the test
episodes, full length, from their recorded initial level, with their recorded intake and
pump availability — on the emulator (``EmulatorPlant``) and on the virtual station's
physics (``VirtualStation``), through the one loop :func:`run_closed_loop`.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pandas as pd

from wetwell.config import Station
from wetwell.control.base import Controller, Observation, PumpCommand
from wetwell.control.constrained import ConstrainedOptimum, ConstrainedOptimumController
from wetwell.control.mpc import (
    ModelPredictiveController,
    Uncertainty,
    price_steps_wanted,
    supervised_margin_m,
)
from wetwell.control.optimum import OptimumController, PerfectInformationOptimum, StepModel
from wetwell.control.ppo.policy import load_policy, load_policy_controller
from wetwell.control.rules import RuleController
from wetwell.control.safety import SafetyLimits, SafetySupervisor
from wetwell.data.episodes import load_episodes
from wetwell.emulator.checks import envelope_share
from wetwell.emulator.episodes import EpisodeBank, load_bank
from wetwell.emulator.model import Emulator
from wetwell.emulator.plant import EmulatorPlant, EmulatorStepModel
from wetwell.errors import ModelError
from wetwell.evaluate.kpis import EpisodeResult
from wetwell.observation import ObsLayout, variant_of
from wetwell.plant import Plant
from wetwell.station.plant import PhysicsStepModel, VirtualStation
from wetwell.station.simulate import run_closed_loop
from wetwell.tariff import PriceBook, price_rows

FloatArray = npt.NDArray[np.float64]
SIDES = ("emulator", "plant")
PPO_VARIANTS = ("none", "probabilistic", "perfect")
MPC_VARIANTS = ("probabilistic", "perfect")


@dataclass(frozen=True)
class MpcSettings:
    """How the evaluation's MPC scenarios plan (:class:`ModelPredictiveController`).

    ``uncertainty`` for the probabilistic forecasts (``upper`` plans on q75: the alarm guard,
    and a third of the CPU of ``scenarios``); ``start_cost_kwh`` the price of a pump start,
    by default the trained agents' own (:func:`start_cost_kwh`); ``replan_every_steps``.
    """

    uncertainty: Uncertainty = "upper"
    start_cost_kwh: float = 0.0
    replan_every_steps: int = 1
    variants: tuple[str, ...] = MPC_VARIANTS
    skipped: str | None = None  # why a variant is left out (no episode forecasts)

    def to_dict(self) -> dict[str, object]:
        return {
            "model": "the learned emulator (EmulatorStepModel), on both sides",
            "ceiling": "one 5 cm grid step below the supervisor's high-level guard",
            "variants": list(self.variants),
            "skipped": self.skipped,
            "uncertainty": self.uncertainty,
            "start_cost_kwh": self.start_cost_kwh,
            "replan_every_steps": self.replan_every_steps,
        }


def start_cost_kwh(station: Station, runs: dict[str, PolicyRun]) -> float:
    """The agents' price of a start in kWh: the reward's ``start_cost`` over its power weight.

    One step at full installed power costs ``c2`` reward units and ``P_installed · Δt`` kWh, so a
    start priced ``start_cost`` units is worth ``start_cost · P_installed · Δt / c2`` kWh. From
    the probabilistic run's ``reward.json`` (else any run's); 0 without runs or power weight.
    """
    from wetwell.reward import load_reward

    order = [v for v in ("probabilistic", "none", "perfect") if v in runs]
    if not order:
        return 0.0
    rw = load_reward(runs[order[0]].run_dir, station)
    if rw.weights.c2 <= 0 or rw.weights.start_cost <= 0:
        return 0.0
    return float(rw.weights.start_cost * rw.installed_power_kw * station.step_s / 3600.0 / rw.weights.c2)


@dataclass(frozen=True)
class TestEpisode:
    """One test episode: records (N,) and per-step inputs; forecasts per variant (N, rows, H)."""

    episode_id: int
    inflow_m3h: FloatArray
    online: npt.NDArray[np.bool_]
    level_m: FloatArray
    power_kw: FloatArray
    outflow_m3h: FloatArray
    timestamp: pd.DatetimeIndex
    forecasts: dict[str, FloatArray]


def _forecast_rows(bank: EpisodeBank, e: int) -> FloatArray:
    a, n = int(bank.start[e]), int(bank.length[e])
    rows = {"probabilistic": 3, "perfect": 1, "none": 0}[bank.variant]
    return bank.forecast[a : a + n].reshape(n, rows, bank.horizon)


def load_test_episodes(
    data_dir: str | Path, station: Station, variants: Iterable[str], horizon: int | None = None
) -> list[TestEpisode]:
    """The test episodes of an ingest folder, with the forecasts each variant needs."""
    frame = load_episodes(data_dir, station)
    frame = frame[frame["split"] == "test"].sort_values(["episode_id", "step"])
    banks = {v: load_bank(data_dir, station, v, horizon).select("test") for v in set(variants) if v != "none"}
    out = []
    for e, (eid, ep) in enumerate(frame.groupby("episode_id", sort=True)):
        fc = {}
        for v, bank in banks.items():
            if int(bank.episode_id[e]) != int(eid):
                raise ModelError(
                    f"{data_dir}: episode order differs between episodes.parquet and the forecasts"
                )
            fc[v] = _forecast_rows(bank, e)
        out.append(
            TestEpisode(
                episode_id=int(eid),
                inflow_m3h=ep["inflow_m3h"].to_numpy(dtype=float),
                online=np.column_stack(
                    [ep[station.pump_columns(i)[2]].to_numpy() > 0 for i in range(station.n_pumps)]
                ),
                level_m=ep["level_m"].to_numpy(dtype=float),
                power_kw=np.column_stack(
                    [ep[station.pump_columns(i)[0]].to_numpy(dtype=float) for i in range(station.n_pumps)]
                ),
                outflow_m3h=ep["outflow_m3h"].to_numpy(dtype=float),
                timestamp=pd.DatetimeIndex(ep["timestamp"]),
                forecasts=fc,
            )
        )
    if not out:
        raise ModelError(f"{data_dir}: no test episodes; re-run `wetwell ingest` with a test split")
    return out


def history_result(ep: TestEpisode, station: Station, book: PriceBook | None = None) -> EpisodeResult:
    """The record itself: recorded levels, and the recorded power over each step."""
    dt_h = station.step_s / 3600.0
    p = ep.power_kw[:-1]
    prices = episode_prices(station, ep, 0, book)
    return EpisodeResult(
        level_m=ep.level_m,
        energy_kwh=p.sum(axis=1) * dt_h,
        outflow_m3h=np.nan_to_num(ep.outflow_m3h[:-1]),
        power_kw=p,
        overflow_m3=None,
        price_per_kwh=None if prices is None else prices[:, 0],
        start_utc=ep.timestamp[0],
        online=ep.online[:-1],
    )


def episode_prices(
    station: Station, ep: TestEpisode, steps_ahead: int = 0, book: PriceBook | None = None
) -> FloatArray | None:
    """Per step of ``ep`` (N − 1, steps_ahead + 1) [currency/kWh]: the step's price and the next
    ``steps_ahead`` as published at its start (:func:`wetwell.tariff.price_rows`); None without a tariff."""
    if station.tariff is None:
        return None
    book = book if book is not None else PriceBook.of(station.tariff)
    return price_rows(book, ep.timestamp[:-1], station.step_s, steps_ahead)


def run_episode(
    plant: Plant,
    controller: Controller,
    ep: TestEpisode,
    variant: str | None = None,
    estimates_spill: bool = True,
    prices: FloatArray | None = None,
) -> EpisodeResult:
    """One controller on one plant over one episode, from the recorded initial level.

    The controller sees each step's start time (from the episode's timestamps) and, given
    ``prices`` (:func:`episode_prices`), the prices as published then.
    """
    st = plant.station
    n = ep.inflow_m3h.size - 1
    fc = ep.forecasts.get(variant) if variant else None
    forecast_fn: Callable[[int], FloatArray | None] | None = (lambda k: fc[k]) if fc is not None else None
    price_fn: Callable[[int], FloatArray | None] | None = (
        (lambda k: prices[k]) if prices is not None else None
    )
    traj = run_closed_loop(
        plant,
        controller,
        ep.inflow_m3h[:n],
        ep.online[:n],
        float(ep.level_m[0]),
        forecast_fn,
        start_utc=ep.timestamp[0],
        price_fn=price_fn,
    )
    power = traj[[st.pump_columns(i)[0] for i in range(st.n_pumps)]].to_numpy()
    return EpisodeResult(
        level_m=np.concatenate([[ep.level_m[0]], traj["level_m"].to_numpy()]),
        energy_kwh=traj["energy_kwh"].to_numpy(),
        outflow_m3h=traj["outflow_m3h"].to_numpy(),
        power_kw=power,
        overflow_m3=traj["overflow_m3"].to_numpy() if estimates_spill else None,
        fallback=np.array(controller.fallback, dtype=bool) if isinstance(controller, Supervised) else None,
        price_per_kwh=None if prices is None else prices[:n, 0],
        start_utc=ep.timestamp[0],
        online=ep.online[:n],
    )


class Supervised:
    """A controller under the :class:`SafetySupervisor`, recording which steps fell back.

    ``fallback[k]`` is the supervisor's :attr:`~wetwell.control.safety.Decision.fallback` of
    step ``k`` (the rules' command was sent instead of the policy's).
    """

    def __init__(self, primary: Controller, limits: SafetyLimits) -> None:
        # The service's assembly (wetwell.service.runner.build_service): a fresh rule
        # controller as the fallback of any policy.
        self.supervisor = SafetySupervisor(primary, RuleController(), limits)
        self.fallback: list[bool] = []

    def reset(self, station: Station) -> None:
        self.supervisor.reset(station)
        self.fallback = []

    def act(self, obs: Observation) -> PumpCommand:
        decision = self.supervisor.decide(obs)
        self.fallback.append(decision.fallback)
        return decision.command


@dataclass(frozen=True)
class PolicyRun:
    variant: str
    run_dir: Path


def find_policy_runs(run_dirs: Iterable[str | Path]) -> dict[str, PolicyRun]:
    """Map each run folder (or a parent of run folders) to its policy's observation variant."""
    found: dict[str, PolicyRun] = {}
    for rd in (Path(r) for r in run_dirs):
        if (rd / "policy").is_dir():
            candidates = [rd]
        elif rd.is_dir():
            candidates = sorted(p for p in rd.iterdir() if (p / "policy").is_dir())
        else:
            candidates = []
        if not candidates:
            raise ModelError(f"{rd}: no trained policy (expected {rd}/policy/ written by `wetwell train`)")
        for c in candidates:
            variant, _ = variant_of(load_policy(c / "policy").meta.obs_names)
            if variant in found:
                raise ModelError(
                    f"{c}: a second '{variant}' policy (the first is {found[variant].run_dir}); "
                    "give one run per forecast variant"
                )
            found[variant] = PolicyRun(variant, c)
    return found


def _constant_factory(ctl: Controller) -> Callable[[TestEpisode, str], Controller]:
    """A factory that hands out one stateless controller (a policy keeps no state between steps)."""

    def make(ep: TestEpisode, side: str) -> Controller:
        return ctl

    return make


def _supervised_factory(ctl: Controller, limits: SafetyLimits) -> Callable[[TestEpisode, str], Controller]:
    """A factory that wraps one stateless policy in a fresh supervisor per episode."""

    def make(ep: TestEpisode, side: str) -> Controller:
        return Supervised(ctl, limits)

    return make


def scenario_controllers(
    station: Station,
    emulator: Emulator,
    runs: dict[str, PolicyRun],
    limits: SafetyLimits | None = None,
    mpc: MpcSettings | None = None,
) -> dict[str, tuple[Callable[[TestEpisode, str], Controller], str | None]]:
    """Each scenario's controller factory (per episode and side) and its forecast variant.

    ``limits``: the supervisor's (the ``safety:`` block of the service's tag map); default
    :class:`SafetyLimits`' defaults. ``mpc``: the MPC scenarios' settings; None leaves them out.
    """
    lim = limits if limits is not None else SafetyLimits()
    models: dict[str, StepModel] = {
        "emulator": EmulatorStepModel(emulator),
        "plant": PhysicsStepModel(station),
    }
    optima = {side: PerfectInformationOptimum(m) for side, m in models.items()}
    out: dict[str, tuple[Callable[[TestEpisode, str], Controller], str | None]] = {
        "rules": (lambda ep, side: RuleController(), None),
    }
    for variant, run in runs.items():
        out[f"ppo_{variant}"] = (
            _supervised_factory(load_policy_controller(run.run_dir, station), lim),
            variant,
        )
    for variant, run in runs.items():
        out[f"ppo_{variant}_raw"] = (_constant_factory(load_policy_controller(run.run_dir, station)), variant)
    if mpc is not None:
        planner = EmulatorStepModel(emulator)
        for variant in mpc.variants:
            ctl = ModelPredictiveController(
                planner,
                alarm_margin_m=supervised_margin_m(station, lim),
                uncertainty=mpc.uncertainty,
                replan_every_steps=mpc.replan_every_steps,
                start_cost_kwh=mpc.start_cost_kwh,
                limits_station=station,  # the station file's motor limits, not the emulator's copy
            )
            # with a tariff its observations carry the prices over its horizon (run_scenarios)
            out[f"mpc_{variant}"] = (_supervised_factory(ctl, lim), variant)
    out["optimum"] = (
        lambda ep, side: OptimumController(
            optima[side], ep.inflow_m3h[:-1], ep.online[:-1], float(ep.level_m[0])
        ),
        None,
    )
    out.update(money_optima(station, models))
    return out


def money_optima(
    station: Station, models: dict[str, StepModel]
) -> dict[str, tuple[Callable[[TestEpisode, str], Controller], str | None]]:
    """The optima a station's money and motors add (module docstring): none without limits or tariff."""
    out: dict[str, tuple[Callable[[TestEpisode, str], Controller], str | None]] = {}
    book = PriceBook.of(station.tariff) if station.tariff is not None else None

    def step_price(ep: TestEpisode) -> FloatArray | None:
        rows = episode_prices(station, ep, 0, book) if book is not None else None
        return None if rows is None else rows[:, 0]

    if book is not None:
        optima = {side: PerfectInformationOptimum(m) for side, m in models.items()}
        out["optimum_cost"] = (
            lambda ep, side: OptimumController(
                optima[side], ep.inflow_m3h[:-1], ep.online[:-1], float(ep.level_m[0]), step_price(ep)
            ),
            None,
        )
    if station.has_motor_limits:
        constrained = {side: ConstrainedOptimum(m) for side, m in models.items()}
        out["constrained_optimum"] = (
            lambda ep, side: ConstrainedOptimumController(
                constrained[side], ep.inflow_m3h[:-1], ep.online[:-1], start_utc=ep.timestamp[0]
            ),
            None,
        )
        if book is not None:
            out["constrained_optimum_cost"] = (
                lambda ep, side: ConstrainedOptimumController(
                    constrained[side], ep.inflow_m3h[:-1], ep.online[:-1], step_price(ep), ep.timestamp[0]
                ),
                None,
            )
    return out


def price_steps_needed(
    station: Station, runs: dict[str, PolicyRun], mpc_episodes: Sequence[TestEpisode] | None = None
) -> int:
    """How many prices ahead the observations carry: the most any run's policy reads (its
    ``price_k…`` columns less this step's; a policy takes the first it needs) and, given the
    episodes MPC plans on, their forecasts' horizon and, on a station with a clean-out window,
    the window's steps beyond it (:func:`~wetwell.control.mpc.price_steps_wanted`, so MPC sees
    every start it may choose; the service's observation carries the same)."""
    horizon = max((f.shape[-1] for ep in mpc_episodes or () for f in ep.forecasts.values()), default=0)
    need = price_steps_wanted(station, horizon) if mpc_episodes else 0
    for run in runs.values():
        layout = ObsLayout.for_names(station, load_policy(run.run_dir / "policy").meta.obs_names)
        cols = layout.slices.get("price")
        if cols is not None:
            need = max(need, cols.stop - cols.start - 1)
    return need


def run_scenarios(
    station: Station,
    emulator: Emulator,
    episodes: list[TestEpisode],
    runs: dict[str, PolicyRun],
    progress: Callable[[str], None] | None = None,
    limits: SafetyLimits | None = None,
    mpc: MpcSettings | None = None,
) -> ScenarioRuns:
    """Every scenario on every test episode, on both sides (:class:`ScenarioRuns`)."""
    book = PriceBook.of(station.tariff) if station.tariff is not None else None
    out = ScenarioRuns({"history": {"plant": [history_result(e, station, book) for e in episodes]}})
    ahead = (
        price_steps_needed(station, runs, episodes if mpc is not None else None) if book is not None else 0
    )
    prices = [episode_prices(station, ep, ahead, book) if book is not None else None for ep in episodes]
    for name, (make, variant) in scenario_controllers(station, emulator, runs, limits, mpc).items():
        out.results[name] = {}
        for side in SIDES:
            rs = []
            for ep, ep_prices in zip(episodes, prices, strict=True):
                plant: Plant = EmulatorPlant(emulator) if side == "emulator" else VirtualStation(station)
                ctl = make(ep, side)
                res = run_episode(plant, ctl, ep, variant, estimates_spill=side == "plant", prices=ep_prices)
                rs.append(res)
                if side == "emulator" and emulator.envelope is not None:
                    share = envelope_share(emulator, res.level_m[:-1], res.power_kw, res.outflow_m3h)
                    out.outside_envelope.setdefault(name, []).append((share["any"], int(share["steps"])))
                if name == "optimum" and isinstance(ctl, OptimumController) and ctl.plan is not None:
                    out.discretisation_kwh[side] += ctl.plan.discretisation_kwh
                primary = ctl.supervisor.primary if isinstance(ctl, Supervised) else ctl
                if isinstance(primary, ModelPredictiveController):
                    out.solve_cpu_s.setdefault(name, {}).setdefault(side, []).extend(primary.solve_cpu_s)
                if progress is not None:
                    progress(f"{name} on the {side}")
            out.results[name][side] = rs
    return out


@dataclass
class ScenarioRuns:
    """What :func:`run_scenarios` returns.

    ``results[scenario][side]``: one :class:`EpisodeResult` per test episode;
    ``discretisation_kwh[side]``: the optimum's estimated discretisation error;
    ``solve_cpu_s[scenario][side]``: CPU time of every plan an MPC scenario made [s];
    ``outside_envelope[scenario]``: per test episode on the emulator, the share of its steps
    with an input outside the emulator's training envelope and the number of steps
    (:func:`wetwell.emulator.checks.envelope_share`; empty for an emulator without an envelope).
    """

    results: dict[str, dict[str, list[EpisodeResult]]]
    discretisation_kwh: dict[str, float] = field(default_factory=lambda: {side: 0.0 for side in SIDES})
    solve_cpu_s: dict[str, dict[str, list[float]]] = field(default_factory=dict)
    outside_envelope: dict[str, list[tuple[float, int]]] = field(default_factory=dict)
