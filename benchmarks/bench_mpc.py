"""Benchmark: model-predictive control's solve time per step (target p99 < 1 s on one core).

    .venv/bin/python benchmarks/bench_mpc.py [--days 40] [--steps 720]

Builds the small emulator workspace of ``common.py`` (simulate → ingest → emulator fit, stand-in
forecasts with the real layout), then runs :class:`wetwell.control.mpc.ModelPredictiveController`
on the learned emulator over ``--steps`` steps of a test episode, re-planning at every step, for
each way of using the forecast rows — without motor limits and under the limits of
``stations/default_motors.yaml`` (the constrained planner: pump combination and hold time in the
DP state) — and the rules beside it. Pins BLAS to one thread so the figures are one-core
figures. Writes ``benchmarks/results/mpc.md``.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from dataclasses import fields, replace
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
from common import build_emulator_workspace, machine_header, write_result  # noqa: E402

from wetwell.config import Station, default_station_path, load_station  # noqa: E402
from wetwell.control.limits import violations  # noqa: E402
from wetwell.control.mpc import UNCERTAINTIES, ModelPredictiveController  # noqa: E402
from wetwell.control.rules import RuleController  # noqa: E402
from wetwell.emulator.model import load_emulator  # noqa: E402
from wetwell.emulator.plant import EmulatorPlant, EmulatorStepModel  # noqa: E402
from wetwell.evaluate.scenarios import (  # noqa: E402
    TestEpisode,
    load_test_episodes,
    run_episode,
)
from wetwell.station.intake import generate_intake  # noqa: E402
from wetwell.station.plant import PhysicsStepModel, VirtualStation  # noqa: E402
from wetwell.station.simulate import run_closed_loop  # noqa: E402
from wetwell.tariff import PriceBook, energy_cost, price_feed  # noqa: E402

TARGET_P99_S = 1.0


def first_steps(ep: TestEpisode, n: int) -> TestEpisode:
    """The episode's first ``n`` steps (records keep one more row: the state after the last step)."""
    cut = {
        f.name: getattr(ep, f.name)[: n + 1] for f in fields(ep) if f.name not in ("episode_id", "forecasts")
    }
    return replace(ep, **cut, forecasts={k: v[: n + 1] for k, v in ep.forecasts.items()})


def grid_study(station: Station, n: int) -> list[tuple[str, ...]]:
    """MPC with the default and the optimum's grid, and the rules, on a day of the physics."""
    model = PhysicsStepModel(station)
    rng = np.random.default_rng(5)
    q = generate_intake(station.virtual.intake, "2024-02-11", n + 21, station.step_s, rng)["inflow_m3h"]
    q = q.to_numpy()
    online = np.ones((n, station.n_pumps), dtype=bool)
    out = []
    for name, ctl in (
        ("rules", RuleController()),
        ("MPC default (5 cm, power step 0.10)", ModelPredictiveController(model)),
        (
            "optimum's (2 cm, power step 0.05)",
            ModelPredictiveController(model, level_step_m=0.02, power_levels=np.arange(0.30, 1.0001, 0.05)),
        ),
    ):
        t0 = time.process_time()
        tr = run_closed_loop(
            VirtualStation(station), ctl, q[:n], online, 6.0, lambda k: q[None, k + 1 : k + 21]
        )
        cpu = (time.process_time() - t0) / n * 1e3
        actions = str(ctl.dp.spec.shape[0]) if isinstance(ctl, ModelPredictiveController) else "–"
        out.append(
            (
                name,
                actions,
                f"{tr['energy_kwh'].sum():,.0f}",
                str(int((tr["level_m"] > station.levels.alarm_m).sum())),
                str(int(tr["starts"].sum())),
                f"{tr['level_m'].mean():.2f}",
                f"{cpu:.1f}",
            )
        )
    return out


