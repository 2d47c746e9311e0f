"""The dashboard on a year of 2-min transitions: query times and the browser's first paint.

A transition log of 263,000 steps (a year at 120 s) in the service's schema, with rows the
size a real service writes (raw reads per tag, state, 7 quantiles × 20 leads of forecast:
about 4 kB a row, 1 GB a year), is built once into ``benchmarks/results/_scratch/`` and
reused. Then:

* the reader's queries in-process (:class:`wetwell.dashboard.store.LogReader`): a history
  window of a day, a week and the whole year (sampled to 1,000 points), the "now" panel and
  the today/7-day summary — each over random windows of the year;
* the same history windows end to end over HTTP (``/api/history``: query + JSON);
* first paint in headless chromium (fresh profile, so plotly.min.js is not cached): the
  browser's first contentful paint, and the time until the level of the last step is on
  the page.

    .venv/bin/python benchmarks/bench_dashboard.py [--steps 263000] [--repeats 30]

Targets (issue 19): a history window query under 50 ms; first paint under 2 s.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
import urllib.request
from datetime import timedelta
from pathlib import Path

import numpy as np
from common import RESULTS_DIR, machine_header, write_result

from wetwell.config import default_station_path, load_station
from wetwell.dashboard.store import LogReader, iso_utc, parse_utc
from wetwell.dashboard.synthetic import write_synthetic_log

sys.path.insert(0, str(Path(__file__).parents[1] / "tests" / "dashboard"))
from dashboard_helpers import Dashboard, chrome, free_port, wait_for  # noqa: E402


def stats_ms(runs_s: list[float]) -> str:
    ms = sorted(1e3 * x for x in runs_s)
    p95 = ms[min(len(ms) - 1, int(round(0.95 * (len(ms) - 1))))]
    return f"{statistics.median(ms):.1f} | {p95:.1f} | {ms[-1]:.1f}"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=263_000)
    ap.add_argument("--repeats", type=int, default=30)
    ap.add_argument("--paints", type=int, default=5)
    ap.add_argument("--out", type=Path, default=RESULTS_DIR / "dashboard.md")
    args = ap.parse_args()
    station = load_station(default_station_path())
    scratch = RESULTS_DIR / "_scratch"
    scratch.mkdir(parents=True, exist_ok=True)
    log = scratch / f"dashboard_{args.steps}.sqlite"
    build_s = None
    if not log.exists():
        t0 = time.perf_counter()
        tmp = log.with_suffix(".tmp")
        tmp.unlink(missing_ok=True)
        write_synthetic_log(tmp, station, args.steps, np.random.default_rng(0), n_quantiles=7, horizon=20)
        tmp.rename(log)
        build_s = time.perf_counter() - t0
    size_gb = log.stat().st_size / 1e9
    reader = LogReader(log, station)
    first_t = parse_utc(
        reader.window("2000-01-01T00:00:00.000Z", "2100-01-01T00:00:00.000Z", 2)["time_utc"][0]
    )
    bounds = reader.bounds()
    assert bounds is not None
    span_s = (bounds[1] - bounds[0]) * station.step_s
    rng = np.random.default_rng(1)

    def windows(length_s: float) -> list[tuple[str, str]]:
        out = []
        for _ in range(args.repeats):
            a = first_t + timedelta(seconds=float(rng.uniform(0, max(span_s - length_s, 0))))
            out.append((iso_utc(a), iso_utc(a + timedelta(seconds=length_s))))
        return out

    cases = {"1 day": 86400.0, "1 week": 7 * 86400.0, "the whole year": span_s}
    lines = []
    points = {}
    for name, length in cases.items():
        runs = []
        for a, b in windows(length):
            t0 = time.perf_counter()
            w = reader.window(a, b)
            runs.append(time.perf_counter() - t0)
            points[name] = (len(w["step"]), w["bucket_steps"])
        lines.append(
            f"| history window, {name} | {points[name][0]} (every {points[name][1]}) | {stats_ms(runs)} |"
        )
    t0 = time.perf_counter()
    reader.summary()
    tail_first_s = time.perf_counter() - t0
    for name, fn in (("now panel (`latest`)", reader.latest), ("summary, cached tail", reader.summary)):
        runs = []
        for _ in range(args.repeats):
            reader._summary_cache = None  # recompute the figures (the tail itself stays in memory)
            t0 = time.perf_counter()
            fn()
            runs.append(time.perf_counter() - t0)
        lines.append(f"| {name} | – | {stats_ms(runs)} |")

    # End to end over HTTP, and the first paint in a browser.
    port = free_port()
    url = f"http://127.0.0.1:{port}/"
    dash = Dashboard(["--log", str(log), "--listen", f"127.0.0.1:{port}"], url, scratch)
    http_lines = []
    paints: list[float] = []
    data: list[float] = []
    charts: list[float] = []
    plotly_s: list[float] = []
    try:
        for name, length in cases.items():
            runs = []
            for a, b in windows(length):
                t0 = time.perf_counter()
                with urllib.request.urlopen(f"{url}api/history?start={a}&end={b}", timeout=30) as resp:
                    resp.read()
                runs.append(time.perf_counter() - t0)
            http_lines.append(f"| `/api/history`, {name} | {stats_ms(runs)} |")
        mark = "const m = performance.getEntriesByName(arguments[0]); return m.length ? m[0].startTime : null"
        for _ in range(args.paints):
            driver = chrome(page_load="eager")
            try:
                driver.get(url)
                # The page marks when it first shows the level and first draws the charts.
                charts.append(
                    wait_for(lambda d=driver: d.execute_script(mark, "charts-drawn"), 120, "charts", 0.2)
                    / 1e3
                )  # type: ignore[misc]
                data.append(driver.execute_script(mark, "level-shown") / 1e3)
                fcp = driver.execute_script(mark, "first-contentful-paint")
                paints.append(float(fcp) / 1e3 if fcp is not None else float("nan"))
                js = driver.execute_script(
                    "const e = performance.getEntriesByType('resource').filter(r => r.name.endsWith('plotly.min.js')); return e.length ? e[0].responseEnd : null"
                )
                plotly_s.append(float(js) / 1e3 if js is not None else float("nan"))
            finally:
                driver.quit()
    finally:
        dash.stop()

    text = machine_header(
        "Dashboard: queries on a year of transitions, first paint",
        "nice -n 10 .venv/bin/python benchmarks/bench_dashboard.py",
        "starlette",
        "uvicorn",
        "plotly",
        "selenium",
    )
    text += (
        f"\nLog: {args.steps:,} steps at {station.step_s:g} s ({span_s / 86400:.0f} days), {size_gb:.2f} GB"
        + (f", built in {build_s:.0f} s" if build_s is not None else " (reused from an earlier run)")
        + f". First 7-day tail read: {tail_first_s * 1e3:.0f} ms (once per dashboard process).\n\n"
        f"Reader queries, in-process, {args.repeats} random windows each [ms]:\n\n"
        "| query | points returned | median | p95 | max |\n|---|---|---|---|---|\n"
        + "\n".join(lines)
        + "\n\n"
        f"End to end over HTTP (query + JSON + loopback), {args.repeats} windows each [ms]:\n\n"
        "| request | median | p95 | max |\n|---|---|---|---|\n" + "\n".join(http_lines) + "\n\n"
        f"Headless chromium, fresh profile each time (plotly.min.js, 4.8 MB, not cached), {args.paints} loads [s]:\n\n"
        "| | median | max |\n|---|---|---|\n"
        f"| first contentful paint | {statistics.median(paints):.2f} | {max(paints):.2f} |\n"
        f"| level of the last step on the page | {statistics.median(data):.2f} | {max(data):.2f} |\n"
        f"| plotly.min.js received (then parsed) | {statistics.median(plotly_s):.2f} | {max(plotly_s):.2f} |\n"
        f"| level and intake charts drawn | {statistics.median(charts):.2f} | {max(charts):.2f} |\n\n"
        "Times from the start of navigation. The numbers are drawn as soon as `/api/now` answers;\n"
        "plotly.js loads in parallel and the charts follow when it is parsed.\n\n"
        "Targets (issue 19): history window < 50 ms, first paint < 2 s.\n"
    )
    write_result("dashboard", text, args.out)


if __name__ == "__main__":
    main()
