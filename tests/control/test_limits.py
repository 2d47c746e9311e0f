"""Motor limits: the limiter against hand-counted logs, enforcement never breaks a limit."""

from __future__ import annotations

import numpy as np
import pytest

from wetwell.config import Station, load_station
from wetwell.control.limits import (
    MotorLimiter,
    runs_and_rests,
    violations,
    worst_window_starts,
)


def _station(step_s: float, **limits: float) -> Station:
    base = load_station("stations/default.yaml").model_dump()
    base["control"] = {**base["control"], "step_s": step_s, "physics_substeps": max(1, int(step_s // 60))}
    base["pumps"] = [{**p, "limits": limits} for p in base["pumps"]]
    return Station.model_validate(base)


def _brute_violations(
    log: np.ndarray, step_s: float, per_hour: int, run_s: float, rest_s: float
) -> dict[str, int]:
    """Independent count from the definitions: start times, spells, sliding windows."""
    out = {"max_starts_per_hour": 0, "min_run_s": 0, "min_rest_s": 0}
    for p in range(log.shape[1]):
        x = log[:, p]
        starts = [k for k in range(1, len(x)) if x[k] and not x[k - 1]]  # row 0 is the initial state
        stops = [k for k in range(1, len(x)) if not x[k] and x[k - 1]]
        for k in starts:
            before = [j for j in starts if j < k and (k - j) * step_s < 3600]
            out["max_starts_per_hour"] += len(before) >= per_hour
            last_stop = max([j for j in stops if j < k], default=None)
            out["min_rest_s"] += last_stop is not None and (k - last_stop) * step_s < rest_s
        for k in stops:
            last_start = max([j for j in starts if j < k], default=None)
            out["min_run_s"] += last_start is not None and (k - last_start) * step_s < run_s
    return out


@pytest.mark.parametrize("step_s", [120.0, 900.0])
def test_violations_match_a_brute_force_count_on_random_logs(step_s):
    st = _station(step_s, max_starts_per_hour=3, min_run_s=600, min_rest_s=480)
    rng = np.random.default_rng(0)
    for _ in range(20):
        log = rng.random((120, st.n_pumps)) < rng.uniform(0.2, 0.8)
        got = violations(st, log)
        want = _brute_violations(log, step_s, 3, 600, 480)
        assert {k: got[k] for k in want} == want
        assert got["max_starts_per_day"] == 0


def test_enforced_runs_break_no_limit_whatever_is_asked():
    st = _station(120.0, max_starts_per_hour=4, max_starts_per_day=20, min_run_s=600, min_rest_s=600)
    rng = np.random.default_rng(1)
    n, steps = 8, 1500  # > two days of 2-min steps, so the daily cap binds
    lim = MotorLimiter(st, n)
    logs = np.zeros((steps, n, st.n_pumps), dtype=bool)
    online = np.ones((steps, n, st.n_pumps), dtype=bool)
    online[400:450, :, 2] = False  # P3 out for a while: a forced stop, then a rest
    refused = 0
    for k in range(steps):
        want = rng.random((n, st.n_pumps)) < 0.5
        run, changes = lim.enforce(want, online[k])
        refused += len(changes)
        lim.commit(run)
        logs[k] = run
    assert refused > 0
    for s in range(n):
        v = violations(st, logs[:, s], online[:, s])
        assert v == dict.fromkeys(v, 0), v
        assert worst_window_starts(logs[:, s], 120.0) <= 4
        runs, rests = runs_and_rests(logs[:, s], 120.0)
        assert min(runs) >= 600
    assert logs[:, :, 0].sum(axis=0).min() > 0


def test_a_start_is_refused_for_the_limit_it_breaks():
    st = _station(600.0, max_starts_per_hour=2, min_rest_s=1200)
    lim = MotorLimiter(st, 1)
    seq = [[1], [0], [0], [1], [0], [0], [1]]  # starts at 0 s and 1800 s; the third at 3600 s
    for row in seq[:-1]:
        run, changes = lim.enforce(np.array([row[0]] + [0] * 4, dtype=bool), np.ones(5, bool))
        assert not changes
        lim.commit(run)
    # 3600 s after the first start: it has left the window, so a start is allowed
    run, changes = lim.enforce(np.array([1, 0, 0, 0, 0], dtype=bool), np.ones(5, bool))
    assert run[0, 0] and not changes
    lim.reset()
    lim.commit(np.array([[1, 0, 0, 0, 0]], dtype=bool))
    lim.commit(np.array([[0, 0, 0, 0, 0]], dtype=bool))
    run, changes = lim.enforce(np.array([1, 0, 0, 0, 0], dtype=bool), np.ones(5, bool))
    assert not run[0, 0] and changes == [(0, 0, "start_refused:min_rest_s")]


def test_runs_and_rests_leave_out_spells_cut_by_the_log():
    log = np.array([[1], [1], [0], [0], [0], [1], [1], [1], [0]], dtype=bool)
    runs, rests = runs_and_rests(log, 60.0)
    assert runs == [180.0] and rests == [180.0]
    assert worst_window_starts(np.array([[0], [1], [0], [1], [0], [1]], bool), 60.0, 180.0) == 2
