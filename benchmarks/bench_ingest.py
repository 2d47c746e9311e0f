"""Benchmark: ingest a SCADA history the size of the paper's (470,962 records) in under 10 s.

Synthesises a canonical export (irregular 2/3/5+ min sampling, 5 pumps, a few outages) in a
temp folder, then times

* ``wetwell.data.ingest.ingest`` on the CSV (median of 3) and on the same data as Parquet;
* a "plain script" peer, the way a user would do it with pandas alone:
  ``read_csv(parse_dates=...)`` → ``set_index`` → ``resample("2min").mean()``.

Peak memory is measured in a fresh interpreter (the high-water RSS ``VmHWM``, and the
``tracemalloc`` peak of Python/NumPy allocations), so the synthesis does not count.
A second, large export (``--large``, 5 M records, ≈ 550 MB of CSV; issue 14) is ingested
once in a fresh interpreter: its wall time, CPU time and peak RSS against the targets ≤ 60 s
and ≤ 2 GB. The exports are written as a historian prints them (values to 3 decimals, ISO
times with their UTC offset; :func:`write_csv`). Writes ``benchmarks/results/ingest.md``.

    .venv/bin/python benchmarks/bench_ingest.py [--records 470962] [--large 5000000]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.csv as pcsv
from common import cpu_model, median_time

from wetwell.config import default_station_path, load_station
from wetwell.data.ingest import ingest
from wetwell.data.resample import resample_time_weighted
from wetwell.data.synthetic import synthetic_history

PAPER_RECORDS = 470_962  # DIGEST §1
TARGET_S = 10.0
LARGE_RECORDS = 5_000_000  # issue 14: a large utility export
LARGE_TARGET_S = 60.0
LARGE_TARGET_MB = 2048.0
RESULTS = Path(__file__).parent / "results" / "ingest.md"

_MEMORY_CHILD = """
import json, resource, sys, time, tracemalloc
from pathlib import Path
from wetwell.config import default_station_path, load_station
from wetwell.data.ingest import ingest

def high_water_mb():
    # VmHWM belongs to this process image; ru_maxrss would carry the parent's peak across exec.
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024

station = load_station(default_station_path())
base = high_water_mb()
trace = sys.argv[3] == "trace"
if trace:
    tracemalloc.start()
t0, c0 = time.perf_counter(), resource.getrusage(resource.RUSAGE_SELF)
ingest(sys.argv[1], station, sys.argv[2], overwrite=True)
wall = time.perf_counter() - t0
c1 = resource.getrusage(resource.RUSAGE_SELF)
cpu = (c1.ru_utime - c0.ru_utime) + (c1.ru_stime - c0.ru_stime)
traced = tracemalloc.get_traced_memory()[1] / 2**20 if trace else 0.0
print(json.dumps({"base_mb": base, "peak_mb": high_water_mb(), "traced_mb": traced, "wall_s": wall,
                  "cpu_s": cpu, "sys_s": c1.ru_stime - c0.ru_stime}))
