"""Run a sweep's jobs as Ray tasks: bounded retries, skip what is done, report every failure.

* With no address, a local Ray starts on this machine (``num_cpus`` = the cores, no
  dashboard, a small object store) and stops at the end; with ``address`` (``auto`` or
  ``ray://HOST:PORT``) the sweep runs on that cluster. A Ray already initialised in this
  process is used as it is (and left running).
* One task per job (``num_cpus=1``; the trainer pins BLAS to ``blas_threads``), and one per
  station preparation of ``pipeline`` jobs; a job's task depends on its station's, so Ray
  runs the preparation first and the station's trainings after it, in parallel.
* Retries: ``max_retries = spec.retries`` covers a worker that dies (killed, out of memory,
  segfault) and, with ``retry_exceptions=True``, an unexpected exception. A
  :class:`~wetwell.errors.WetwellError` (bad config or data, the same every time) comes back
  as a failed result at once, without retries.
* Every job ends in ``DIR/jobs/<id>/result.json`` (done) or in ``DIR/failures.json`` (error
  and attempts); a re-run skips jobs whose ``result.json`` is there.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from wetwell.errors import ConfigError, WetwellError
from wetwell.stages import write_json_atomic
from wetwell.sweep.job import count_attempts, prepare_station, read_result, run_job
from wetwell.sweep.spec import Job, SweepSpec, expand

#: Object store of the embedded Ray [MB]: jobs pass only small dicts; results go to disk.
OBJECT_STORE_MB = 200
FAILURES_JSON = "failures.json"
JobFn = Callable[[Job, str, dict[str, str] | None], dict[str, Any]]


@dataclass
class SweepOutcome:
    """What a sweep run ended with: ``results`` by job id (done), ``failures``, jobs ``skipped``
    because their result was already in DIR, and the wall time [s] of this run."""

    out_dir: Path
    jobs: list[Job]
    results: dict[str, dict[str, Any]] = field(default_factory=dict)
    failures: list[dict[str, Any]] = field(default_factory=list)
    skipped: int = 0
    wall_s: float = 0.0


@contextmanager
def ray_session(
    address: str | None = None, num_cpus: int | None = None, object_store_mb: int = OBJECT_STORE_MB
) -> Iterator[None]:
    """A Ray to submit to: the one already initialised, the cluster at ``address``, or a local one."""
    import ray

    if ray.is_initialized():
        yield
        return
    os.environ.setdefault("RAY_DEDUP_LOGS", "0")
    # A local Ray starts its workers at niceness 15, so on a shared machine any other process
    # starves the sweep's jobs (tenfold slower beside a loaded neighbour). The jobs are the
    # work the user asked for: they run at the niceness of the command (`nice -n 10 wetwell
    # sweep …` still lowers them all).
    os.environ.setdefault("RAY_worker_niceness", str(os.nice(0)))
    if address:
        ray.init(address=address, log_to_driver=False, configure_logging=False)
    else:
        ray.init(
            num_cpus=num_cpus or os.cpu_count() or 1,
            include_dashboard=False,
            object_store_memory=object_store_mb * 1024 * 1024,
            log_to_driver=False,
            configure_logging=False,
        )
    try:
        yield
    finally:
        ray.shutdown()


def _job_task(fn: JobFn, job: Job, job_dir: str, prepared: dict[str, Any] | None) -> dict[str, Any]:
    if prepared is not None and "error" in prepared:  # the station's preparation failed for good
        return {
            "status": "failed",
            "job_id": job.job_id,
            "label": job.label,
            "stage": "prepare",
            **prepared,
        }
    return fn(job, job_dir, prepared)


def _prepare_task(prepare: dict[str, Any], folder: str, need_forecasts: bool) -> dict[str, Any]:
    # A project error (bad history, too little data) is the same on every attempt: hand it to
    # the station's jobs as their failure instead of raising it into Ray's retries.
    try:
        return prepare_station(prepare, folder, need_forecasts)
    except WetwellError as err:
        return {
            "error": f"{type(err).__name__}: {err}",
            "retryable": False,
            "attempts": count_attempts(Path(folder)),
        }


def station_folder(out_dir: Path, job: Job) -> Path:
    """``DIR/stations/<station name>-<preparation id>``: the shared stages of a pipeline job."""
    return out_dir / "stations" / f"{job.station.name}-{job.prepare_id}"


def _error_text(err: BaseException, limit: int = 4000) -> str:
    text = str(err).strip() or type(err).__name__
    return text if len(text) <= limit else text[: limit // 2] + "\n…\n" + text[-limit // 2 :]


def run_sweep(
    spec: SweepSpec,
    root: str | Path,
    out_dir: str | Path,
    *,
    address: str | None = None,
    num_cpus: int | None = None,
    object_store_mb: int = OBJECT_STORE_MB,
    progress: bool = True,
    job_fn: JobFn = run_job,
    source: str = "<sweep>",
) -> SweepOutcome:
    """Expand ``spec`` (paths relative to ``root``), run what is not done in ``out_dir``, record all.

    ``job_fn(job, job_dir, prepared)`` is what a task runs (:func:`run_job`; tests wrap it to
    inject a fault). Writes ``DIR/sweep.json``, ``DIR/jobs/<id>/…``, ``DIR/failures.json`` and the
    results tables (:func:`wetwell.sweep.tables.write_tables`).
    """
    import ray
    from ray.exceptions import RayError

    from wetwell.sweep.tables import write_tables

    t_start = time.perf_counter()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    jobs = expand(spec, root, source)
    if not jobs:
        raise ConfigError(f"{source}: the sweep has no jobs")
    write_json_atomic(
        out / "sweep.json",
        {
            "spec": spec.model_dump(mode="json"),
            "source": source,
            "jobs": [{"job_id": j.job_id, "label": j.label, "axes": j.axes} for j in jobs],
        },
    )
    outcome = SweepOutcome(out_dir=out, jobs=jobs)
    pending: list[Job] = []
    for job in jobs:
        done = read_result(out / "jobs" / job.job_id)
        if done is None:
            pending.append(job)
        else:
            outcome.results[job.job_id] = done
    outcome.skipped = len(jobs) - len(pending)

    if pending:
        with (
            ray_session(address, num_cpus, object_store_mb),
            _Bar(len(jobs), outcome.skipped, progress) as bar,
        ):
            opts = dict(max_retries=spec.retries, retry_exceptions=True, num_cpus=1)
            job_task = ray.remote(_job_task).options(**opts)
            prep_task = ray.remote(_prepare_task).options(**opts)
            preps: dict[str, Any] = {}
            for job in pending:
                pid = job.prepare_id
                if pid is not None and pid not in preps:
                    need_fc = any(
                        j.prepare_id == pid and j.config["forecasts"] == "probabilistic" for j in pending
                    )
                    folder = station_folder(out, job)
                    preps[pid] = prep_task.remote(job.config["prepare"], str(folder), need_fc)
            refs = {
                job_task.remote(
                    job_fn, job, str(out / "jobs" / job.job_id), preps.get(job.prepare_id or "")
                ): job
                for job in pending
            }
            waiting = list(refs)
            while waiting:
                ready, waiting = ray.wait(waiting, num_returns=1)
                job = refs[ready[0]]
                folder = out / "jobs" / job.job_id
                try:
                    doc = ray.get(ready[0])
                except RayError as err:
                    prep_failed = (
                        job.prepare_id is not None
                        and not (station_folder(out, job) / "emulator.done").is_file()
                    )
                    doc = {
                        "status": "failed",
                        "job_id": job.job_id,
                        "label": job.label,
                        "error": f"{type(err).__name__}: {_error_text(err)}",
                        "retryable": True,
                        "attempts": count_attempts(station_folder(out, job) if prep_failed else folder),
                        "stage": "prepare" if prep_failed else "train",
                    }
                if doc.get("status") == "done":
                    if read_result(folder) is None:  # a cluster without a shared DIR
                        write_json_atomic(folder / "result.json", doc)
                    outcome.results[job.job_id] = doc
                else:
                    doc.setdefault("stage", "train")
                    outcome.failures.append(doc)
                bar.advance(doc.get("status") == "done")

    write_json_atomic(out / FAILURES_JSON, outcome.failures)
    write_tables(out, [outcome.results[j.job_id] for j in jobs if j.job_id in outcome.results])
    outcome.wall_s = time.perf_counter() - t_start
    return outcome


class _Bar:
    """A rich progress bar of jobs done and failed; silent when disabled."""

    def __init__(self, total: int, done: int, enabled: bool):
        self.enabled, self.total, self.done, self.failed = enabled, total, done, 0
        if enabled:
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

            self._p = Progress(
                TextColumn("sweep"),
                BarColumn(),
                MofNCompleteColumn(),
                TextColumn("{task.fields[info]}"),
                TimeElapsedColumn(),
                refresh_per_second=2,
            )
            self._task = self._p.add_task("jobs", total=total, completed=done, info=self._info())

    def _info(self) -> str:
        return f"done {self.done} · failed {self.failed}"

    def __enter__(self) -> _Bar:
        if self.enabled:
            self._p.__enter__()
        return self

    def __exit__(self, *exc: object) -> None:
        if self.enabled:
            self._p.__exit__(None, None, None)

    def advance(self, ok: bool) -> None:
        self.done += ok
        self.failed += not ok
        if self.enabled:
            self._p.update(self._task, completed=self.done + self.failed, info=self._info())
