"""Issue 23: where a trained ablation policy's alarm records come from.

    python experiments/repro23/alarm_origin.py --job out/repro23-sweep/jobs/JOB_ID

For one finished sweep job, on its own emulator and data (no supervisor):

1. the final policy's deterministic pass (Beta means, as the evaluation acts) against a pass
   that samples its Betas, over the test episodes; and the share of U-shaped Betas
   (α < 1 and β < 1), where the mean is an action the policy does not sample;
2. the same deterministic pass over the *training* episodes, run as the evaluation runs test
   episodes (full length, from the recorded level, no termination): alarm entries per day;
3. the entries per simulated day in the training rollouts themselves (``curves.csv``:
   ``alarms_train``, each an episode ended by the alarm), for comparison.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pandas as pd

from wetwell.control.ppo.policy import load_policy
from wetwell.emulator.env import EnvConfig, EvalWetWellEnv
from wetwell.emulator.episodes import load_bank
from wetwell.emulator.model import load_emulator


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--job", type=Path, required=True, help="a finished sweep job's folder")
    ap.add_argument("--seed", type=int, default=0, help="seed of the sampled pass")
    args = ap.parse_args()
    cfg = json.loads((args.job / "job.json").read_text())["config"]
    emulator = load_emulator(cfg["emulator"])
    st = emulator.station
    policy = load_policy(args.job / "run" / "policy", st)
    rng = np.random.default_rng(args.seed)
    out: dict[str, dict[str, float]] = {}
    for split in ("test", "train"):
        bank = load_bank(cfg["data"], st, cfg["forecasts"]).select(split)
        env = EvalWetWellEnv(emulator, bank, EnvConfig())
        seen: list[tuple[np.ndarray, np.ndarray]] = []

        def mean_act(obs: np.ndarray, seen: list[tuple[np.ndarray, np.ndarray]] = seen) -> np.ndarray:
            a, b = policy.beta_params(obs)
            seen.append((a, b))
            return a / (a + b)

        modes = {"mean": mean_act}
        if split == "test":
            modes["sample"] = lambda obs: rng.beta(*policy.beta_params(obs))
        for mode, act in modes.items():
            d = env.evaluate_detail(act)
            days = d["steps"] * st.step_s / 86400.0
            out[f"{split}, {mode}"] = {
                "days": days,
                "alarm_records": d["alarms"],
                "alarm_entries": d["alarm_events"],
                "entries_per_day": d["alarm_events"] / days,
                "energy_mwh": d["energy_kwh"] / 1000.0,
            }
        if split == "test":
            a = np.concatenate([x[0] for x in seen])
            b = np.concatenate([x[1] for x in seen])
            out["test, mean"]["u_shaped_share"] = float(((a < 1) & (b < 1)).mean())
    curves = pd.read_csv(args.job / "run" / "curves.csv")
    days = float(curves["env_steps"].iloc[-1]) * st.step_s / 86400.0
    per_block = curves.groupby((curves["iteration"] - 1) // 1000)["alarms_train"].agg(["sum", "size"])
    per_block = per_block[per_block["size"] == 1000]  # whole blocks of 1,000 iterations
    block = per_block["sum"] / (days / len(curves) * 1000)
    out["training rollouts"] = {
        "days": days,
        "alarm_entries": float(curves["alarms_train"].sum()),
        "entries_per_day": float(curves["alarms_train"].sum()) / days,
        "entries_per_day_min_block": float(block.min()),
        "entries_per_day_max_block": float(block.max()),
        "episodes_ended_by_alarm_share": float(
            curves["alarms_train"].sum() / max(curves["episodes_ended"].sum(), 1)
        ),
    }
    for k, v in out.items():
        print(f"{k:18s} " + ", ".join(f"{n} {x:.4g}" for n, x in v.items()))
    (args.job / "alarm_origin.json").write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()
