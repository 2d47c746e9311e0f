"""The supervisor runs the station's clean-out for a policy that does not, checked from the
plant's own level log: against ``money_figures``'s count and against a reckoning by hand of the
night windows with the standard library's time zones."""

from __future__ import annotations

import json
from datetime import timedelta
from pathlib import Path
from zoneinfo import ZoneInfo

import numpy as np
import pandas as pd
import pytest

from tests.control.cleanout_helpers import (
    START,
    HoldHigh,
    JitterHigh,
    OwnCleanout,
    Recorder,
    episode_result,
    run,
    station,
)
from wetwell.config import Station
from wetwell.control.base import Observation, PumpCommand
from wetwell.control.rules import RuleController
from wetwell.control.safety import SafetyLimits, SafetySupervisor
from wetwell.errors import ConfigError
from wetwell.evaluate.kpis import money_figures

DAYS = 3.0
REFERENCE = Path(__file__).parent / "data" / "supervisor_no_cleanout.json"


def _windows_without_cleanout(st: Station, traj: pd.DataFrame) -> tuple[int, int]:
    """(windows whole inside the run, windows among them with no end-of-step level at or below
    ``level_m + tolerance_m`` at a local time inside it), counted with zoneinfo by hand."""
    c = st.cleanout
    assert c is not None and c.window_h is not None and st.tariff is not None
    zone = ZoneInfo(st.tariff.timezone)
    a, b = c.window_h
    end = START.to_pydatetime() + timedelta(seconds=len(traj) * st.step_s)
    level = traj["level_m"].to_numpy()
    times = [START.to_pydatetime() + timedelta(seconds=(k + 1) * st.step_s) for k in range(len(traj))]
    local = [t.astimezone(zone) for t in times]
    day = START.to_pydatetime().astimezone(zone).date()
    whole = missed = 0
    while True:
        w0 = pd.Timestamp(day).tz_localize(zone) + pd.Timedelta(hours=a)
        w1 = pd.Timestamp(day).tz_localize(zone) + pd.Timedelta(hours=b)
        if w1 > end:
            break
        if w0 >= START:
            whole += 1
            inside = [k for k, t in enumerate(local) if w0 <= t < w1]
            if not any(level[k] <= c.level_m + c.tolerance_m for k in inside):
                missed += 1
        day += timedelta(days=1)
    return whole, missed


@pytest.fixture(scope="module")
def motors() -> Station:
    return station("default_motors.yaml")


@pytest.fixture(scope="module")
def runs(motors: Station) -> dict[str, tuple[pd.DataFrame, list]]:
    out = {}
    raw = run(motors, HoldHigh(), days=DAYS)
    out["raw"] = (raw, [])
    for name, policy in [("supervised", HoldHigh()), ("own", OwnCleanout())]:
        rec = Recorder(SafetySupervisor(policy, RuleController(), SafetyLimits()))
        out[name] = (run(motors, rec, days=DAYS), rec.decisions)
    return out


def test_the_supervisor_cleans_out_in_every_window_where_the_policy_alone_does_not(motors, runs) -> None:
    raw, _ = runs["raw"]
    sup, _ = runs["supervised"]
    whole, raw_missed = _windows_without_cleanout(motors, raw)
    assert whole == 3  # three nights from a Monday 00:00 (Lisbon = UTC in January)
    assert raw_missed == 3, "the policy alone holds the level high all night: the test can fail"
    assert money_figures(motors, [episode_result(motors, raw)])["cleanouts_missed"] == 3
    _, sup_missed = _windows_without_cleanout(motors, sup)
    assert sup_missed == 0
    figures = money_figures(motors, [episode_result(motors, sup)])
    assert figures["cleanouts_missed"] == 0 and figures["cleanouts_done"] >= 3
    # a pump-down is not dry running, and it never raises an alarm record
    level = sup["level_m"].to_numpy()
    assert level.min() >= motors.levels.band_low_m
    assert level.max() <= motors.levels.alarm_m


