"""Today's rule control (DIGEST §2), checked from its own command log in closed loop."""

from __future__ import annotations

import numpy as np
import pytest

from wetwell.control.base import Observation
from wetwell.control.rules import RuleController
from wetwell.station.intake import generate_intake
from wetwell.station.plant import VirtualStation
from wetwell.station.simulate import run_closed_loop


def _storm_log(station):
    """Four stormy winter days with one pump in maintenance for a day."""
    rng = np.random.default_rng(7)
    n = int(4 * 86400 / station.step_s)
    intake = generate_intake(station.virtual.intake, "2024-01-05", n, station.step_s, rng)[
        "inflow_m3h"
    ].to_numpy()
    intake = intake * np.where(np.arange(n) % 1400 < 300, 1.5, 1.0)  # storm surges
    online = np.ones((n, station.n_pumps), dtype=bool)
    online[n // 3 : n // 3 + 720, 1] = False
    traj = run_closed_loop(VirtualStation(station), RuleController(), intake, online, 6.0)
    freq = traj[[f"pump{i + 1}_command" for i in range(station.n_pumps)]].to_numpy()
    return traj, freq, online


@pytest.fixture(scope="module")
def log(station):
    """The staging rules of DIGEST §2 on their own: the station without its high-level interlock."""
    rules = station.rules.model_copy(update={"high_level_all_on_m": None, "high_level_off_m": None})
    return _storm_log(station.model_copy(update={"rules": rules}))


@pytest.fixture(scope="module")
def interlock_log(station):
    assert station.rules.high_level_all_on_m is not None, "the default station carries an interlock"
    return _storm_log(station)


def test_exercises_staging(log):
    _, freq, _ = log
    n_running = (freq > 0).sum(axis=1)
    assert n_running.max() >= 4 and n_running.min() == 0


def _interlocked(station, traj):
    """Steps the interlock holds: on at ``high_level_all_on_m``, off below ``high_level_off_m`` (levels seen at step start)."""
    seen = np.r_[6.0, traj["level_m"].to_numpy()[:-1]]
    on_m = station.rules.high_level_all_on_m
    off_m = station.rules.high_level_off_m if station.rules.high_level_off_m is not None else on_m
    held, state = np.zeros(len(seen), dtype=bool), False
    for k, h in enumerate(seen):
        state = True if h >= on_m else (False if h < off_m else state)
        held[k] = state
    return held


def test_high_level_interlock_runs_every_online_pump_at_max_until_release(station, interlock_log):
    traj, freq, online = interlock_log
    held = _interlocked(station, traj)
    seen = np.r_[6.0, traj["level_m"].to_numpy()[:-1]]
    assert held.sum() > 0, "the storm surges should reach the interlock level"
    full = np.array(
        [p.drive.max_freq_hz if p.drive.kind == "vfd" else p.drive.rated_freq_hz for p in station.pumps]
    )
    np.testing.assert_allclose(freq[held], np.where(online[held], full, 0.0))
    # released: back under the PI law, which has every online pump at full speed on no step
    # below the set-point
    at_full = np.all(freq == np.where(online, full, 0.0), axis=1)
    below = ~held & (seen < station.levels.setpoint_m)
    assert below.any() and not at_full[below].any()
    # the interlock keeps the station out of overflow on these surges
    assert traj["level_m"].max() < station.levels.overflow_m


def test_interlock_hysteresis_from_a_level_sequence(station):
    """On at ``high_level_all_on_m``, held until the level is below ``high_level_off_m``."""
    on_m, off_m = station.rules.high_level_all_on_m, station.rules.high_level_off_m
    assert on_m is not None and off_m is not None and off_m < on_m
    ctl = RuleController()
    ctl.reset(station)
    online = np.ones(station.n_pumps, dtype=bool)
    online[1] = False
    mid = 0.5 * (on_m + off_m)
    levels = [station.levels.setpoint_m + 0.3, on_m, mid, off_m, off_m - 0.01, mid]
    held = []
    for k, h in enumerate(levels):
        zeros = np.zeros(station.n_pumps)
        obs = Observation(step=k, level_m=h, inflow_m3h=8000.0, online=online, power_kw=zeros, freq_hz=zeros)
        cmd = ctl.act(obs)
        held.append(bool(np.all(cmd.freq_hz[online] == 50.0)) and cmd.freq_hz[1] == 0.0)
    # below on_m at first; on at on_m; held at mid and at off_m; released just below off_m; stays off at mid
    assert held == [False, True, True, True, False, False]


def test_next_pump_starts_only_when_modulating_pumps_at_max(station, log):
    _, freq, online = log
    f_max = 50.0
    vfd = station.is_vfd
    delay_steps = int(station.rules.start_delay_s // station.step_s)
    for k in range(1 + delay_steps, len(freq)):
        prev, cur = freq[k - 1] > 0, freq[k] > 0
        new = cur & ~prev
        if new.any() and prev.any() and not (prev & ~online[k]).any():
            # the start_delay window ends with the step that starts the pump
            for j in range(delay_steps):
                assert np.all(freq[k - j][prev & vfd] >= f_max - 1e-9), (
                    f"step {k}: started before all VFD pumps were at max"
                )


def test_start_order_longest_stopped_and_stop_order_longest_running(station, log):
    _, freq, online = log
    n_p = station.n_pumps
    vfd = station.is_vfd
    stopped_at = np.zeros(n_p)
    started_at = np.full(n_p, np.inf)
    checked_starts = checked_stops = 0
    for k in range(1, len(freq)):
        prev, cur = freq[k - 1] > 0, freq[k] > 0
        for i in np.flatnonzero(cur & ~prev):
            n_needed = int(cur.sum())
            eligible = [j for j in range(n_p) if online[k, j] and not prev[j] and (vfd[j] or n_needed >= 3)]
            best = min(eligible, key=lambda j: (stopped_at[j], j))
            assert i == best, f"step {k}: started pump {i}, the longest stopped eligible was {best}"
            checked_starts += 1
            started_at[i] = k
        for i in np.flatnonzero(prev & ~cur):
            stopped_at[i] = k
            if not online[k, i]:
                continue
            longest = started_at[i] == min(started_at[j] for j in np.flatnonzero(prev))
            if vfd[i]:
                assert longest, f"step {k}: stopped pump {i}, not the longest running"
            else:
                assert longest or prev.sum() - 1 < 3, f"step {k}: fixed-speed pump stopped out of turn"
            checked_stops += 1
    assert checked_starts > 5 and checked_stops > 5


def test_fixed_speed_pump_only_with_three_or_more(station, log):
    _, freq, _ = log
    fixed = np.flatnonzero(~station.is_vfd)
    n_running = (freq > 0).sum(axis=1)
    for i in fixed:
        assert np.all(n_running[freq[:, i] > 0] >= 3)
        assert np.all(freq[freq[:, i] > 0, i] == 50.0)


def test_frequencies_within_drive_limits(station, log):
    _, freq, _ = log
    running = freq[freq > 0]
    assert running.min() >= 35.0 - 1e-9 and running.max() <= 50.0 + 1e-9


def test_level_above_setpoint_starts_first_pump(station):
    ctl = RuleController()
    ctl.reset(station)
    zeros = np.zeros(station.n_pumps)
    online = np.ones(station.n_pumps, dtype=bool)
    below = ctl.act(Observation(0, station.levels.setpoint_m - 0.2, 5000.0, online, zeros, zeros))
    assert not below.running.any()
    above = ctl.act(Observation(1, station.levels.setpoint_m + 0.2, 5000.0, online, zeros, zeros))
    assert above.running.sum() == 1 and above.running[0]


# ---------------------------------------------------------------- money and motors


@pytest.fixture(scope="module")
def motors_log():
    """Two winter days of the rules on the station with motor limits, clean-out and alternation."""
    import pandas as pd

    from wetwell.config import default_station_path, load_station

    station = load_station(default_station_path().parent / "default_motors.yaml")
    rng = np.random.default_rng(11)
    n = int(2 * 86400 / station.step_s)
    start = pd.Timestamp("2024-01-08", tz="UTC")
    intake = generate_intake(station.virtual.intake, start.tz_localize(None), n, station.step_s, rng)[
        "inflow_m3h"
    ].to_numpy()
    online = np.ones((n, station.n_pumps), dtype=bool)
    online[300:500, 0] = False
    rules = RuleController()
    traj = run_closed_loop(VirtualStation(station), rules, intake, online, 6.0, start_utc=start)
    return station, traj, online, rules, start


def test_rules_break_no_motor_limit(motors_log):
    from wetwell.control.limits import violations, worst_window_starts

    station, traj, online, _, _ = motors_log
    running = traj[[station.pump_columns(i)[0] for i in range(station.n_pumps)]].to_numpy() > 0
    assert running.sum(axis=1).max() >= 3  # the staging is exercised
    v = violations(station, running, online)
    assert v == dict.fromkeys(v, 0), v
    assert worst_window_starts(running, station.step_s) <= 6


def test_rules_clean_out_once_a_night_in_the_window(motors_log):
    from wetwell.alarm import cleaned

    station, traj, _, rules, start = motors_log
    c = station.cleanout
    hit = cleaned(traj["level_m"].to_numpy(), c)
    entries = np.flatnonzero(hit[1:] & ~hit[:-1]) + 1
    assert rules.cleanouts == 2 and entries.size == 2
    local = (start + pd_steps(entries + 1, station.step_s)).tz_convert(station.tariff.timezone)
    assert ((local.hour >= c.window_h[0]) & (local.hour < c.window_h[1] + 2)).all()  # begun in the window
    assert (traj["level_m"] >= station.levels.band_low_m).all()  # a pump-down is not dry running


def pd_steps(k, step_s):
    import pandas as pd

    return pd.to_timedelta(np.asarray(k) * step_s, unit="s")


def test_alternation_starts_the_pump_of_fewest_run_hours_within_its_type(motors_log):
    """Every single start, replayed from the log: the pump started had the fewest run hours of
    the stopped, online pumps of its type that the motor limits let start."""
    from wetwell.control.limits import MotorLimiter, run_hours

    station, traj, online, rules, _ = motors_log
    running = traj[[station.pump_columns(i)[0] for i in range(station.n_pumps)]].to_numpy() > 0
    types = station.pump_types
    lim = MotorLimiter(station, 1)
    lim.reset(running=running[:1])
    lim.commit(running[:1])
    hours = running[0] * station.step_s / 3600
    checked = 0
    for k in range(1, running.shape[0]):
        may_start, _ = lim.allowed()
        started = np.flatnonzero(running[k] & ~running[k - 1])
        if started.size == 1:
            i = int(started[0])
            peers = (types == types[i]) & ~running[k - 1] & online[k] & may_start[0]
            assert hours[i] <= hours[peers].min() + 1e-9, (k, i, hours)
            checked += 1
        lim.commit(running[k : k + 1])
        hours = hours + running[k] * station.step_s / 3600
    assert checked >= 5
    assert np.allclose(rules.run_hours, run_hours(running[:-1], station.step_s), atol=1e-9)


def test_rules_start_the_smaller_pumps_first_on_a_station_of_two_sizes():
    from wetwell.config import default_station_path, load_station

    tunnel = load_station(default_station_path().parent / "tunnel.yaml")
    tunnel = tunnel.model_copy(
        update={"alternation": tunnel.alternation.model_copy(update={"sizes": "smallest_first"})}
    )
    rng = np.random.default_rng(2)
    n = int(3 * 86400 / tunnel.step_s)
    intake = generate_intake(tunnel.virtual.intake, "2024-01-05", n, tunnel.step_s, rng)[
        "inflow_m3h"
    ].to_numpy()
    online = np.tile(tunnel.available, (n, 1))
    traj = run_closed_loop(VirtualStation(tunnel), RuleController(), intake, online, tunnel.levels.setpoint_m)
    running = traj[[tunnel.pump_columns(i)[0] for i in range(tunnel.n_pumps)]].to_numpy() > 0
    small, large = tunnel.pump_types == 0, tunnel.pump_types == 1
    some_large = running[:, large].any(axis=1)
    assert some_large.any() and (~some_large).any()
    # whenever a large pump runs, every online small pump runs too
    assert running[some_large][:, small].all()
