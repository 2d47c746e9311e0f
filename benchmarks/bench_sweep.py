"""Ray's overhead on a sweep: 4 toy jobs back to back in this process vs a local Ray sweep.

Target (issue 9): on this 2-core machine the sweep takes at most 1.3× the back-to-back time.
The sweep time includes starting and stopping the embedded Ray (what `wetwell sweep` does);
the time with a Ray already running is reported too. Each job trains the toy tank with BLAS
pinned to one thread (PPOConfig.blas_threads = 1), so two jobs can share two cores.

    .venv/bin/python benchmarks/bench_sweep.py [--iterations 400] [--repeats 2]
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from common import RESULTS_DIR, machine_header, write_result  # noqa: E402

from wetwell.sweep.job import run_job  # noqa: E402
from wetwell.sweep.runner import ray_session, run_sweep  # noqa: E402
from wetwell.sweep.spec import expand, parse_sweep  # noqa: E402

TARGET = 1.3
KEEP = "## Trade-off sweep"


def _load() -> str:
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--iterations", type=int, default=400)
    ap.add_argument("--jobs", type=int, default=4)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--num-cpus", type=int, default=2)
    args = ap.parse_args()

    spec = parse_sweep(
        {
            "name": "bench",
            "base": {"source": "toy", "iterations": args.iterations, "eval_every": 50},
            "grid": {"seed": list(range(args.jobs))},
        }
    )
    work = Path(tempfile.mkdtemp(prefix="bench_sweep_"))
    jobs = expand(spec, work)
    load_before = _load()
    seq, cold, warm = [], [], []
    job_walls: list[float] = []
    try:
        for r in range(args.repeats):
            t0 = time.perf_counter()
            for job in jobs:
                doc = run_job(job, work / f"seq{r}" / job.job_id, None)
                job_walls.append(doc["job_wall_s"])
            seq.append(time.perf_counter() - t0)
            print(f"repeat {r}: back to back {seq[-1]:.1f} s", flush=True)

            t0 = time.perf_counter()
            run_sweep(spec, work, work / f"cold{r}", num_cpus=args.num_cpus, progress=False)
            cold.append(time.perf_counter() - t0)
            print(f"repeat {r}: sweep with Ray start/stop {cold[-1]:.1f} s", flush=True)

            with ray_session(num_cpus=args.num_cpus):
                t0 = time.perf_counter()
                run_sweep(spec, work, work / f"warm{r}", progress=False)
                warm.append(time.perf_counter() - t0)
            print(f"repeat {r}: sweep on a running Ray {warm[-1]:.1f} s", flush=True)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    load_after = _load()

    s, c, w = statistics.median(seq), statistics.median(cold), statistics.median(warm)
    verdict = "PASS" if c <= TARGET * s else "FAIL"
    cmd = f".venv/bin/python benchmarks/bench_sweep.py --iterations {args.iterations} --jobs {args.jobs} --repeats {args.repeats}"
    text = machine_header("Sweep overhead: Ray vs back to back", cmd, "ray", "numpy")
    text += (
        f"Load average (1, 5, 15 min) before the runs: {load_before}, after: {load_after}\n\n"
        f"Jobs: {args.jobs} toy-tank PPO runs (`wetwell.control.ppo.toy`), {args.iterations} iterations each, "
        f"evaluation every 50, seeds 0–{args.jobs - 1}; one job ≈ {statistics.median(job_walls):.1f} s alone. "
        f"Local Ray: num_cpus={args.num_cpus}, no dashboard, 200 MB object store, one CPU per task.\n\n"
        f"## Result: {verdict} (target: sweep ≤ {TARGET}× back to back)\n\n"
        "| run | wall [s] (median) | runs | ratio to back to back |\n|---|---|---|---|\n"
        f"| back to back, in process | {s:.1f} | {', '.join(f'{x:.1f}' for x in seq)} | 1.00 |\n"
        f"| `run_sweep`, Ray started and stopped | {c:.1f} | {', '.join(f'{x:.1f}' for x in cold)} | **{c / s:.2f}** |\n"
        f"| `run_sweep` on a running Ray | {w:.1f} | {', '.join(f'{x:.1f}' for x in warm)} | {w / s:.2f} |\n\n"
        f"Ray start + stop costs ≈ {c - w:.1f} s here; the rest of the difference from the ideal "
        f"{1 / min(args.num_cpus, args.jobs):.2f}× is the share of the cores other processes take and "
        "per-task start-up (worker spawn, imports).\n"
    )
    # The trade-off sweep's section (written by hand from a real sweep) survives a re-run.
    old = RESULTS_DIR / "sweep.md"
    if old.is_file() and KEEP in old.read_text():
        text += "\n" + KEEP + old.read_text().split(KEEP, 1)[1]
    write_result("sweep", text)
    return 0 if verdict == "PASS" else 1


if __name__ == "__main__":
    sys.exit(main())