def test_the_supervised_clean_out_breaks_no_motor_limit(motors, runs) -> None:
    raw, _ = runs["raw"]
    sup, _ = runs["supervised"]
    assert money_figures(motors, [episode_result(motors, raw)])["limit_violations"] > 0  # the test can fail
    figures = money_figures(motors, [episode_result(motors, sup)])
    assert figures["limit_violations"] == 0
    # by hand: no pump starts more than max_starts_per_hour times in any 60 min, none rests
    # less than min_rest_s between runs
    power = sup[[motors.pump_columns(i)[0] for i in range(motors.n_pumps)]].to_numpy() > 0
    starts = power & ~np.vstack([np.zeros((1, motors.n_pumps), dtype=bool), power[:-1]])
    per_hour = int(3600 / motors.step_s)
    for i, p in enumerate(motors.pumps):
        assert p.limits is not None
        s = np.flatnonzero(starts[:, i])
        assert all(np.count_nonzero((s > k - per_hour) & (s <= k)) <= p.limits.max_starts_per_hour for k in s)
        stops = np.flatnonzero(power[:-1, i] & ~power[1:, i]) + 1
        for k in s:
            before = stops[stops < k]
            if before.size:
                assert (k - before[-1]) * motors.step_s >= p.limits.min_rest_s


def test_clean_out_steps_are_named_sent_by_the_fallback_and_handed_back(motors, runs) -> None:
    from wetwell.alarm import cleaned

    sup, decisions = runs["supervised"]
    named = [k for k, d in enumerate(decisions) if any(r.startswith("cleanout:") for r in d.reasons)]
    assert len(named) > 10
    assert all(decisions[k].fallback for k in named)
    c = motors.cleanout
    assert c is not None
    level_start = np.r_[motors.levels.setpoint_m, sup["level_m"].to_numpy()[:-1]]
    # named while the level is above the clean-out level; each run of names ends when it is reached
    assert not cleaned(level_start[named], c).any()
    ends = [k for k in named if k + 1 not in named]
    assert len(ends) == 3
    for k in ends:
        assert cleaned(level_start[k + 1], c)
        back = next(j for j in range(k + 1, len(decisions)) if not decisions[j].fallback)
        # handed back as for any reason: recovery_steps clean steps after the last one with a reason
        # (the low-level guard may hold a few steps more, near the clean-out level)
        n = SafetyLimits().recovery_steps
        between = [r.split(":")[0] for d in decisions[k + 1 : back] for r in d.reasons]
        assert set(between) <= {"recovering", "low_level_guard"}, set(between)
        # the clean steps before the hand-back, with guard steps in between counting for neither
        recovering = [
            d for d in decisions[k + 1 : back] if d.reasons and d.reasons[0].startswith("recovering")
        ]
        assert len(recovering) == n - 1
        assert back - (k + 1) <= 15
    # the detail names the level and the target
    detail = next(r for r in decisions[named[0]].reasons if r.startswith("cleanout:"))
    assert detail.endswith(f">{c.level_m:.2f}m")


def test_a_controller_that_cleans_out_itself_is_left_in_charge(motors, runs) -> None:
    own, decisions = runs["own"]
    assert not any(r.startswith("cleanout:") for d in decisions for r in d.reasons)
    assert not any(d.fallback for d in decisions)  # this policy never needs the fallback otherwise
    assert (
        money_figures(motors, [episode_result(motors, own)])["cleanouts_missed"] == 3
    )  # it does not, in fact


def test_the_rules_under_the_supervisor_are_not_taken_over_for_their_clean_out(motors) -> None:
    rec = Recorder(SafetySupervisor(RuleController(), RuleController(), SafetyLimits()))
    traj = run(motors, rec, days=1.0)
    assert not any(r.startswith("cleanout:") for d in rec.decisions for r in d.reasons)
    assert money_figures(motors, [episode_result(motors, traj)])["cleanouts_missed"] == 0


