"""`make bench`: run every benchmark script in turn; each writes benchmarks/results/<name>.md.

    .venv/bin/python benchmarks/run_all.py [NAME ...]    # e.g. `ppo ingest`; default: all

Each script runs in its own interpreter with its default (reduced where stated) sizes. A
failing script does not stop the others; the exit code is 1 if any failed. The total must
stay under 20 minutes on the project's 2-core machine (issue 10); the summary says if not.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).parent
BUDGET_S = 20 * 60


def main(argv: list[str]) -> int:
    scripts = sorted(HERE.glob("bench_*.py"))
    if argv:
        wanted = {a.removeprefix("bench_").removesuffix(".py") for a in argv}
        unknown = wanted - {p.stem.removeprefix("bench_") for p in scripts}
        if unknown:
            print(
                f"no benchmark named {', '.join(sorted(unknown))}; have: "
                + ", ".join(p.stem.removeprefix("bench_") for p in scripts)
            )
            return 2
        scripts = [p for p in scripts if p.stem.removeprefix("bench_") in wanted]
    load = " ".join(f"{x:.2f}" for x in os.getloadavg())
    print(f"running {len(scripts)} benchmark(s); load average {load} on {os.cpu_count()} cores", flush=True)
    times: list[tuple[str, int, float]] = []
    t_all = time.perf_counter()
    for script in scripts:
        print(f"\n=== {script.name} ===", flush=True)
        t0 = time.perf_counter()
        rc = subprocess.call([sys.executable, str(script)], cwd=HERE)
        times.append((script.name, rc, time.perf_counter() - t0))
        print(f"=== {script.name}: exit {rc}, {times[-1][2]:.0f} s ===", flush=True)
    total = time.perf_counter() - t_all
    print("\n| script | exit | wall [s] |\n|---|---|---|")
    for name, rc, wall in times:
        print(f"| {name} | {rc} | {wall:.0f} |")
    print(f"| total | | {total:.0f} |")
    if total > BUDGET_S:
        print(f"over budget: {total / 60:.1f} min > {BUDGET_S / 60:.0f} min")
    failed = [name for name, rc, _ in times if rc != 0]
    if failed:
        print("failed: " + ", ".join(failed))
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
