"""Today's rule control (DIGEST §2), checked from its own command log in closed loop."""

from __future__ import annotations

import numpy as np
import pytest

from wetwell.control.base import Observation
from wetwell.control.rules import RuleController
from wetwell.station.intake import generate_intake
from wetwell.station.plant import VirtualStation
from wetwell.station.simulate import run_closed_loop


@pytest.fixture(scope="module")
def log(station):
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


def test_exercises_staging(log):
    _, freq, _ = log
    n_running = (freq > 0).sum(axis=1)
    assert n_running.max() >= 4 and n_running.min() == 0


def _interlocked(station, traj):
    """Steps whose observed level (the level at the step's start) is at the high-level interlock."""
    seen = np.r_[6.0, traj["level_m"].to_numpy()[:-1]]
    on_m = station.rules.high_level_all_on_m
    return seen >= on_m if on_m is not None else np.zeros(len(seen), dtype=bool)


def test_high_level_interlock_runs_every_online_pump_at_max(station, log):
    traj, freq, online = log
    inter = _interlocked(station, traj)
    assert inter.sum() > 0, "the storm surges should reach the interlock level"
    f_full = np.array([p.drive.max_freq_hz if p.drive.kind == "vfd" else p.drive.rated_freq_hz for p in station.pumps])
    expected = np.where(online[inter], f_full, 0.0)
    np.testing.assert_allclose(freq[inter], expected)


def test_next_pump_starts_only_when_modulating_pumps_at_max(station, log):
    traj, freq, online = log
    f_max = 50.0
    vfd = station.is_vfd
    delay_steps = int(station.rules.start_delay_s // station.step_s)
    inter = _interlocked(station, traj)
    for k in range(1 + delay_steps, len(freq)):
        prev, cur = freq[k - 1] > 0, freq[k] > 0
        new = cur & ~prev
        if inter[k]:
            continue  # the interlock starts every pump at once (tested above)
        if new.any() and prev.any() and not (prev & ~online[k]).any():
            # the start_delay window ends with the step that starts the pump
            for j in range(delay_steps):
                assert np.all(freq[k - j][prev & vfd] >= f_max - 1e-9), (
                    f"step {k}: started before all VFD pumps were at max"
                )


def test_start_order_longest_stopped_and_stop_order_longest_running(station, log):
    traj, freq, online = log
    inter = _interlocked(station, traj)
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
            assert inter[k] or i == best, f"step {k}: started pump {i}, the longest stopped eligible was {best}"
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