def tariff_study(n: int, horizon: int = 40) -> list[tuple[str, ...]]:
    """MPC with and without the prices in its plan under the two-rate tariff of
    ``default_motors`` (motor limits left out) and the same tariff at 0.05 / 0.25, on the physics:
    ``n`` steps from Monday 2024-02-12 05:00 UTC (the day rate starts at 07:00 Lisbon = UTC),
    perfect forecasts over ``horizon`` leads, a plan every 2 steps (the configuration of
    ``tests/control/test_mpc_tariff.py``)."""
    base = load_station(default_station_path().parent / "default_motors.yaml").model_dump()
    base["pumps"] = [{**p, "limits": {}} for p in base["pumps"]]
    t0 = pd.Timestamp("2024-02-12T05:00Z")
    out = []
    for night, day in ((None, None), (0.05, 0.25)):
        d = {**base, "tariff": {**base["tariff"], "time_of_use": {**base["tariff"]["time_of_use"]}}}
        tou = d["tariff"]["time_of_use"]
        if night is not None:
            tou["default_per_kwh"] = night
            tou["periods"] = [{**tou["periods"][0], "price_per_kwh": day}]
        st = Station.model_validate(d)
        book = PriceBook.of(st.tariff)
        rng = np.random.default_rng(5)
        q = generate_intake(st.virtual.intake, t0, n + horizon + 1, st.step_s, rng)["inflow_m3h"].to_numpy()
        online = np.ones((n, st.n_pumps), dtype=bool)
        price = book.step_prices(t0 + pd.to_timedelta(np.arange(n) * st.step_s, unit="s"), st.step_s)
        rates = f"{price.min():.2f} / {price.max():.2f}"
        runs = {}
        for name, feed in (("energy", None), ("cost", price_feed(book, t0, st.step_s, horizon))):
            mpc = ModelPredictiveController(PhysicsStepModel(st), horizon_steps=horizon, replan_every_steps=2)
            runs[name] = run_closed_loop(
                VirtualStation(st),
                mpc,
                q[:n],
                online,
                6.0,
                lambda k, q=q: q[None, k + 1 : k + horizon + 1],
                start_utc=t0,
                price_fn=feed,
            )
        cost = {k: energy_cost(r["energy_kwh"], price) for k, r in runs.items()}
        for name, r in runs.items():
            cheap = price < price.max()
            out.append(
                (
                    rates,
                    "prices in the plan" if name == "cost" else "energy only",
                    f"{r['energy_kwh'].sum():,.0f}",
                    f"{r['energy_kwh'][cheap].sum():,.0f}",
                    f"{cost[name]:.2f}",
                    f"{100 * (cost[name] / cost['energy'] - 1):+.1f} %",
                    f"{r['level_m'][cheap].min():.2f}",
                    f"{r['level_m'].iloc[-1]:.2f}",
                    str(int((r["level_m"] > st.levels.alarm_m).sum())),
                )
            )
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--days", type=float, default=40.0)
    ap.add_argument("--steps", type=int, default=720)
    ap.add_argument("--grid-steps", type=int, default=720)
    ap.add_argument("--tariff-steps", type=int, default=100)
    args = ap.parse_args()
    station = load_station(default_station_path())
    with tempfile.TemporaryDirectory() as tmp:
        ws = build_emulator_workspace(station, Path(tmp), days=args.days)
        emulator = load_emulator(ws.emulator_dir, station)
        episodes = load_test_episodes(ws.data_dir, station, ["probabilistic"])
    longest = max(episodes, key=lambda e: e.inflow_m3h.size)
    n = min(args.steps, longest.inflow_m3h.size - 1)
    ep = first_steps(longest, n)
    model = EmulatorStepModel(emulator)
    motors = load_station(default_station_path().parent / "default_motors.yaml")
    online = ep.online[:n]

    def broken(res_power_kw: np.ndarray) -> str:
        """Motor-limit violations of default_motors replayed on the run's log (pumps drawing power)."""
        return str(sum(violations(motors, res_power_kw > 0, online).values()))

    rows: list[tuple[str, float, int, str, str, str, str, str]] = []
    rules = run_episode(EmulatorPlant(emulator), RuleController(), ep)
    alarms = int((rules.level_m[1:] > station.levels.alarm_m).sum())
    rows.append(("rules", float(rules.energy_kwh.sum()), alarms, "–", "–", "–", "–", broken(rules.power_kw)))
    p99s = []
    for limits in (None, motors):
        for mode in UNCERTAINTIES:
            mpc = ModelPredictiveController(model, uncertainty=mode, limits_station=limits)
            t0 = time.process_time()
            res = run_episode(EmulatorPlant(emulator), mpc, ep, "probabilistic")
            cpu = time.process_time() - t0
            s, c = np.asarray(mpc.solve_s), np.asarray(mpc.solve_cpu_s)
            p99s.append(float(np.quantile(c, 0.99)))
            rows.append(
                (
                    f"MPC, {mode}"
                    + (f", motor limits (hold {mpc.hold} steps)" if limits is not None else ""),
                    float(res.energy_kwh.sum()),
                    int((res.level_m[1:] > station.levels.alarm_m).sum()),
                    f"{np.median(s) * 1e3:.0f} / {np.quantile(s, 0.99) * 1e3:.0f}",
                    f"{np.median(c) * 1e3:.1f} / {p99s[-1] * 1e3:.1f}",
                    f"{cpu / n * 1e3:.1f}",
                    str(int((np.diff((res.power_kw > 0).astype(int), axis=0) > 0).sum())),
                    broken(res.power_kw),
                )
            )
    grid_rows = grid_study(station, args.grid_steps)
    tariff_rows = tariff_study(args.tariff_steps)
    verdict = "PASS" if max(p99s) < TARGET_P99_S else "FAIL"
    text = machine_header(
        "MPC benchmark",
        ("" if os.nice(0) == 0 else f"nice -n {os.nice(0)} ")
        + f".venv/bin/python benchmarks/bench_mpc.py --days {args.days:g} --steps {args.steps} --grid-steps {args.grid_steps} --tariff-steps {args.tariff_steps}",
        "numpy",
        "lightgbm",
    )
    text += (
        f"\n## Result: {verdict} (target: p99 solve time per step < {TARGET_P99_S:g} s on one core, CPU time)\n\n"
        f"Default station ({station.n_pumps} pumps, {station.step_s:g}-s step), learned emulator from "
        f"{args.days:g} simulated days, {n} steps of its longest test episode, stand-in forecasts "
        "(q25/q50/q75 of the recorded intake, 20 leads); MPC re-plans every step on the emulator's "
        "step model with its default grids.\n\n"
        "The target is judged on CPU time per solve (one thread), which a loaded machine does not "
        "inflate as it does wall time; a run under load (or niced) still gives upper bounds.\n\n"
        "Rows with motor limits plan with the limits of `stations/default_motors.yaml` (6 starts/h, "
        "100/day, 10 min minimum run and rest) on the same emulator: the constrained planner, with "
        "the combination of running pumps and its hold time in the DP state. *Violations* replays "
        "`default_motors`' limits on each run's log of pumps drawing power (`control.limits.violations`), "
        "for every row, limited or not; *starts* counts pump starts over the run.\n\n"
        "| controller | energy [kWh] | alarm records | solve wall p50 / p99 [ms] | solve CPU p50 / p99 [ms] "
        "| CPU per step [ms] | starts | motor-limit violations |\n|---|---|---|---|---|---|---|---|\n"
        + "".join(
            f"| {a} | {b:,.0f} | {c} | {d} | {e} | {f} | {g} | {h} |\n" for a, b, c, d, e, f, g, h in rows
        )
        + f"\n## The planning grid\n\nThe virtual station's physics, {args.grid_steps} steps of a "
        "generated intake (seed 5, from 2024-02-11), perfect forecasts over 20 leads, re-planning "
        "every step: the MPC's default grid against the optimum's.\n\n"
        "| grid | actions | energy [kWh] | alarm records | starts | mean level [m] | CPU per step [ms] |\n"
        "|---|---|---|---|---|---|---|\n"
        + "".join(f"| {' | '.join(r)} |\n" for r in grid_rows)
        + f"\n## The tariff in the plan\n\nThe physics of `default_motors` without its motor limits, "
        f"{args.tariff_steps} steps from Monday 2024-02-12 05:00 UTC (the day rate from 07:00), perfect "
        "forecasts over 40 leads, a plan every 2 steps: MPC with the observed prices in its plan "
        "against its energy-only twin, under the station's tariff and under the same tariff at "
        "0.05 / 0.25. Cost reckoned from the plant's energy log and the tariff's step prices.\n\n"
        "| night / day price [EUR/kWh] | MPC | energy [kWh] | of it at night [kWh] | cost [EUR] "
        "| vs energy only | lowest level at night [m] | level at the end [m] | alarm records |\n"
        "|---|---|---|---|---|---|---|---|---|\n" + "".join(f"| {' | '.join(r)} |\n" for r in tariff_rows)
    )
    write_result("mpc", text)


if __name__ == "__main__":
    main()
