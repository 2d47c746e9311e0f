"""Benchmark: one simulated year of the virtual station under today's rules (target < 60 s, one core).

    .venv/bin/python benchmarks/bench_station.py [--days 365] [--repeats 3]

Pins BLAS to one thread so the figure is a one-core figure. Writes
``benchmarks/results/station.md``.
"""

from __future__ import annotations

import argparse
import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from common import machine_header, median_time, write_result  # noqa: E402

from wetwell.config import default_station_path, load_station  # noqa: E402
from wetwell.station.simulate import simulate_history  # noqa: E402

TARGET_S = 60.0


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--days", type=float, default=365.0)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    station = load_station(default_station_path())
    results = []
    med, runs = median_time(
        lambda: results.append(simulate_history(station, args.days, seed=0)), args.repeats
    )
    s = results[-1].summary
    per_year = med * 365.0 / args.days
    verdict = "PASS" if per_year < TARGET_S else "FAIL"
    text = machine_header(
        "Virtual station benchmark",
        f".venv/bin/python benchmarks/bench_station.py --days {args.days:g} --repeats {args.repeats}",
        "numpy",
        "pandas",
    )
    text += (
        f"\n## Result: {verdict} (target: one simulated year < {TARGET_S:.0f} s on one core)\n\n"
        "| what | median [s] | runs [s] |\n|---|---|---|\n"
        f"| simulate {args.days:g} days (intake, rules, physics, historian) | **{med:.1f}** | "
        + ", ".join(f"{r:.1f}" for r in runs)
        + f" |\n\nPer simulated year: {per_year:.1f} s. Control step {station.step_s:g} s, "
        f"{station.control.physics_substeps} physics substeps, {s['records']:,} SCADA records written.\n\n"
        "The run's figures: "
        + ", ".join(f"{k} = {v:.4g}" for k, v in s.items() if isinstance(v, float))
        + "\n"
    )
    write_result("station", text)


if __name__ == "__main__":
    main()
