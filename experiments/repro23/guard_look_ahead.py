"""Issue 23: sweep jobs deployed on the physics under each ``guard_look_ahead`` of the high guard,
side by side: ``off`` (the level alone), ``rise`` (the level one step ahead at the last step's
rise) and ``command`` (the level the command about to be sent would leave after one step).

    python experiments/repro23/guard_look_ahead.py --sweep out/repro23-sweep --data out/repro23/data \\
        --emulator out/repro23/emulator --out experiments/repro23/results/guard_look_ahead.json JOB_ID ...

Each job's final policy runs as ``evaluate_runs.py`` runs it (``wetwell evaluate``'s supervisor, the
built-in tag map's limits, the 13 test episodes, full length), once per mode.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from wetwell.control.ppo.policy import PolicyController, load_policy
from wetwell.emulator.model import load_emulator
from wetwell.evaluate.evaluate import deployed_limits
from wetwell.evaluate.kpis import figures
from wetwell.evaluate.scenarios import Supervised, load_test_episodes, run_episode
from wetwell.observation import ObsLayout
from wetwell.station.plant import VirtualStation

KEEP = ("alarm_records", "energy_mwh", "takeovers_per_day", "starts_per_day")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sweep", type=Path, required=True)
    ap.add_argument("--data", type=Path, required=True)
    ap.add_argument("--emulator", type=Path, required=True)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("jobs", nargs="+")
    args = ap.parse_args()
    station = load_emulator(args.emulator).station
    base, _ = deployed_limits(station)
    episodes = load_test_episodes(args.data, station, ["none", "probabilistic", "perfect"])
    out = {}
    for job in args.jobs:
        folder = args.sweep / "jobs" / job
        variant = json.loads((folder / "job.json").read_text())["config"]["forecasts"]
        policy = load_policy(folder / "run" / "policy", station)
        layout = ObsLayout.for_names(station, policy.meta.obs_names)
        for mode in ("off", "rise", "command"):
            limits = base.model_copy(update={"guard_look_ahead": mode})
            runs = [
                run_episode(
                    VirtualStation(station),
                    Supervised(PolicyController(policy, layout.encode, layout.names), limits),
                    ep,
                    variant,
                )
                for ep in episodes
            ]
            f = figures(station, runs)
            out[f"{job} guard_look_ahead={mode}"] = {k: f[k] for k in KEEP}
            print(job, mode, out[f"{job} guard_look_ahead={mode}"], flush=True)
    args.out.write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()
