"""Reading validation: each fault kind is caught, the last valid value is held, recovery follows."""

from __future__ import annotations

import math

from wetwell.service.tags import TagMap
from wetwell.service.validate import RawReading, ReadingValidator

STEP_S = 120.0


def run(tagmap: TagMap, series: list[tuple[object, float, bool]]) -> list:
    """Feed ``(level raw value, source time, good)`` one step apart; returns the level readings."""
    v = ReadingValidator(tagmap, speedup=1.0)
    out = []
    for k, (value, t_src, good) in enumerate(series):
        now = k * STEP_S + 1.0
        out.append(v.validate({"level_m": RawReading(value, t_src, good)}, now)["level_m"])
    return out


def fresh(values: list[object]) -> list[tuple[object, float, bool]]:
    return [(x, k * STEP_S, True) for k, x in enumerate(values)]


def test_clean_series_is_valid(tagmap: TagMap) -> None:
    got = run(tagmap, fresh([6.0, 6.05, 6.1, 6.02]))
    assert all(r.valid for r in got) and got[-1].value == 6.02


def test_nan_missing_and_bad_status_hold_last_value(tagmap: TagMap) -> None:
    series = fresh([6.0, math.nan, None, 6.1])
    series[3] = (6.1, 3 * STEP_S, False)  # bad status code
    got = run(tagmap, series)
    assert [r.reason for r in got] == ["", "nan", "missing", "missing"]
    assert [r.value for r in got] == [6.0, 6.0, 6.0, 6.0]


def test_out_of_range(tagmap: TagMap) -> None:
    got = run(tagmap, fresh([6.0, 99.0, -1.0, 6.0]))
    assert [r.valid for r in got] == [True, False, False, True]
    assert got[1].reason.startswith("out_of_range") and got[1].value == 6.0


def test_stale_timestamp(tagmap: TagMap) -> None:
    # The source time stops at step 1; tagmap.stale_after_s later the reading is stale.
    n = int(tagmap.stale_after_s / STEP_S) + 3
    series = [(6.0 + 0.01 * k, min(k, 1) * STEP_S, True) for k in range(n)]
    got = run(tagmap, series)
    ages = [k * STEP_S + 1.0 - min(k, 1) * STEP_S for k in range(n)]
    expect = [a <= tagmap.stale_after_s for a in ages]
    assert [r.valid for r in got] == expect and not all(expect)
    assert got[-1].reason.startswith("stale")


def test_implausible_rate_then_accepted_when_time_makes_it_plausible(tagmap: TagMap) -> None:
    max_rate = tagmap.reads["level_m"].max_rate_per_s
    assert max_rate is not None
    jump = 1.5 * max_rate * STEP_S  # 1.5× the largest plausible change in one step
    got = run(tagmap, fresh([6.0, 6.0 + jump, 6.0 + jump]))
    # Step 1 is implausible; by step 2 two steps have passed since the last valid value.
    assert [r.valid for r in got] == [True, False, True]
    assert got[1].reason.startswith("rate")


def test_stuck_value(tagmap: TagMap) -> None:
    stuck_s = tagmap.reads["level_m"].stuck_after_s
    assert stuck_s is not None
    n_same = int(stuck_s / STEP_S) + 2
    got = run(tagmap, fresh([6.0] * n_same + [6.01]))
    first_bad = next(k for k, r in enumerate(got) if not r.valid)
    assert first_bad == int(math.ceil(stuck_s / STEP_S))
    assert got[first_bad].reason.startswith("stuck") and got[-1].valid
