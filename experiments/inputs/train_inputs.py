"""Train one agent with its forecast inputs in another form (``wetwell.sweep.inputs``), as
``wetwell train`` would, with the clock, prices and the supervisor (issues 17 and 23).

    python experiments/inputs/train_inputs.py --data D/data --emulator D/emulator --out RUN \\
        --inputs delta --clock --price-steps 20 --supervised --iterations 2000 \\
        --set reward.objective=cost --set learning_rate=5e-4 ...

Prints the run's summary as JSON (the final evaluation on the emulator's test episodes).
Such a policy is an experiment: ``wetwell evaluate`` and the service know only the standard
layout (``ObsLayout.for_names``); the evaluation pass here is the training's own.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import yaml

from wetwell.control.ppo.train import PPOConfig, train
from wetwell.emulator.episodes import read_forecasts
from wetwell.emulator.model import load_emulator
from wetwell.evaluate.evaluate import deployed_limits
from wetwell.stages import build_envs
from wetwell.sweep.inputs import INPUTS, forecast_input_layout


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path, required=True)
    ap.add_argument("--emulator", type=Path, required=True)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--inputs", choices=INPUTS, required=True)
    ap.add_argument("--clock", action="store_true")
    ap.add_argument("--price-steps", type=int, default=None)
    ap.add_argument("--supervised", action="store_true")
    ap.add_argument("--iterations", type=int, default=2000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--set", dest="sets", action="append", default=[], help="KEY=VALUE (PPOConfig)")
    a = ap.parse_args()
    overrides = {k: yaml.safe_load(v) for k, v in (s.split("=", 1) for s in a.sets)}
    cfg = PPOConfig.validated({**overrides, "iterations": a.iterations, "seed": a.seed}, "--set")
    station = load_emulator(a.emulator).station
    horizon = read_forecasts(a.data)[1]
    layout = forecast_input_layout(station, horizon, a.inputs, clock=a.clock, price_steps=a.price_steps)
    options = {"layout": layout}
    if a.supervised:
        options["supervisor"] = deployed_limits(station)[0]
    env, eval_env = build_envs(
        cfg, data_dir=a.data, emulator_dir=a.emulator, forecasts="probabilistic", **options
    )
    result = train(env, eval_env, cfg, a.out, progress=False)
    fe = result.final_eval
    print(
        json.dumps(
            {
                "run": str(a.out),
                "inputs": a.inputs,
                "obs": len(env.obs_names),
                "supervised": a.supervised,
                "iterations": result.iterations,
                "eval": None
                if fe is None
                else {"reward": fe.reward, "alarms": fe.alarms, "energy_kwh": fe.energy_kwh},
            }
        )
    )


if __name__ == "__main__":
    main()
