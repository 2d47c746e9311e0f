"""Where supervision changes an agent's energy: one trained agent raw and under the supervisor.

    python experiments/supervisor/cost_by_reason.py --demo demo-out --variant none

Runs the agent of ``DEMO/runs/VARIANT`` on the virtual station's physics over the demo's test
episodes twice, as ``wetwell evaluate`` runs it (``run_episode``): alone, and under the
``SafetySupervisor`` with the shipped tag map's limits (``deployed_limits``). Prints each run's
energy, alarm records and mean level, and the supervised run's steps and energy grouped by what
the supervisor did on that step: sent the policy's command untouched (``clean``), changed it by a
hard limit (``limited:<limit>``, e.g. the rate limit), or sent the fallback's or the guard's
command (``fallback:<reason>``).
"""

from __future__ import annotations

import argparse
import collections
from pathlib import Path
from typing import Any

from wetwell.alarm import above_alarm
from wetwell.control.base import Observation, PumpCommand
from wetwell.control.ppo.policy import load_policy_controller
from wetwell.emulator.model import load_emulator
from wetwell.evaluate.evaluate import deployed_limits
from wetwell.evaluate.scenarios import Supervised, load_test_episodes, run_episode
from wetwell.station.plant import VirtualStation


class Recording(Supervised):
    """:class:`Supervised`, keeping every step's Decision."""

    def __init__(self, *args: Any) -> None:
        super().__init__(*args)
        self.decisions: list[Any] = []

    def act(self, obs: Observation) -> PumpCommand:
        d = self.supervisor.decide(obs)
        self.fallback.append(d.fallback)
        self.decisions.append(d)
        return d.command


def kind(d: Any) -> str:
    if d.fallback:
        return "fallback:" + (d.reasons[0].split(":")[0] if d.reasons else "?")
    if d.limited:
        return "limited:" + ", ".join(sorted({limit_name(x) for x in d.limited}))
    return "clean"


def limit_name(note: str) -> str:
    """``power_frac rate-limited to ±0.5/step`` → ``power_frac rate-limited``; ``motor_limit:P1:…`` → ``motor_limit``."""
    head = note.split(" ")[0]
    return head.split(":")[0] if ":" in head else " ".join(note.split(" ")[:2])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--demo", type=Path, required=True, help="a `wetwell demo` output folder")
    ap.add_argument("--variant", default="none", choices=["none", "probabilistic", "perfect"])
    args = ap.parse_args()
    station = load_emulator(args.demo / "emulator").station
    limits, _ = deployed_limits(station)
    policy = args.demo / "runs" / args.variant / "policy"
    energy: collections.Counter[str] = collections.Counter()
    steps: collections.Counter[str] = collections.Counter()
    totals = {"raw": [0.0, 0, 0.0, 0], "supervised": [0.0, 0, 0.0, 0]}
    for ep in load_test_episodes(args.demo / "data", station, [args.variant]):
        raw = run_episode(VirtualStation(station), load_policy_controller(policy, station), ep, args.variant)
        rec = Recording(load_policy_controller(policy, station), limits)
        sup = run_episode(VirtualStation(station), rec, ep, args.variant)
        for name, r in (("raw", raw), ("supervised", sup)):
            t = totals[name]
            t[0] += float(r.energy_kwh.sum()) / 1000.0
            t[1] += int(above_alarm(r.level_m[1:], station.levels).sum())
            t[2] += float(r.level_m[1:].sum())
            t[3] += r.level_m.size - 1
        for k, d in enumerate(rec.decisions):
            energy[kind(d)] += float(sup.energy_kwh[k])
            steps[kind(d)] += 1
    for name, (mwh, alarms, level_sum, n) in totals.items():
        print(
            f"{name:11s} {mwh:8.2f} MWh  {alarms:5d} alarm records  level {level_sum / n:.2f} m  ({n} steps)"
        )
    print(f"{'supervised step':28s} {'steps':>7s} {'share':>6s} {'MWh':>8s} {'kWh/step':>9s}")
    total = sum(steps.values())
    for k in sorted(steps, key=lambda x: -steps[x]):
        print(
            f"{k:28s} {steps[k]:7d} {steps[k] / total:6.1%} {energy[k] / 1000.0:8.2f} {energy[k] / steps[k]:9.1f}"
        )


if __name__ == "__main__":
    main()