def _decisions(name: str) -> dict[str, list]:
    st = station(name).model_copy(update={"cleanout": None})
    rec = Recorder(
        SafetySupervisor(JitterHigh(target_m=6.9, jitter=0.15, seed=5), RuleController(), SafetyLimits())
    )
    run(st, rec, days=0.75, seed=3)
    return {
        "command": [[float(x) for x in d.command.values] for d in rec.decisions],
        "fallback": [d.fallback for d in rec.decisions],
        "reasons": [list(d.reasons) for d in rec.decisions],
        "limited": [list(d.limited) for d in rec.decisions],
    }


@pytest.mark.parametrize("name", ["default.yaml", "default_motors.yaml"])
def test_a_station_without_cleanout_is_unchanged(name: str) -> None:
    """The decisions of a fixed run equal those the supervisor made before it ran clean-outs
    (the reference was written by this module's ``_decisions`` at commit e55180b: the supervisor
    with its all-on guard that hands back as it releases, before it ran clean-outs)."""
    ref = json.loads(REFERENCE.read_text())[name]
    now = _decisions(name)
    assert now["fallback"] == ref["fallback"] and any(ref["fallback"])  # the guards are exercised
    assert now["reasons"] == ref["reasons"]
    assert now["limited"] == ref["limited"]
    np.testing.assert_allclose(np.array(now["command"]), np.array(ref["command"]), rtol=0, atol=1e-9)


class _NoSchedule:
    def reset(self, station: Station) -> None:
        self.n = station.n_pumps

    def act(self, obs: Observation) -> PumpCommand:
        return PumpCommand(freq_hz=np.zeros(self.n))


def test_a_fallback_without_a_clean_out_schedule_is_refused(motors) -> None:
    sup = SafetySupervisor(HoldHigh(), _NoSchedule(), SafetyLimits())
    with pytest.raises(ConfigError, match="cleanout.*RuleController"):
        sup.reset(motors)
    sup.reset(motors.model_copy(update={"cleanout": None}))  # without a clean-out it is fine


def test_the_rules_window_is_the_schedules_across_a_dst_change(motors) -> None:
    """The rules' (and so the supervisor's and MPC's) clean-out window and the constrained
    optimum's and KPIs' schedule read one local time: Lisbon's spring change, 2024-03-31 01:00 UTC."""
    from wetwell.control.cleanout import CleanoutClock, CleanoutSchedule

    start = pd.Timestamp("2024-03-30 00:00", tz="UTC")
    n = int(3 * 86400 / motors.step_s)
    schedule = CleanoutSchedule.of(motors, n, start)
    clock = CleanoutClock(motors)
    clock.since_s = 1e9  # long since the last clean-out: due wherever the window says
    zeros = np.zeros(motors.n_pumps)
    due = np.array(
        [
            clock.due(
                Observation(
                    step=k,
                    level_m=6.0,
                    inflow_m3h=0.0,
                    online=np.ones(motors.n_pumps, dtype=bool),
                    power_kw=zeros,
                    freq_hz=zeros,
                    time_utc=start + pd.Timedelta(seconds=(k + 1) * motors.step_s),
                )
            )
            for k in range(n)
        ]
    )
    np.testing.assert_array_equal(due, schedule.counts)  # counts[k]: the end of step k, in the window
    # by hand: 02:00-06:00 local is 02:00-06:00 UTC on the 30th (WET) and 01:00-05:00 UTC after
    ends = start + pd.to_timedelta((np.arange(n) + 1) * motors.step_s, unit="s")
    first = ends[due & (ends.day == 30)][0]
    after = ends[due & (ends.day == 31)][0]
    assert (first.hour, first.minute) == (2, 0) and (after.hour, after.minute) == (1, 0)
