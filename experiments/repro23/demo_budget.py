"""Issue 23: the demo's training (its three departures, under the supervisor, 2,000 iterations)
with and without ending a training episode at its first alarm, on the data ``prepare.py`` builds.

    python experiments/repro23/demo_budget.py --data out/repro23/data --emulator out/repro23/emulator \\
        --out out/repro23-demo-budget [--forecasts probabilistic] [--seeds 0] [--iterations 2000]

``wetwell demo`` trains as the first of these (``terminate_on_alarm`` true, the paper's rule).
Each run is then evaluated as ``evaluate_runs.py`` evaluates a sweep job (under the supervisor,
on the emulator and on the physics, the 13 test episodes); the table goes to ``OUT/table.md``,
the figures to ``OUT/results.json``.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import asdict
from pathlib import Path

from evaluate_runs import run_both  # type: ignore[import-not-found]

from wetwell.control.ppo.policy import PolicyController, load_policy
from wetwell.control.ppo.train import PPOConfig, train
from wetwell.emulator.model import load_emulator
from wetwell.evaluate.evaluate import deployed_limits
from wetwell.evaluate.scenarios import Supervised, load_test_episodes
from wetwell.observation import ObsLayout
from wetwell.pipeline import DEMO_TRAINING
from wetwell.stages import build_envs


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path, required=True)
    ap.add_argument("--emulator", type=Path, required=True)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--forecasts", default="probabilistic", choices=("none", "probabilistic", "perfect"))
    ap.add_argument("--seeds", type=int, nargs="+", default=[0])
    ap.add_argument("--iterations", type=int, default=2000)
    ap.add_argument("--eval-every", type=int, default=500)
    args = ap.parse_args()
    emulator = load_emulator(args.emulator)
    station = emulator.station
    limits, _ = deployed_limits(station)
    episodes = load_test_episodes(args.data, station, [args.forecasts])
    results_path = args.out / "results.json"
    results = json.loads(results_path.read_text()) if results_path.is_file() else {}
    if "rules" not in results:
        from wetwell.control.rules import RuleController

        results["rules"] = run_both(station, emulator, episodes, RuleController, None)
    for seed in args.seeds:
        for to_end in (False, True):
            name = f"{args.forecasts}-{'to_end' if to_end else 'first_alarm'}-s{seed}"
            if name in results:
                continue
            cfg = PPOConfig.validated(
                {**DEMO_TRAINING, "iterations": args.iterations, "seed": seed, "eval_every": args.eval_every},
                "demo_budget",
            )
            env, eval_env = build_envs(
                cfg,
                data_dir=args.data,
                emulator_dir=args.emulator,
                forecasts=args.forecasts,
                supervisor=limits,
                terminate_on_alarm=not to_end,
            )
            t = time.perf_counter()
            res = train(env, eval_env, cfg, args.out / name, progress=False)
            wall = time.perf_counter() - t
            policy = load_policy(args.out / name / "policy", station)
            layout = ObsLayout.for_names(station, policy.meta.obs_names)
            ctl = PolicyController(policy, layout.encode, layout.names)
            results[name] = {
                "seed": seed,
                "terminate_on_alarm": not to_end,
                "train_wall_s": wall,
                "final_eval_emulator_supervised": asdict(res.final_eval) if res.final_eval else None,
                **run_both(station, emulator, episodes, lambda c=ctl: Supervised(c, limits), args.forecasts),
            }
            results_path.parent.mkdir(parents=True, exist_ok=True)
            results_path.write_text(json.dumps(results, indent=1) + "\n")
            print(name, json.dumps(results[name]["physics"]), flush=True)
    rules = results["rules"]["physics"]
    rows = [
        "| run | trained to | physics: alarm records | physics: MWh | vs rules | starts/day | takeovers/day |",
        "|---|---|---|---|---|---|---|",
        f"| rules | – | {rules['alarm_records']} | {rules['energy_mwh']:.1f} | – | {rules['starts_per_day']:.1f} | – |",
    ]
    for name, r in results.items():
        if name == "rules":
            continue
        p = r["physics"]
        vs = 100.0 * (p["energy_mwh"] / rules["energy_mwh"] - 1.0)
        rows.append(
            f"| {name} | {'first alarm' if r['terminate_on_alarm'] else 'episode end'} | {p['alarm_records']} | "
            f"{p['energy_mwh']:.1f} | {vs:+.1f} % | {p['starts_per_day']:.1f} | {p['takeovers_per_day']:.1f} |"
        )
    (args.out / "table.md").write_text("\n".join(rows) + "\n")
    print("\n".join(rows))


if __name__ == "__main__":
    main()
