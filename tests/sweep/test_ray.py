"""Sweeps on a real local Ray (2 CPUs, no dashboard, 200 MB object store), shut down at the end.

Jobs train the toy tank for a few iterations (seconds each); the fleet test runs the real
pipeline (simulate → ingest → emulator fit → train) on short histories.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pandas as pd
import pytest

from wetwell.sweep.job import read_result, run_job
from wetwell.sweep.runner import ray_session, run_sweep
from wetwell.sweep.spec import Job, expand, parse_sweep

pytestmark = pytest.mark.timeout(300)

FAST = {"source": "toy", "iterations": 6, "eval_every": 3, "epochs": 2, "checkpoint_every": 1000}


@pytest.fixture(scope="module")
def ray_local() -> Iterator[None]:
    os.environ["RAY_DEDUP_LOGS"] = "0"
    with ray_session(num_cpus=2, object_store_mb=200):
        yield  # run_sweep uses this Ray; ray_session shuts it down after the module


def test_two_job_sweep_results_table(ray_local: None, tmp_path: Path) -> None:
    spec = parse_sweep({"name": "two", "base": FAST, "grid": {"seed": [0, 1]}})
    out = run_sweep(spec, tmp_path, tmp_path / "sweep", progress=False)
    assert len(out.results) == 2 and out.failures == [] and out.skipped == 0

    table = pd.read_csv(tmp_path / "sweep" / "results.csv")
    assert sorted(table["seed"]) == [0, 1]
    assert set(table["job_id"]) == {j.job_id for j in out.jobs}
    for job in out.jobs:
        doc = json.loads((tmp_path / "sweep" / "jobs" / job.job_id / "result.json").read_text())
        row = table.set_index("job_id").loc[job.job_id]
        assert row["alarms"] == doc["eval"]["alarms"]
        assert row["energy_mwh"] == pytest.approx(doc["eval"]["energy_kwh"] / 1000.0)
        assert row["iterations"] == 6 and row["attempts"] == 1
    assert json.loads((tmp_path / "sweep" / "failures.json").read_text()) == []
    assert "2 jobs done, 0 failed" in (tmp_path / "sweep" / "results.md").read_text()

    # Independent reference: the same job run in this process, without Ray, gives the same numbers.
    job0 = next(j for j in out.jobs if j.ppo.seed == 0)
    local = run_job(job0, tmp_path / "local", None)
    assert local["eval"] == out.results[job0.job_id]["eval"]

    # Re-running skips both jobs: no new attempt is made.
    again = run_sweep(spec, tmp_path, tmp_path / "sweep", progress=False)
    assert again.skipped == 2 and len(again.results) == 2
    attempts = (tmp_path / "sweep" / "jobs" / job0.job_id / "attempts.jsonl").read_text().splitlines()
    assert len(attempts) == 1


def test_killed_worker_is_retried(ray_local: None, tmp_path: Path) -> None:
    marker = tmp_path / "killed-once"

    def kill_first_attempt(job: Job, job_dir: str, prepared: dict[str, str] | None) -> dict[str, Any]:
        # The worker process dies (SIGKILL to itself) on the first attempt of seed 1.
        if job.ppo.seed == 1 and not marker.exists():
            from wetwell.sweep.job import note_attempt

            note_attempt(Path(job_dir))
            marker.write_text(str(os.getpid()))
            os.kill(os.getpid(), 9)
        return run_job(job, job_dir, prepared)

    spec = parse_sweep({"retries": 2, "base": FAST, "grid": {"seed": [0, 1]}})
    out = run_sweep(spec, tmp_path, tmp_path / "sweep", progress=False, job_fn=kill_first_attempt)
    assert marker.exists(), "the fault was never injected"
    assert out.failures == [] and len(out.results) == 2
    killed = next(j for j in out.jobs if j.ppo.seed == 1)
    doc = out.results[killed.job_id]
    assert doc["attempts"] == 2
    assert doc["pid"] != int(marker.read_text())  # finished in a new worker process
    assert out.results[next(j for j in out.jobs if j.ppo.seed == 0).job_id]["attempts"] == 1


def test_failures_are_bounded_and_reported(ray_local: None, tmp_path: Path) -> None:
    def always_crash(job: Job, job_dir: str, prepared: dict[str, str] | None) -> dict[str, Any]:
        from wetwell.sweep.job import note_attempt

        if job.ppo.seed == 1:
            note_attempt(Path(job_dir))
            raise RuntimeError("simulated crash in the trainer")
        return run_job(job, job_dir, prepared)

    spec = parse_sweep({"retries": 1, "base": FAST, "grid": {"seed": [0, 1]}})
    out = run_sweep(spec, tmp_path, tmp_path / "sweep", progress=False, job_fn=always_crash)
    assert len(out.results) == 1 and len(out.failures) == 1
    failures = json.loads((tmp_path / "sweep" / "failures.json").read_text())
    assert failures[0]["attempts"] == 2  # the first and one retry, then given up
    assert "simulated crash" in failures[0]["error"]
    assert "1 jobs done, 1 failed" in (tmp_path / "sweep" / "results.md").read_text()
    assert read_result(tmp_path / "sweep" / "jobs" / failures[0]["job_id"]) is None

    # A project error (missing data folder) is the same every time: reported after one attempt.
    bad = parse_sweep(
        {"retries": 2, "base": {**FAST, "source": "emulator", "data": "nope", "emulator": "nope"}}
    )
    res = run_sweep(bad, tmp_path, tmp_path / "bad", progress=False)
    assert res.results == {} and len(res.failures) == 1
    assert res.failures[0]["attempts"] == 1 and not res.failures[0]["retryable"]

    # A station whose history cannot be ingested fails its jobs at the preparation, once.
    (tmp_path / "bad.csv").write_text("when,what\n1,2\n")
    hist = {**FAST, "source": "pipeline", "forecasts": "none", "pipeline.history": "bad.csv"}
    res = run_sweep(
        parse_sweep({"base": hist, "grid": {"seed": [0, 1]}}), tmp_path, tmp_path / "h", progress=False
    )
    assert res.results == {} and len(res.failures) == 2
    assert {f["stage"] for f in res.failures} == {"prepare"} and {f["attempts"] for f in res.failures} == {1}
    assert all("bad.csv" in f["error"] for f in res.failures)


def test_fleet_of_two_stations(ray_local: None, tmp_path: Path) -> None:
    """Pipeline jobs: each station's history simulated, ingested, emulator fitted, then trained."""
    spec = parse_sweep(
        {
            "name": "fleet",
            "base": {
                **FAST,
                "source": "pipeline",
                "forecasts": "none",
                "iterations": 4,
                "pipeline": {"days": 12, "sim_seed": 3, "emulator": {"drift": False}},
            },
            "jobs": [
                {"station_overrides": {"name": "north"}},
                {"station_overrides": {"name": "south", "tank.plan_area_m2": 500}},
            ],
        }
    )
    out = run_sweep(spec, tmp_path, tmp_path / "fleet", progress=False)
    assert out.failures == [], out.failures
    assert {r["station"] for r in out.results.values()} == {"north", "south"}
    for r in out.results.values():
        rules = r["rules"]
        assert rules is not None and rules["energy_kwh"] > 0
        # the rules point is the emulator fit's own check on the same test episodes
        folder = tmp_path / "fleet" / "stations"
        (prep,) = [p for p in folder.iterdir() if p.name.startswith(r["station"] + "-")]
        scores = json.loads((prep / "emulator" / "emulator.json").read_text())
        assert rules["energy_kwh"] == scores["rules_vs_record"]["emulator"]["energy_kwh"]
        assert all((prep / f"{s}.done").is_file() for s in ("simulate", "ingest", "emulator"))
    md = (tmp_path / "fleet" / "results.md").read_text()
    assert "## Station north" in md and "## Station south" in md and "## Fleet" in md
    assert len(expand(spec, tmp_path)) == 2


def test_a_retried_job_resumes_from_its_checkpoint(tmp_path: Path) -> None:
    """An attempt that died after a checkpoint leaves run/checkpoint.pkl; the retry continues it
    and ends with exactly the result of an uninterrupted run (no Ray needed: the job function)."""
    from wetwell.control.ppo.train import train
    from wetwell.sweep.job import build_envs

    spec = parse_sweep({"base": {**FAST, "iterations": 8, "checkpoint_every": 2, "eval_every": 2}})
    (job,) = expand(spec, tmp_path)
    env, eval_env = build_envs(job)
    train(env, eval_env, job.ppo, tmp_path / "interrupted" / "run", progress=False, stop_after=4)
    resumed = run_job(job, tmp_path / "interrupted", None)
    fresh = run_job(job, tmp_path / "fresh", None)
    assert resumed["resumed"] and not fresh["resumed"]
    assert resumed["eval"] == fresh["eval"] and resumed["train"]["iterations"] == 8