"""


def write_csv(history: pd.DataFrame, path: Path) -> None:
    """``history`` as a historian exports it: 3 decimals, ISO times with offset, ``,`` between fields."""
    frame = history.copy()
    for c in frame.columns[1:]:
        if frame[c].dtype.kind == "f":
            frame[c] = frame[c].round(3)
    frame["timestamp"] = frame["timestamp"].dt.strftime("%Y-%m-%d %H:%M:%S+00:00")
    pcsv.write_csv(
        pa.Table.from_pandas(frame, preserve_index=False), path, pcsv.WriteOptions(quoting_style="none")
    )


def plain_script(path: Path, step: str) -> pd.DataFrame:
    """What a user would write with pandas alone (no checks, no validity, mean of samples per bin)."""
    frame = pd.read_csv(path, parse_dates=["timestamp"])
    return frame.set_index("timestamp").sort_index().resample(step).mean()


def memory(path: Path, out: Path, mode: str) -> dict[str, float]:
    run = subprocess.run(
        [sys.executable, "-c", _MEMORY_CHILD, str(path), str(out), mode],
        capture_output=True,
        text=True,
        check=True,
    )
    return json.loads(run.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--records", type=int, default=PAPER_RECORDS)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--large", type=int, default=LARGE_RECORDS, help="records of the large run (0: skip)")
    args = parser.parse_args()

    station = load_station(default_station_path())
    load_before = os.getloadavg()[0]
    with tempfile.TemporaryDirectory(prefix="bench-ingest-") as tmp:
        root = Path(tmp)
        t0 = time.perf_counter()
        history = synthetic_history(station, args.records, np.random.default_rng(args.seed), outages=40)
        csv_path = root / "scada.csv"
        pq_path = root / "scada.parquet"
        write_csv(history, csv_path)
        history.to_parquet(pq_path, index=False)
        synth_s = time.perf_counter() - t0
        size_mb = csv_path.stat().st_size / 2**20
        dt = history["timestamp"].diff().dt.total_seconds().to_numpy()[1:]
        shares = {
            "2 min": float(np.mean(dt == 120)),
            "3 min": float(np.mean(dt == 180)),
            "4 min": float(np.mean(dt == 240)),
            "> 5 min": float(np.mean(dt > 300)),
        }

        results: dict[str, object] = {}

        def ours_csv() -> None:
            results["csv"] = ingest(csv_path, station, root / "out-csv", overwrite=True)

        def ours_parquet() -> None:
            results["parquet"] = ingest(pq_path, station, root / "out-pq", overwrite=True)

        step = f"{int(station.step_s)}s"

        def peer() -> None:
            results["peer"] = plain_script(csv_path, step)

        ours_med, ours_all = median_time(ours_csv)
        pq_med, pq_all = median_time(ours_parquet)
        peer_med, peer_all = median_time(peer)
        mem = memory(csv_path, root / "out-mem", "rss")
        traced = memory(csv_path, root / "out-mem", "trace")

        # How far the peer's per-bin sample mean is from the time-weighted (volume) integral,
        # on the steps our grid calls valid (fully covered, no gap).
        ns = pd.DatetimeIndex(history["timestamp"]).as_unit("ns").asi8
        tol = station.scada.gap_tolerance_s
        exact = resample_time_weighted(ns, {"q": history["inflow_m3h"].to_numpy()}, station.step_s, tol)
        full = exact.full("q")
        peer_frame = results["peer"]
        assert isinstance(peer_frame, pd.DataFrame)
        grid_index = pd.DatetimeIndex(exact.timestamps_ns.astype("datetime64[ns]")).tz_localize("UTC")
        peer_q = peer_frame["inflow_m3h"].reindex(grid_index).to_numpy()
        vol_exact = float(np.sum(exact.means["q"][full]) * station.step_s)
        vol_peer = float(np.nansum(peer_q[full]) * station.step_s)
        empty_bins = int(np.isnan(peer_q[full]).sum())
        step_err = np.abs(peer_q[full] - exact.means["q"][full]) / exact.means["q"][full]

    large_lines: list[str] = []
    load_large = os.getloadavg()[0]
    if args.large:
        with tempfile.TemporaryDirectory(prefix="bench-ingest-large-") as tmp:
            root = Path(tmp)
            big = synthetic_history(station, args.large, np.random.default_rng(args.seed + 1), outages=200)
            big_csv = root / "large.csv"
            write_csv(big, big_csv)
            del big
            big_mb = big_csv.stat().st_size / 2**20
            large = memory(big_csv, root / "out", "rss")
        time_ok = large["wall_s"] <= LARGE_TARGET_S
        mem_ok = large["peak_mb"] <= LARGE_TARGET_MB
        large_lines = [
            f"## Large export: memory {'PASS' if mem_ok else 'FAIL'} (≤ {LARGE_TARGET_MB / 1024:g} GB "
            f"peak RSS), time {'PASS' if time_ok else 'FAIL'} (≤ {LARGE_TARGET_S:g} s wall)",
            "",
            f"{args.large:,} records, CSV {big_mb:.0f} MB, one ingest in a fresh interpreter: "
            f"**{large['wall_s']:.1f} s** wall, {large['cpu_s']:.1f} s of CPU (of which "
            f"{large['sys_s']:.1f} s in the kernel), peak RSS **{large['peak_mb']:.0f} MB** (after "
            f"imports {large['base_mb']:.0f} MB); load average (1 min) {load_large:.1f} before, "
            f"{os.getloadavg()[0]:.1f} after.",
            "",
        ]

    res_csv = results["csv"]
    summary = res_csv.summary  # type: ignore[attr-defined]
    ratio = ours_med / peer_med
    verdict = "PASS" if ours_med < TARGET_S else "FAIL"
    versions = {
        "python": platform.python_version(),
        "pandas": pd.__version__,
        "numpy": np.__version__,
        "pyarrow": __import__("pyarrow").__version__,
    }
    lines = [
        "# Ingest benchmark",
        "",
        f"Date: {datetime.now(UTC):%Y-%m-%d %H:%M} UTC  ",
        f"Machine: {cpu_model()}, {os.cpu_count()} cores, {platform.system()} {platform.release()}  ",
        "Versions: " + ", ".join(f"{k} {v}" for k, v in versions.items()) + "  ",
        f"Load average (1 min) before / after: {load_before:.1f} / {os.getloadavg()[0]:.1f} "
        "(a shared machine: other jobs slow every row alike)  ",
        "Command: `.venv/bin/python benchmarks/bench_ingest.py`",
        "",
        f"Input: {args.records:,} synthetic records (`wetwell.data.synthetic`, seed {args.seed}), "
        f"canonical columns, {station.n_pumps} pumps, CSV {size_mb:.0f} MB; sampling "
        + ", ".join(f"{k} {v:.1%}" for k, v in shares.items())
        + f"; 40 outages. Synthesis and writing took {synth_s:.1f} s (not timed).",
        "",
        f"## Result: {verdict} (target < {TARGET_S:g} s for {PAPER_RECORDS:,} records)",
        "",
        "| run | median of 3 [s] | runs [s] |",
        "|---|---|---|",
        f"| `ingest` CSV → grid, view, episodes, quality | **{ours_med:.2f}** | "
        + ", ".join(f"{t:.2f}" for t in ours_all)
        + " |",
        f"| `ingest` Parquet | {pq_med:.2f} | " + ", ".join(f"{t:.2f}" for t in pq_all) + " |",
        f"| plain pandas script: `read_csv` + `resample('{step}').mean()` | {peer_med:.2f} | "
        + ", ".join(f"{t:.2f}" for t in peer_all)
        + " |",
        "",
        f"Ratio ours / plain script (CSV): **{ratio:.2f}×**.",
        "",
        f"Peak memory of one CSV ingest in a fresh interpreter: max RSS {mem['peak_mb']:.0f} MB "
        f"(after imports {mem['base_mb']:.0f} MB); tracemalloc peak of Python/NumPy allocations "
        f"{traced['traced_mb']:.0f} MB.",
        "",
        f"Output: {summary['n_episodes']} episodes, {summary['steps_total']:,} steps "
        f"({summary['steps_min']}–{summary['steps_max']}), {res_csv.quality['grid']['steps']:,} grid steps.",  # type: ignore[attr-defined]
        "",
        "What the plain script does not do: no column map or units, no quality checks, no gaps (it",
        "averages up to the edge of every outage). On the steps our grid marks valid, its per-bin",
        f"*sample* mean leaves {empty_bins:,} bins empty (a 3-min or longer interval skips a 2-min bin)",
        "and is not time-weighted: the intake volume it implies over those steps differs from the",
        f"zero-order-hold integral of the same records by {vol_peer / vol_exact - 1:+.2%}, and a single step",
        f"by {np.nanmedian(step_err):.2%} (median) / {np.nanpercentile(step_err, 99):.1%} (99th percentile).",
        "Ours preserves the volume exactly (tests/data/test_data_resample.py).",
        "",
        *large_lines,
    ]
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
