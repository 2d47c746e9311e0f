"""Benchmark: money and motors on the virtual station — rules against both optima, energy and cost.

    .venv/bin/python benchmarks/bench_money.py [--days 2] [--start 2024-01-15] [--seed 3] [--only NAME ...]

On the station with a two-rate tariff, motor limits and a daily clean-out
(``stations/default_motors.yaml``), over ``--days`` of the virtual station's own intake from
``--start`` (UTC), on the physics (:class:`VirtualStation`, the optima planned on
:class:`PhysicsStepModel`): today's rules, the rules under the safety supervisor, the
unconstrained optimum and the constrained optimum (``control/constrained.py``: motor limits and
the daily clean-out in its window), each optimum minimising energy and minimising cost at the
tariff. Figures from ``evaluate/kpis.py`` (``figures`` and ``money_figures``). No PPO here:
training is not part of this benchmark. Also the rules and the constrained optimum without the
clean-out (what the pump-downs cost them). Writes
``benchmarks/results/money.md``; ``--only`` runs the named scenarios and prints their table
without writing it.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import pandas as pd
from common import machine_header, write_result

from wetwell.config import default_station_path, load_station
from wetwell.control.constrained import ConstrainedOptimum, ConstrainedOptimumController
from wetwell.control.optimum import OptimumController, PerfectInformationOptimum
from wetwell.control.rules import RuleController
from wetwell.control.safety import SafetyLimits, SafetySupervisor
from wetwell.evaluate.kpis import EpisodeResult, figures, money_figures
from wetwell.station.intake import generate_intake
from wetwell.station.plant import PhysicsStepModel, VirtualStation
from wetwell.station.simulate import run_closed_loop
from wetwell.tariff import PriceBook


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--days", type=float, default=2.0)
    ap.add_argument("--start", default="2024-01-15")
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument(
        "--only", nargs="+", default=None, help="scenario names to run (the table is printed, not written)"
    )
    args = ap.parse_args()
    st = load_station(default_station_path().parent / "default_motors.yaml")
    assert st.tariff is not None
    n = int(args.days * 86400 / st.step_s)
    start = pd.Timestamp(args.start, tz="UTC")
    q = generate_intake(
        st.virtual.intake, start.tz_localize(None), n, st.step_s, np.random.default_rng(args.seed)
    )["inflow_m3h"].to_numpy()
    online = np.ones((n, st.n_pumps), dtype=bool)
    times = pd.date_range(start, periods=n, freq=pd.Timedelta(seconds=st.step_s))
    price = PriceBook.of(st.tariff).step_prices(times, st.step_s)
    model = PhysicsStepModel(st)
    grid = {"level_step_m": 0.02, "power_levels": tuple(np.round(np.arange(0.3, 1.0001, 0.1), 2))}
    level0 = st.levels.setpoint_m
    scenarios = {
        "rules": lambda: RuleController(),
        "rules, no clean-out": lambda: RuleController(),
        "rules, supervised": lambda: SafetySupervisor(RuleController(), RuleController(), SafetyLimits()),
        "optimum (energy)": lambda: OptimumController(
            PerfectInformationOptimum(model, **grid), q, online, level0
        ),
        "optimum (cost)": lambda: OptimumController(
            PerfectInformationOptimum(model, **grid), q, online, level0, price
        ),
        "constrained optimum (energy)": lambda: ConstrainedOptimumController(
            ConstrainedOptimum(model, **grid), q, online, start_utc=start
        ),
        "constrained optimum (cost)": lambda: ConstrainedOptimumController(
            ConstrainedOptimum(model, **grid), q, online, price, start
        ),
        "constrained optimum (cost), no clean-out": lambda: ConstrainedOptimumController(
            ConstrainedOptimum(model, **grid), q, online, price, start, cleanout=False
        ),
    }
    rows = []
    cols = [st.pump_columns(i)[0] for i in range(st.n_pumps)]
    if args.only is not None:
        unknown = sorted(set(args.only) - set(scenarios))
        if unknown:
            raise SystemExit(f"--only {unknown}: not a scenario; choose from {list(scenarios)}")
        scenarios = {k: v for k, v in scenarios.items() if k in args.only}
    for name, make in scenarios.items():
        t0, c0 = time.perf_counter(), time.process_time()
        ctl = make()
        plant_st = st.model_copy(update={"cleanout": None}) if name == "rules, no clean-out" else st
        traj = run_closed_loop(VirtualStation(plant_st), ctl, q, online, level0, start_utc=start)
        # CPU time beside the wall: the machine is shared, and the CPU is what a run itself costs
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        ep = EpisodeResult(
            level_m=np.r_[level0, traj["level_m"].to_numpy()],
            energy_kwh=traj["energy_kwh"].to_numpy(),
            outflow_m3h=traj["outflow_m3h"].to_numpy(),
            power_kw=traj[cols].to_numpy(),
            overflow_m3=traj["overflow_m3"].to_numpy(),
            price_per_kwh=price,
            start_utc=start,
            online=online,
        )
        f, m = figures(st, [ep]), money_figures(st, [ep])
        rows.append((name, f, m, wall, cpu))
        print(name, f"{wall:.1f} s wall, {cpu:.1f} s CPU", flush=True)
    head = machine_header(
        "Money and motors: rules and optima at a two-rate tariff",
        f"python benchmarks/bench_money.py --days {args.days:g} --start {args.start} --seed {args.seed}",
        "numpy",
    )
    lines = [
        head,
        f"\nStation `default_motors` (two-rate tariff {st.tariff.timezone}, 6 starts/h, 10 min run and rest, "
        f"daily clean-out to {st.cleanout.level_m if st.cleanout else '-'} m), {args.days:g} days of generated "
        f"intake from {args.start}, on the physics. The constrained optimum plans the clean-out (a "
        "clean-out in every window, `control/cleanout.py`); the unconstrained optimum does not.\n",
        "| scenario | alarm records | energy [MWh] | energy corr. [MWh] | cost [EUR] | EUR/m³ | limit violations | "
        "starts/pump/day (max) | worst hour | shortest run [min] | clean-outs done / missed | wall [s] | CPU [s] |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, f, m, wall, cpu in rows:
        run = m["shortest_run_s"]
        lines.append(
            f"| {name} | {f['alarm_records']} | {f['energy_mwh']:.3f} | {f['energy_corrected_mwh']:.3f} | "
            f"{m['cost']:.1f} | {m['cost_per_m3']:.4f} | {m['limit_violations']} | "
            f"{m['starts_per_pump_day_max']:.1f} | {m['worst_hour_starts']} | "
            f"{'-' if run is None else f'{run / 60:.0f}'} | {m['cleanouts_done']} / {m['cleanouts_missed']} | {wall:.0f} | {cpu:.1f} |"
        )
    if args.only is not None:
        print("\n".join(lines[-(len(rows) + 2) :]))
        return
    write_result("money", "\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
