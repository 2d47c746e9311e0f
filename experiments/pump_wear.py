"""The pump-wear demonstration of the fine-tuning loop (docs/service.md), kept out of the package.

``python experiments/pump_wear.py OUT [months] [base_iterations] [iterations]``: the running
policy with and without monthly fine-tuning on a virtual station whose pumps wear.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from wetwell.config import Station
from wetwell.emulator.env import make_batched_env
from wetwell.service.finetune import finetune, trajectory_record, write_service_log


def pump_wear_demo(
    out: str | Path,
    station: Station,
    *,
    months: int = 4,
    days_per_month: float = 30.0,
    wear_per_month: float = 0.08,
    base_iterations: int = 300,
    iterations: int = 100,
    seed: int = 0,
    say: Callable[[str], None] = print,
) -> dict[str, Any]:
    """The pump-wear demonstration: the running policy with and without monthly fine-tuning.

    A base policy is trained on an emulator fitted to ``days_per_month`` of the unworn station.
    Then, month ``m`` = 1..``months``, the virtual station's pumps are worn by
    ``m · wear_per_month`` (best efficiency × (1 − wear)) and both arms run the month on the
    same seeded intake and outages: *frozen* keeps the base policy; *finetuned* runs its
    current policy, then fine-tunes it on that month's log with month 0's record as
    ``history`` (:func:`finetune`) and runs the promoted policy next month. Figures per month and arm: energy [kWh], kWh/m³, alarm steps.
    Writes ``out/demo.json``.
    """
    from wetwell.control.ppo.policy import load_policy_controller
    from wetwell.control.ppo.train import PPOConfig, train
    from wetwell.control.rules import RuleController
    from wetwell.data.ingest import ingest
    from wetwell.emulator.fit import fit_emulator
    from wetwell.service.tags import default_tagmap_path, load_tagmap
    from wetwell.station.intake import generate_intake
    from wetwell.station.plant import VirtualStation
    from wetwell.station.scada import maintenance_online
    from wetwell.station.simulate import run_closed_loop

    root = Path(out)
    root.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    n = int(round(days_per_month * 86400.0 / station.step_s))
    t0 = pd.Timestamp("2024-01-01", tz="UTC")
    level0 = station.virtual.initial_level_m or station.levels.setpoint_m

    def month_inputs(m: int) -> tuple[pd.Timestamp, np.ndarray, np.ndarray]:
        start = t0 + pd.Timedelta(days=m * days_per_month)
        q = generate_intake(station.virtual.intake, start, n, station.step_s, rng)["inflow_m3h"].to_numpy()
        return (
            start,
            q,
            maintenance_online(n, station.n_pumps, station.step_s, station.virtual.maintenance, rng),
        )

    say("month 0: the unworn station under the rules → emulator → base policy")
    start, q, online = month_inputs(0)
    traj = run_closed_loop(VirtualStation(station), RuleController(), q, online, level0)
    trajectory_record(traj, station, start).to_parquet(root / "month0.parquet", index=False)
    ingest(root / "month0.parquet", station, root / "data0", overwrite=True)
    fit_emulator(root / "data0", station, root / "emulator0", checks=False)
    cfg = PPOConfig(iterations=base_iterations, seed=seed)
    env = make_batched_env(
        data_dir=root / "data0",
        emulator_dir=root / "emulator0",
        forecasts="none",
        n_envs=cfg.n_envs,
        station=station,
    )
    base = train(env, None, cfg, root / "base", progress=False).policy_dir
    tagmap = load_tagmap(default_tagmap_path(), station)
    current = base
    rows: list[dict[str, Any]] = []
    for m in range(1, months + 1):
        wear = min(m * wear_per_month, 0.9)
        start, q, online = month_inputs(m)
        row: dict[str, Any] = {"month": m, "wear_frac": wear}
        for arm, pol in (("frozen", base), ("finetuned", current)):
            tr = run_closed_loop(
                VirtualStation(station, wear_frac=wear),
                load_policy_controller(pol, station),
                q,
                online,
                level0,
            )
            pumped_m3 = float(tr["outflow_m3h"].sum() * station.step_s / 3600.0)
            energy = float(tr["energy_kwh"].sum())
            row[arm] = {
                "energy_kwh": energy,
                "kwh_per_m3": energy / pumped_m3,
                "alarm_steps": int((tr["level_m"] > station.levels.alarm_m).sum()),
                "policy": str(pol),
            }
            if arm == "finetuned":
                log = write_service_log(
                    root / f"log{m}.sqlite", trajectory_record(tr, station, start), station
                )
                # The month-0 rules record as history: a policy may leave a pump unused for a
                # month, and the power model needs every pump's curve (fit_power refuses otherwise).
                res = finetune(
                    log,
                    pol,
                    root / "emulator0",
                    root / f"ft{m}",
                    station,
                    tagmap,
                    history=root / "month0.parquet",
                    iterations=iterations,
                    seed=seed + m,
                )
                row["promoted"], row["reason"] = res.promoted, res.decision["reason"]
                if res.policy_dir is not None:
                    current = res.policy_dir
        say(json.dumps(row))
        rows.append(row)
    doc = {
        "months": months,
        "days_per_month": days_per_month,
        "wear_per_month": wear_per_month,
        "base_iterations": base_iterations,
        "iterations": iterations,
        "rows": rows,
    }
    (root / "demo.json").write_text(json.dumps(doc, indent=2) + "\n")
    return doc


if __name__ == "__main__":  # python experiments/pump_wear.py OUT [months] [base_iterations] [iterations]
    import sys

    from wetwell.config import default_station_path, load_station

    args = sys.argv[1:]
    if not args:
        raise SystemExit("usage: python experiments/pump_wear.py OUT [months] [base_iterations] [iterations]")
    ints = [int(a) for a in args[1:]]
    kw = dict(zip(("months", "base_iterations", "iterations"), ints, strict=False))
    pump_wear_demo(args[0], load_station(default_station_path()), **kw)  # type: ignore[arg-type]
