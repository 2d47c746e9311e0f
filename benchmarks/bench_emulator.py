"""Speed of the batched emulator environment: steps per second, policy excluded.

Simulates the virtual station (default 30 days), ingests it, fits both kinds of emulator
(physics+gbt, the default, and the paper's pure GBT), then steps ``BatchedWetWellEnv`` with
1, 64 and 1024 slots under random actions (drawn beforehand), for each observation variant.
One core (BLAS limited to one thread); the figure is CPU time of this process
(``time.process_time``), so other work on a shared machine slows it less than wall time
would. Target: 64 slots ≥ 50,000 steps/s. Writes benchmarks/results/emulator.md.

    .venv/bin/python benchmarks/bench_emulator.py [--days 30] [--steps 2000]
"""

from __future__ import annotations

import argparse
import datetime as dt
import os
import platform
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import gymnasium
import lightgbm
import numpy as np
import yaml
from common import cpu_model, load_average

from wetwell.config import default_station_path, station_from_dict
from wetwell.data.ingest import ingest
from wetwell.emulator.env import BatchedWetWellEnv, EnvConfig
from wetwell.emulator.episodes import load_bank
from wetwell.emulator.fit import fit_emulator
from wetwell.station.simulate import simulate_history, write_history


def bench(env: BatchedWetWellEnv, steps: int, seed: int = 0) -> float:
    rng = np.random.default_rng(seed)
    env.reset(rng)
    actions = rng.random((min(steps, 200), env.n_envs, env.act_dim)).astype(np.float32)
    for a in actions[:20]:  # warm-up
        env.step(a)
    t0 = time.process_time()
    for k in range(steps):
        env.step(actions[k % len(actions)])
    return steps * env.n_envs / (time.process_time() - t0)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--days", type=float, default=30.0)
    ap.add_argument("--steps", type=int, default=2000, help="batched steps per measurement")
    ap.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "emulator.md")
    args = ap.parse_args()
    data = yaml.safe_load(default_station_path().read_text())
    data = {k: v for k, v in data.items() if not str(k).startswith("_")}
    data["scada"]["gap_tolerance_s"] = 1200  # bridge the recorder's 20-min intervals (docs/emulator.md)
    st = station_from_dict(data, "default + gap_tolerance_s 1200")
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        write_history(simulate_history(st, args.days, seed=0), root / "history.parquet")
        ingest(root / "history.parquet", st, root / "data")
        fits = {
            k: fit_emulator(root / "data", st, root / k, kind=k, checks=False) for k in ("physics+gbt", "gbt")
        }
        banks = {v: load_bank(root / "data", st, v).select("train") for v in ("none", "perfect")}
        rows = []
        for kind, fit in fits.items():
            for variant, bank in banks.items():
                for n in (1, 64, 1024):
                    steps = args.steps if n < 1024 else max(args.steps // 10, 50)
                    env = BatchedWetWellEnv(fit.emulator, bank, EnvConfig(), n)
                    rows.append((kind, variant, n, env.obs_dim, bench(env, steps)))
                    print(rows[-1])
    trees = fits["gbt"].emulator.trees
    lines = [
        "# Batched emulator environment: speed",
        "",
        f"Date: {dt.date.today().isoformat()} · CPU: {cpu_model()} · cores: {os.cpu_count()} (one used) · "
        f"Python {platform.python_version()} · numpy {np.__version__} · LightGBM {lightgbm.__version__} · "
        f"Gymnasium {gymnasium.__version__}",
        "",
        f"Load average at the end (1/5/15 min): {load_average()} on {os.cpu_count()} cores.",
        "",
        f"Emulators fitted on {args.days:g} simulated days: physics+gbt (the identified physics — the drives' "
        "power loop inverted and the parallel operating point, `wetwell.station.hydraulics` — plus a residual "
        f"GBT) and the pure GBT (outflow model {trees.n_trees} trees of depth {trees.depth}, "
        f"{trees.split_feature.size} distinct splits), trees evaluated in numpy (`wetwell.emulator.trees`). "
        "Random actions drawn beforehand; the policy is not timed. Auto-resets (alarms end episodes under "
        "random actions) are included. Steps/s = slots × steps / CPU seconds of the process.",
        "",
        "| emulator | observation | slots | obs_dim | env steps/s |",
        "|---|---|---:|---:|---:|",
        *(f"| {k} | {v} | {n} | {d} | {sps:,.0f} |" for k, v, n, d, sps in rows),
        "",
        "Target (issue 5): 64 slots ≥ 50,000 steps/s. The probabilistic variant has the layout of",
        "`perfect` with 3·H forecast columns instead of H; its cost differs only in the gather of",
        "those columns. Reproduce: `.venv/bin/python benchmarks/bench_emulator.py`.",
        "",
    ]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(lines))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
