"""Issue 23: how strongly a trained policy reacts to the level and to the intake, on the test observations.

    python experiments/repro23/sensitivity.py --data out/repro23/data --runs RUN_DIR [RUN_DIR ...]

For every test step (recorded level, pumps online, intake, forecasts; the set-points of the
record), the policy's mean action is taken as it is, with the level 0.1 m higher, and with the
intake 500 m³/h higher — the intake column and every forecast column together (a forecast
column holds an intake too: the agent should read the same wetter future from both). The
mean change of the summed set-point [-] per unit shows which input drives the policy; the
share of the change that comes from the forecast columns alone shows how much it leans on them.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from wetwell.control.ppo.policy import PPOPolicy, load_policy
from wetwell.emulator.episodes import EpisodeBank, load_bank
from wetwell.observation import ObsLayout, ObsSource

DH_M = 0.1
DQ_M3H = 500.0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path, required=True)
    ap.add_argument("--runs", type=Path, nargs="+", required=True)
    ap.add_argument("--station", type=Path, default=None)
    ap.add_argument("--every", type=int, default=5, help="every n-th test step [-]")
    args = ap.parse_args()
    from wetwell.config import default_station_path, load_station

    station = load_station(args.station or default_station_path())
    out = {}
    for run in args.runs:
        policy = load_policy(run / "policy" if (run / "policy").is_dir() else run, station)
        layout = ObsLayout.for_names(station, policy.meta.obs_names)
        bank = load_bank(args.data, station, layout.variant, layout.horizon or None).select("test")
        rows = np.concatenate([np.arange(a, a + n) for a, n in zip(bank.start, bank.length, strict=True)])
        rows = rows[:: args.every]
        out[str(run)] = {
            "variant": layout.variant,
            "rows": int(rows.size),
            **response(policy, layout, bank, rows),
        }
        print(json.dumps({str(run): out[str(run)]}))


def response(policy: PPOPolicy, layout: ObsLayout, bank: EpisodeBank, rows: np.ndarray) -> dict[str, float]:
    """Mean change of the summed mean set-point per metre of level and per 1,000 m³/h of intake."""
    rated = np.asarray(layout.rated_kw)

    def obs(level: np.ndarray, q: np.ndarray, fc: np.ndarray) -> np.ndarray:
        src = ObsSource(level, bank.online[rows].astype(float), q, bank.power_kw[rows] / rated, fc)
        return layout.fill(np.empty((rows.size, layout.obs_dim)), src)

    h, q, fc = bank.level_m[rows], bank.inflow_m3h[rows], bank.forecast[rows]
    base = policy.act(obs(h, q, fc)).sum(axis=1)
    d_level = (policy.act(obs(h + DH_M, q, fc)).sum(axis=1) - base) / DH_M
    d_intake = (policy.act(obs(h, q + DQ_M3H, fc + DQ_M3H)).sum(axis=1) - base) / (DQ_M3H / 1000.0)
    d_intake_now = (policy.act(obs(h, q + DQ_M3H, fc)).sum(axis=1) - base) / (DQ_M3H / 1000.0)
    return {
        "mean_action_sum": float(base.mean()),
        "d_action_per_m_level": float(d_level.mean()),
        "d_action_per_1000_m3h_intake_and_forecasts": float(d_intake.mean()),
        "d_action_per_1000_m3h_intake_column_only": float(d_intake_now.mean()),
    }


if __name__ == "__main__":
    main()
