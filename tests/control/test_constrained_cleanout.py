"""The constrained optimum with a clean-out: brute force on a tiny case (two pumps, eight steps,
a six-minute window), the schedule's blocks, and a closed-loop day on ``default_motors`` whose
money figures count no clean-out missed."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from wetwell.config import Station, load_station
from wetwell.control.cleanout import CleanoutSchedule, in_window
from wetwell.control.constrained import ConstrainedOptimum, ConstrainedOptimumController
from wetwell.control.optimum import PerfectInformationOptimum, assign_online
from wetwell.evaluate.kpis import EpisodeResult, money_figures
from wetwell.station.intake import generate_intake
from wetwell.station.plant import PhysicsStepModel, VirtualStation
from wetwell.station.simulate import run_closed_loop

START = pd.Timestamp("2024-01-15 01:54", tz="UTC")  # records every 2 min: 01:54, 01:56, …, 02:10
INFLOW = np.array([2500.0, 3000.0, 2000.0, 2500.0, 1500.0, 3000.0, 2500.0, 2000.0])


def _two_pumps(cleanout: dict[str, object]) -> Station:
    base = load_station("stations/default.yaml").model_dump()
    vfd = next(p for p in base["pumps"] if p["drive"]["kind"] == "vfd")
    limits = {"min_run_s": 240, "min_rest_s": 240}  # hold 2 steps of 2 min
    base["pumps"] = [{**vfd, "name": f"P{i + 1}", "limits": limits} for i in range(2)]
    base["cleanout"] = cleanout
    return Station.model_validate(base)


def brute_force(opt: ConstrainedOptimum, inflow, level0, weights, must_reach):
    """Exact minimum over every action sequence whose combination changes ≥ hold steps apart (from
    all pumps off, free to change), on the exact levels (no grid); ``must_reach(hits)`` says, from each
    branch's end-of-step hits of the clean-out level (n_branches, N), how many clean-outs it
    misses, each costing ``cleanout_cost_kwh``. Returns (least cost, its misses)."""
    model, st = opt.model, opt.station
    assert st.cleanout is not None
    online = np.ones(st.n_pumps, dtype=bool)
    frac, feasible = assign_online(opt.spec, st.is_vfd, online, st.pump_types)
    acts = np.flatnonzero(feasible)
    combo = opt.combo[acts]
    levels, cost = np.array([level0]), np.zeros(1)
    # the DP's start: every pump off, held long enough to change (nothing known before)
    last, held = np.full(1, int(opt.combo[0])), np.full(1, opt.hold)
    hits = np.zeros((1, 0), dtype=bool)
    dt_h = st.step_s / 3600
    for t, q_in in enumerate(inflow):
        q, p = model.outflow_power(levels, frac[acts], online)
        nxt = model.next_level(np.broadcast_to(levels[:, None], q.shape), q_in, q)
        c = cost[:, None] + weights[t] * p * dt_h + opt.alarm_cost_kwh * opt._out_of_band(nxt)
        change = combo[None, :] != last[:, None]
        c = np.where(~change | (held[:, None] >= opt.hold), c, np.inf)
        new_held = np.where(change, 1, held[:, None] + 1)
        hit = nxt <= st.cleanout.level_m + st.cleanout.tolerance_m
        hits = np.concatenate(
            [np.repeat(hits, acts.size, axis=0), hit.reshape(-1, 1)], axis=1
        )  # branch b·A + a continues branch b with action a
        levels, cost = nxt.ravel(), c.ravel()
        last = np.broadcast_to(combo[None, :], c.shape).ravel()
        held = new_held.ravel()
        keep = np.isfinite(cost)
        levels, cost, last, held, hits = levels[keep], cost[keep], last[keep], held[keep], hits[keep]
    misses = must_reach(hits)
    total = cost + opt.cleanout_cost_kwh * misses
    best = int(np.argmin(total))
    return float(total[best]), int(misses[best])


def test_window_records_by_hand():
    st = _two_pumps({"level_m": 5.0, "every_h": 24, "window_h": [2.0, 2.1]})
    sch = CleanoutSchedule.of(st, INFLOW.size, START)
    # records 3, 4, 5 (02:00, 02:02, 02:04) lie in [02:00, 02:06); the window closes at step 4
    assert np.flatnonzero(sch.counts).tolist() == [2, 3, 4]
    assert np.flatnonzero(sch.block_end).tolist() == [4]
    assert sch.start_state == 1 and sch.every_blocks == 1 and sch.n_states == 2
    # a window cut by the episode's end is not required; one cut by its start counts as done
    cut = CleanoutSchedule.of(st, 5, START)
    assert not cut.block_end.any()
    late = CleanoutSchedule.of(st, 6, START + pd.Timedelta(minutes=8))  # from 02:02
    assert late.start_state == 0
    # local time across DST: 02:30 local is 01:30 UTC in a Lisbon summer, 02:30 UTC in winter
    utc = pd.DatetimeIndex(["2024-07-01 01:30", "2024-01-15 02:30", "2024-07-01 02:30"], tz="UTC")
    assert in_window((2.0, 3.0), utc, "Europe/Lisbon").tolist() == [True, True, False]
    assert in_window(
        (22.0, 2.0), pd.DatetimeIndex(["2024-01-15 23:00", "2024-01-15 03:00"]), "UTC"
    ).tolist() == [
        True,
        False,
    ]


@pytest.mark.parametrize("priced", [False, True])
def test_cleanout_dp_matches_brute_force_with_a_window(priced):
    st = _two_pumps({"level_m": 5.0, "every_h": 24, "window_h": [2.0, 2.1]})
    model = PhysicsStepModel(st)
    kw = {"level_step_m": 0.001, "power_levels": (0.6, 1.0), "alarm_margin_m": 0.0}
    opt = ConstrainedOptimum(model, **kw)
    assert opt.hold == 2
    online = np.ones((INFLOW.size, st.n_pumps), dtype=bool)
    prices = np.array([0.1, 0.2, 0.2, 0.1, 0.05, 0.05, 0.1, 0.2]) if priced else None
    weights = PerfectInformationOptimum.price_weights(prices, INFLOW.size)
    sch = opt.schedule(INFLOW.size, START)
    assert sch is not None
    plan = opt.backward_cleanout(INFLOW, online, sch, price_per_kwh=prices)
    plain = opt.backward_states(INFLOW, online, price_per_kwh=prices)

    def window_missed(hits):  # records 3-5, by hand from the times above
        return (~hits[:, 2:5].any(axis=1)).astype(int)

    def nothing(hits):
        return np.zeros(hits.shape[0], dtype=int)

    gaps = []
    for level0 in (6.0, 5.6, 5.2):
        exact, missed = brute_force(opt, INFLOW, level0, weights, window_missed)
        assert missed == 0  # reaching the level in the window is possible from here
        dp = float(np.interp(level0, opt.levels_m, plan.rows(0, sch.start_state)[0, opt.hold - 1]))
        assert dp == pytest.approx(exact, rel=1e-3, abs=0.02), f"from {level0} m"
        free = float(np.interp(level0, opt.levels_m, plain[0, 0, opt.hold - 1]))
        assert free == pytest.approx(
            brute_force(opt, INFLOW, level0, weights, nothing)[0], rel=1e-3, abs=0.02
        )
        gaps.append(dp - free)
    assert min(gaps) > -1e-6 and max(gaps) > 1.0  # the clean-out costs energy here (the test can fail)


def test_cleanout_dp_matches_brute_force_in_blocks_without_a_window():
    """every_h = 12 min, three blocks of two steps: a clean-out in one of every two blocks in a row."""
    st = _two_pumps({"level_m": 5.0, "every_h": 0.2})
    opt = ConstrainedOptimum(
        PhysicsStepModel(st), level_step_m=0.001, power_levels=(0.6, 1.0), alarm_margin_m=0.0
    )
    online = np.ones((INFLOW.size, st.n_pumps), dtype=bool)
    sch = opt.schedule(INFLOW.size, blocks=3)
    assert sch is not None and sch.every_blocks == 2
    assert np.flatnonzero(sch.block_end).tolist() == [0, 2, 4, 6]  # records 1, 3, 5, 7 end blocks
    plan = opt.backward_cleanout(INFLOW, online, sch)
    weights = np.ones(INFLOW.size)

    def blocks_missed(hits):  # blocks of records {2, 3} {4, 5} {6, 7}: two in a row without one
        got = np.stack([hits[:, 1:3].any(1), hits[:, 3:5].any(1), hits[:, 5:7].any(1)], axis=1)
        return (~got[:, 0] & ~got[:, 1]).astype(int) | (got[:, 0] & ~got[:, 1] & ~got[:, 2]).astype(int)

    def gap_missed(hits):  # the KPIs' rule: no gap of 6 steps (every_h) between start, hits and end
        out = np.zeros(hits.shape[0], dtype=int)
        for b, h in enumerate(hits):
            marks = np.r_[0, np.flatnonzero(h) + 1, h.size]
            out[b] = int(np.floor(np.diff(marks) / 6 + 1e-9).sum())
        return out

    for level0 in (6.0, 5.4):
        exact, missed = brute_force(opt, INFLOW, level0, weights, blocks_missed)
        assert missed == 0
        dp = float(np.interp(level0, opt.levels_m, plan.rows(0, sch.start_state)[0, opt.hold - 1]))
        assert dp == pytest.approx(exact, rel=1e-3, abs=0.02), f"from {level0} m"
        loose, gap_miss = brute_force(opt, INFLOW, level0, weights, gap_missed)
        assert gap_miss == 0 and loose <= dp + 0.2  # the blocks are a sufficient condition for the gaps


def test_closed_loop_reaches_the_level_in_the_window():
    st = _two_pumps({"level_m": 5.0, "every_h": 24, "window_h": [2.0, 2.1]})
    opt = ConstrainedOptimum(PhysicsStepModel(st), level_step_m=0.005, power_levels=(0.6, 0.8, 1.0))
    online = np.ones((INFLOW.size, st.n_pumps), dtype=bool)
    ctl = ConstrainedOptimumController(opt, INFLOW, online, start_utc=START)
    traj = run_closed_loop(VirtualStation(st), ctl, INFLOW, online, 6.0, start_utc=START)
    level = traj["level_m"].to_numpy()  # records 1 … 8
    assert (level[2:5] <= 5.05).any(), level
    plain = ConstrainedOptimumController(opt, INFLOW, online, start_utc=START, cleanout=False)
    free = run_closed_loop(VirtualStation(st), plain, INFLOW, online, 6.0, start_utc=START)
    assert (free["level_m"].to_numpy()[2:5] > 5.05).all()  # without it the optimum stays high
    with pytest.raises(ValueError, match="local time"):
        ConstrainedOptimumController(opt, INFLOW, online)


def test_default_motors_two_days_miss_no_cleanout():
    st = load_station("stations/default_motors.yaml")
    n = int(2 * 86400 / st.step_s)
    start = pd.Timestamp("2024-01-15", tz="UTC")
    q = generate_intake(st.virtual.intake, start.tz_localize(None), n, st.step_s, np.random.default_rng(3))[
        "inflow_m3h"
    ].to_numpy()
    online = np.ones((n, st.n_pumps), dtype=bool)
    kw = {"level_step_m": 0.05, "power_levels": (0.4, 0.6, 0.8, 1.0)}
    cols = [st.pump_columns(i)[0] for i in range(st.n_pumps)]
    out = {}
    for name, clean in (("cleanout", True), ("plain", False)):
        ctl = ConstrainedOptimumController(
            ConstrainedOptimum(PhysicsStepModel(st), **kw), q, online, start_utc=start, cleanout=clean
        )
        traj = run_closed_loop(VirtualStation(st), ctl, q, online, 6.0, start_utc=start)
        ep = EpisodeResult(
            level_m=np.r_[6.0, traj["level_m"].to_numpy()],
            energy_kwh=traj["energy_kwh"].to_numpy(),
            outflow_m3h=traj["outflow_m3h"].to_numpy(),
            power_kw=traj[cols].to_numpy(),
            overflow_m3=None,
            start_utc=start,
            online=online,
        )
        out[name] = (money_figures(st, [ep]), float(ep.energy_kwh.sum()), ep)
    m, energy, ep = out["cleanout"]
    assert m["cleanouts_missed"] == 0 and m["cleanouts_done"] >= 2 and m["limit_violations"] == 0
    assert out["plain"][0]["cleanouts_missed"] == 2  # the test can fail: without it none is done
    assert energy > out["plain"][1]  # the pump-downs cost energy
    assert (ep.level_m <= st.levels.alarm_m).all()


def test_cleanouts_missed_counts_windows_with_the_episode_start():
    """The KPIs' count with a window: clean-outs at 02:10 and, the next night, 05:50 (a 27.7-h gap,
    both in their 02-06 windows) miss none; a night without one misses one."""
    st = load_station("stations/default_motors.yaml")  # window 02-06 Europe/Lisbon (UTC in winter)
    dt_h = st.step_s / 3600
    n = int(3 * 24 / dt_h)  # three days from a winter midnight
    start = pd.Timestamp("2024-01-15", tz="UTC")
    level = np.full(n + 1, 6.0)

    def at(day: int, hour: float) -> int:
        return int(round((day * 24 + hour) / dt_h))

    level[at(0, 2 + 1 / 6)] = 3.5
    level[at(1, 5 + 5 / 6)] = 3.5

    def figures(with_start: bool) -> dict[str, float | int | None]:
        ep = EpisodeResult(
            level,
            np.zeros(n),
            np.zeros(n),
            np.zeros((n, st.n_pumps)),
            None,
            start_utc=start if with_start else None,
        )
        return money_figures(st, [ep])

    windowed = figures(True)
    assert windowed["cleanouts_done"] == 2 and windowed["cleanouts_missed"] == 1  # the third night's
    gaps = figures(False)  # without the start the gap rule: 2.2 h, 27.7 h (one miss), 42.2 h (one)
    assert gaps["cleanouts_missed"] == 2
    level[at(2, 3.0)] = 3.5
    assert figures(True)["cleanouts_missed"] == 0


def loop_backward_states(opt: ConstrainedOptimum, inflow, online, prices):
    """The constrained recursion written plainly, a loop over combinations and held steps (the
    form it had before the clean-out state): the vectorised one must give the same tables."""
    lv, d_n = opt.levels_m, opt.hold
    weight = opt.price_weights(prices, inflow.size)
    members = [np.flatnonzero(opt.combo == c) for c in range(opt.n_combos)]
    value = np.zeros((inflow.size + 1, opt.n_combos, d_n, lv.size))
    for t in range(inflow.size - 1, -1, -1):
        _, q, energy, feasible = opt._table(online[t])
        nxt = opt.model.next_level(lv[:, None], float(inflow[t]), q)
        stage = weight[t] * energy + opt.alarm_cost_kwh * (opt._out_of_band(nxt) + opt._over_max(q))
        stage[:, ~feasible] = np.inf
        vn = value[t + 1]
        q_change = stage + opt.interp_rows(nxt, vn[opt.combo, 0])
        best_change = np.stack([q_change[:, m].min(axis=1) for m in members], axis=1)
        for c, m in enumerate(members):
            other = np.delete(best_change, c, axis=1).min(axis=1)
            for j in range(d_n):
                same = (stage[:, m] + opt.interp_value(nxt[:, m], vn[c, min(j + 1, d_n - 1)])).min(axis=1)
                if j == d_n - 1:
                    value[t, c, j] = np.minimum(same, other)
                else:
                    value[t, c, j] = same if feasible[m].any() else other
    return value


@pytest.mark.parametrize("name", ["default_motors", "tunnel"])
def test_the_recursion_equals_the_plain_loop(name):
    st = load_station(f"stations/{name}.yaml")
    limits = {"min_run_s": 3 * st.step_s, "min_rest_s": 2 * st.step_s}
    st = Station.model_validate(
        {**st.model_dump(), "pumps": [{**p, "limits": limits} for p in st.model_dump()["pumps"]]}
    ).model_copy(update={"outflow_max_m3h": 9000.0 if name == "default_motors" else 20000.0})
    opt = ConstrainedOptimum(PhysicsStepModel(st), level_step_m=0.05, power_levels=(0.5, 0.75, 1.0))
    n = 30
    q = generate_intake(st.virtual.intake, "2024-01-15", n, st.step_s, np.random.default_rng(5))[
        "inflow_m3h"
    ].to_numpy()
    online = np.tile(st.available, (n, 1))
    online[10:20, 0] = False  # a pump offline for a while: combinations become impossible
    prices = np.where(np.arange(n) < 15, 0.08, 0.16)
    got = opt.backward_states(q, online, price_per_kwh=prices)
    ref = loop_backward_states(opt, q, online, prices)
    assert opt.hold == 3 and np.isfinite(ref).all()
    np.testing.assert_allclose(got, ref, rtol=1e-12, atol=0)


def test_a_clean_out_that_cannot_be_had_is_missed_not_infinite():
    """An intake above what two pumps lift: the pump-down is impossible in the window, so the plan
    pays one miss (an alarm record's cost) and goes on keeping the level under the alarm."""
    st = _two_pumps({"level_m": 5.0, "every_h": 24, "window_h": [2.0, 2.1]})
    opt = ConstrainedOptimum(PhysicsStepModel(st), level_step_m=0.01, power_levels=(0.6, 0.8, 1.0))
    storm = np.full(INFLOW.size, 9000.0)
    online = np.ones((storm.size, st.n_pumps), dtype=bool)
    sch = opt.schedule(storm.size, START)
    assert sch is not None
    plan = opt.backward_cleanout(storm, online, sch)
    v0 = float(np.interp(5.5, opt.levels_m, plan.rows(0, sch.start_state)[0, opt.hold - 1]))
    assert np.isfinite(v0) and opt.cleanout_cost_kwh <= v0 < 2 * opt.cleanout_cost_kwh
    ctl = ConstrainedOptimumController(opt, storm, online, start_utc=START)
    traj = run_closed_loop(VirtualStation(st), ctl, storm, online, 5.5, start_utc=START)
    level = np.r_[5.5, traj["level_m"].to_numpy()]
    assert (level[1:] > 5.05).all()  # never reached
    assert (level <= st.levels.alarm_m).all() and level[-1] > level[0]  # pumped, but not down
    assert traj["energy_kwh"].sum() > 0
