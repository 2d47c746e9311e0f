"""The safety supervisor: hard limits, every fallback trigger, recovery, and a property test."""

from __future__ import annotations

import time

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from wetwell.config import Station, default_station_path, load_station
from wetwell.control.base import Observation, PumpCommand
from wetwell.control.rules import RuleController
from wetwell.control.safety import SafetyLimits, SafetySupervisor
from wetwell.errors import ConfigError


class Fixed:
    """A controller that sends a given command (or raises / sleeps, when told to)."""

    def __init__(self, cmd: PumpCommand | None = None, *, raises: bool = False, sleep_s: float = 0.0) -> None:
        self.cmd, self.raises, self.sleep_s = cmd, raises, sleep_s
        self.resets = 0

    def reset(self, station: Station) -> None:
        self.resets += 1

    def act(self, obs: Observation) -> PumpCommand:
        if self.raises:
            raise ValueError("boom")
        if self.sleep_s:
            time.sleep(self.sleep_s)
        assert self.cmd is not None
        return self.cmd


@pytest.fixture(scope="module")
def station() -> Station:
    return load_station(default_station_path())


def obs_at(
    station: Station, level_m: float = 6.0, step: int = 0, online: np.ndarray | None = None
) -> Observation:
    n = station.n_pumps
    return Observation(
        step=step,
        level_m=level_m,
        inflow_m3h=6000.0,
        online=np.ones(n, dtype=bool) if online is None else online,
        power_kw=np.zeros(n),
        freq_hz=np.zeros(n),
    )


def frac(*v: float) -> PumpCommand:
    return PumpCommand(power_frac=np.array(v, dtype=float))


class Recorded:
    """A supervisor as a closed loop's controller, keeping every :class:`Decision` it made."""

    def __init__(self, sup: SafetySupervisor) -> None:
        self.sup, self.decisions = sup, []

    def reset(self, station: Station) -> None:
        self.sup.reset(station)

    def act(self, obs: Observation) -> PumpCommand:
        d = self.sup.decide(obs)
        self.decisions.append(d)
        return d.command


def make(station: Station, primary: Fixed, **limits: float) -> SafetySupervisor:
    sup = SafetySupervisor(primary, RuleController(), SafetyLimits(**limits))
    sup.reset(station)
    return sup


def test_clean_policy_command_passes_unchanged(station: Station) -> None:
    sup = make(station, Fixed(frac(0.4, 0.4, 0, 0, 0)))
    d = sup.decide(obs_at(station))
    assert not d.fallback and d.reasons == ()
    np.testing.assert_allclose(d.command.power_frac, [0.4, 0.4, 0, 0, 0])


@pytest.mark.parametrize(
    ("kwargs", "reason"),
    [
        ({"invalid": ["level_m"]}, "sensor_invalid:level_m"),
        ({"forecast_ok": False}, "forecast_unavailable"),
    ],
)
def test_reported_faults_fall_back(station: Station, kwargs: dict, reason: str) -> None:
    sup = make(station, Fixed(frac(0.4, 0.4, 0, 0, 0)))
    d = sup.decide(obs_at(station), **kwargs)
    assert d.fallback and reason in d.reasons
    assert d.command.freq_hz is not None  # the rule control's frequencies were sent


def test_nan_level_falls_back_even_if_unreported(station: Station) -> None:
    sup = make(station, Fixed(frac(0.4, 0.4, 0, 0, 0)))
    d = sup.decide(obs_at(station, level_m=float("nan")))
    assert d.fallback and "sensor_invalid:level_m" in d.reasons
    assert np.isfinite(d.command.values).all()


def test_policy_exception_slowness_and_bad_output(station: Station) -> None:
    d = make(station, Fixed(raises=True)).decide(obs_at(station))
    assert d.fallback and d.proposed is None and d.reasons[0].startswith("policy_error:ValueError")
    d = make(station, Fixed(frac(0.4, 0.4, 0, 0, 0), sleep_s=0.03), max_act_s=0.01).decide(obs_at(station))
    assert d.fallback and d.reasons[0].startswith("policy_slow")
    d = make(station, Fixed(frac(0.4, float("nan"), 0, 0, 0))).decide(obs_at(station))
    assert d.fallback and d.reasons[0].startswith("policy_bad_output")
    d = make(station, Fixed(frac(0.4, 0.4))).decide(obs_at(station))
    assert d.fallback and "shape" in d.reasons[0]


def test_level_guard_with_hysteresis_and_recovery(station: Station) -> None:
    sup = make(
        station, Fixed(frac(0.4, 0.4, 0, 0, 0)), guard_level_m=7.0, guard_release_m=0.3, recovery_steps=2
    )
    levels = [6.5, 7.0, 6.9, 6.75, 6.6, 6.6, 6.6]
    got = [sup.decide(obs_at(station, lv, k)) for k, lv in enumerate(levels)]
    fallback = [d.fallback for d in got]
    # 7.0 trips the guard; it holds until below 6.7 and hands back at once: a level is not a
    # fault of the policy, so no recovery steps.
    assert fallback == [False, True, True, True, False, False, False]
    assert any(r.startswith("level_guard") for r in got[2].reasons)
    assert got[4].reasons == ()


def test_a_fault_during_the_guard_still_needs_its_recovery(station: Station) -> None:
    sup = make(
        station, Fixed(frac(0.4, 0.4, 0, 0, 0)), guard_level_m=7.0, guard_release_m=0.3, recovery_steps=2
    )
    got = [sup.decide(obs_at(station, 7.1, 0), forecast_ok=False)]
    got += [sup.decide(obs_at(station, lv, k)) for k, lv in enumerate([6.9, 6.6, 6.6, 6.6], start=1)]
    assert [d.fallback for d in got] == [True, True, True, False, False]
    assert got[2].reasons == ("recovering:1/2",)


def test_guard_must_be_below_alarm(station: Station) -> None:
    with pytest.raises(ConfigError, match="guard_level_m"):
        make(station, Fixed(frac(0, 0, 0, 0, 0)), guard_level_m=station.levels.alarm_m)


def test_hard_limits(station: Station) -> None:
    online = np.array([True, True, True, False, True])
    sup = make(station, Fixed(frac(1.7, -0.2, 0.3, 0.9, 0.7)), max_delta_frac=1.0)
    d = sup.decide(obs_at(station, online=online))
    # Clipped to [0, 1]; pump 4 offline → 0; the fixed-speed pump 5 snaps to on (≥ 0.5).
    np.testing.assert_allclose(d.command.power_frac, [1.0, 0.0, 0.3, 0.0, 1.0])
    assert d.limited


def test_rate_limit_on_policy_power(station: Station) -> None:
    policy = Fixed(frac(0.3, 0.3, 0, 0, 0))
    sup = make(station, policy, max_delta_frac=0.2)
    d0 = sup.decide(obs_at(station, step=0))
    # From stopped, a start may only reach max(Δ, the stop threshold) = 0.2.
    np.testing.assert_allclose(d0.command.power_frac, [0.2, 0.2, 0, 0, 0])
    policy.cmd = frac(0.9, 0.0, 0, 0, 0)
    d1 = sup.decide(obs_at(station, step=1))
    # +0.7 asked, +0.2 allowed; stopping a pump is always allowed.
    np.testing.assert_allclose(d1.command.power_frac, [0.4, 0.0, 0, 0, 0])
    assert any("rate-limited" in x for x in d1.limited)


def test_frequency_limits(station: Station) -> None:
    vfd_min = station.pumps[0].drive.min_freq_hz
    sup = make(station, Fixed(PumpCommand(freq_hz=np.array([60.0, 10.0, -5.0, 0.0, 20.0]))), max_delta_hz=50)
    d = sup.decide(obs_at(station))
    # Above max → max; below min but running → min; negative → stopped; fixed-speed → rated.
    np.testing.assert_allclose(d.command.freq_hz, [50.0, vfd_min, 0.0, 0.0, 50.0])


# ---------------------------------------------------------------- property test

floats = st.floats(allow_nan=True, allow_infinity=True, width=64)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    level=floats,
    values=st.lists(floats, min_size=5, max_size=5),
    kind=st.sampled_from(["power_frac", "freq_hz"]),
    online=st.lists(st.booleans(), min_size=5, max_size=5),
    raises=st.booleans(),
    forecast_ok=st.booleans(),
    steps=st.integers(1, 4),
)
def test_supervised_command_always_within_limits(
    level: float,
    values: list[float],
    kind: str,
    online: list[bool],
    raises: bool,
    forecast_ok: bool,
    steps: int,
) -> None:
    station = load_station(default_station_path())
    cmd = PumpCommand(**{kind: np.array(values)})
    sup = make(station, Fixed(cmd, raises=raises))
    on = np.array(online)
    lo = np.array([p.drive.min_freq_hz for p in station.pumps])
    hi = np.array([p.drive.max_freq_hz for p in station.pumps])
    for k in range(steps):
        d = sup.decide(obs_at(station, level, k, on), forecast_ok=forecast_ok)
        v = d.command.values
        assert v.shape == (station.n_pumps,) and np.isfinite(v).all()
        assert (v[~on] == 0).all()
        if d.command.power_frac is not None:
            assert ((v >= 0) & (v <= 1)).all()
            assert set(np.unique(v[~station.is_vfd])) <= {0.0, 1.0}
        else:
            assert ((v == 0) | ((v >= lo) & (v <= hi))).all()
        if not np.isfinite(level) or raises or not forecast_ok:
            assert d.fallback


# ---------------------------------------------------------------- low-level guard


def test_low_guard_steps_down_and_stops_at_the_bottom(station: Station) -> None:
    sup = make(station, Fixed(frac(1, 1, 1, 1, 1)))
    low_m = SafetyLimits().low_guard_m(station)
    assert low_m == pytest.approx(station.levels.band_low_m + 0.3)
    d = sup.decide(obs_at(station, low_m + 0.5, 0))
    assert not d.fallback  # above the guard the policy's (rate-limited) command passes
    d = sup.decide(obs_at(station, low_m, 1))
    assert d.fallback and any(r.startswith("low_level_guard") for r in d.reasons)
    vfd = station.is_vfd
    lo = np.array([p.drive.min_freq_hz for p in station.pumps])
    v = d.command.values
    # The rules' minimum: VFDs at most at minimum frequency, the fixed-speed pump stopped.
    assert (v[~vfd] == 0).all() and (v[vfd] <= lo[vfd] + 1e-9).all()
    d = sup.decide(obs_at(station, station.levels.bottom_m - 0.01, 2))
    assert (d.command.values == 0).all()


def test_full_power_policy_never_leaves_the_band_low_edge(station: Station) -> None:
    """Every pump flat out for two days of the virtual station's own intake: the level stays in the band."""
    import pandas as pd

    from wetwell.station.intake import generate_intake
    from wetwell.station.plant import VirtualStation
    from wetwell.station.simulate import run_closed_loop

    n = int(2 * 86400 / station.step_s)
    intake = generate_intake(
        station.virtual.intake, pd.Timestamp("2024-06-01"), n, station.step_s, np.random.default_rng(3)
    )["inflow_m3h"].to_numpy()
    online = np.ones((n, station.n_pumps), dtype=bool)
    full = Fixed(frac(*([1.0] * station.n_pumps)))
    raw = run_closed_loop(VirtualStation(station), full, intake, online, station.levels.setpoint_m)
    # Unsupervised, the same policy drains the tank to the floor (the test can fail).
    assert raw["level_m"].min() < station.levels.band_low_m
    sup = SafetySupervisor(full, RuleController(), SafetyLimits())
    traj = run_closed_loop(VirtualStation(station), sup, intake, online, station.levels.setpoint_m)
    assert traj["level_m"].min() >= station.levels.band_low_m


# ---------------------------------------------------------------- motor limits


class Chatter:
    """A policy that switches pumps on and off at random every step (seeded)."""

    def __init__(self, seed: int) -> None:
        self.rng = np.random.default_rng(seed)

    def reset(self, station: Station) -> None:
        self.n = station.n_pumps

    def act(self, obs: Observation) -> PumpCommand:
        return PumpCommand(power_frac=np.where(self.rng.random(self.n) < 0.5, 0.0, 0.8))


def test_motor_limits_hold_in_closed_loop_and_every_change_is_named() -> None:
    """A chattering policy on the virtual station, supervised: the log breaks no limit."""
    import pandas as pd

    from wetwell.control.limits import violations
    from wetwell.station.intake import generate_intake
    from wetwell.station.plant import VirtualStation
    from wetwell.station.simulate import run_closed_loop

    station = load_station(default_station_path().parent / "default_motors.yaml")
    n = int(86400 / station.step_s)
    intake = generate_intake(
        station.virtual.intake, pd.Timestamp("2024-01-10"), n, station.step_s, np.random.default_rng(5)
    )["inflow_m3h"].to_numpy()
    online = np.ones((n, station.n_pumps), dtype=bool)
    online[200:230, 1] = False
    cols = [station.pump_columns(i)[0] for i in range(station.n_pumps)]
    raw = run_closed_loop(VirtualStation(station), Chatter(1), intake, online, station.levels.setpoint_m)
    v_raw = violations(station, raw[cols].to_numpy() > 0, online)
    assert sum(v_raw.values()) > 50  # unsupervised it breaks them (the test can fail)
    recorded = Recorded(SafetySupervisor(Chatter(1), RuleController(), SafetyLimits()))
    traj = run_closed_loop(VirtualStation(station), recorded, intake, online, station.levels.setpoint_m)
    notes = [x for d in recorded.decisions for x in d.limited if x.startswith("motor_limit:")]
    v = violations(station, traj[cols].to_numpy() > 0, online)
    assert v == dict.fromkeys(v, 0), v
    assert any(":start_refused:min_rest_s" in x for x in notes)
    assert any(":stop_held:min_run_s" in x for x in notes)
    assert all(x.split(":")[1] in {p.name for p in station.pumps} for x in notes)


def test_motor_limits_yield_at_the_bottom_level() -> None:
    station = load_station(default_station_path().parent / "default_motors.yaml")
    sup = make(station, Fixed(frac(0.8, 0, 0, 0, 0)))
    d = sup.decide(obs_at(station, 5.0, 0))
    assert d.command.values[0] > 0
    d = sup.decide(obs_at(station, station.levels.bottom_m - 0.01, 1))
    assert (d.command.values == 0).all()


def test_level_guard_runs_every_online_pump_at_full_speed(station: Station) -> None:
    online = np.array([True, True, False, True, True])
    sup = make(station, Fixed(frac(0.3, 0.3, 0.3, 0, 0)), guard_level_m=7.0)
    d = sup.decide(obs_at(station, 7.05, online=online))
    assert d.fallback and any(r.startswith("level_guard") for r in d.reasons)
    full = [p.drive.max_freq_hz if p.drive.kind == "vfd" else p.drive.rated_freq_hz for p in station.pumps]
    np.testing.assert_allclose(d.command.freq_hz, np.where(online, full, 0.0))
    assert "level_guard:all_on" in d.limited
    # the old behaviour on request: the rules' own command (one pump staged in from a standstill)
    old = make(station, Fixed(frac(0.3, 0.3, 0.3, 0, 0)), guard_level_m=7.0, guard_action="fallback")
    d = old.decide(obs_at(station, 7.05, online=online))
    assert d.fallback and int((d.command.freq_hz > 0).sum()) == 1


def _supervised_levels(
    station: Station,
    policy_frac: PumpCommand,
    limits: SafetyLimits,
    inflow_m3h: float,
    n_steps: int,
    start_m: float,
) -> np.ndarray:
    """A fixed policy under the supervisor on the virtual station's physics: the level at the end of each step."""
    from wetwell.station.plant import VirtualStation
    from wetwell.station.simulate import run_closed_loop

    traj = run_closed_loop(
        VirtualStation(station),
        SafetySupervisor(Fixed(policy_frac), RuleController(), limits),
        np.full(n_steps, inflow_m3h),
        np.ones((n_steps, station.n_pumps), dtype=bool),
        start_m,
    )
    return traj["level_m"].to_numpy()


def _under_pumping_run(station: Station, guard_action: str) -> np.ndarray:
    """A policy that pumps less than a steady intake, supervised, on the virtual station's physics."""
    return _supervised_levels(
        station, frac(0.0, 0.25, 0.27, 0.25, 0.0), SafetyLimits(guard_action=guard_action), 8000.0, 40, 6.7
    )


def test_the_guard_keeps_an_under_pumping_policy_out_of_the_alarm_band(station: Station) -> None:
    # The plant's own level log is the reference: the policy alone lets the level rise ~0.05 m a
    # step; the guard (at 7.0 m, released at 6.7 m) must stop it before the alarm level.
    alarm = station.levels.alarm_m
    level = _under_pumping_run(station, "all_on")
    assert level.max() > 6.95  # the guard was reached, repeatedly
    assert (level > alarm).sum() == 0
    assert level.min() > station.levels.band_low_m  # and flat out never empties the well
    # Handing the rising tank to the rules' shadow state instead runs into the alarm band.
    assert (_under_pumping_run(station, "fallback") > alarm).sum() > 0


@pytest.mark.parametrize("look_ahead", ["rise", "command"])
def test_the_guard_acts_before_a_step_can_carry_the_level_past_the_alarm(
    station: Station, look_ahead: str
) -> None:
    """A storm's intake against a policy that pumps far too little raises the level more in one
    step than the guard's margin below the alarm level: a guard on the level alone lets it end
    steps above the alarm level; with ``guard_look_ahead`` (``rise``: the level one step ahead at
    the last step's rise; ``command``: the level the policy's command would leave) the plant's
    own level log never does."""

    def run(limits: SafetyLimits) -> np.ndarray:
        return np.concatenate(
            [[6.6], _supervised_levels(station, frac(0.0, 0.2, 0.0, 0.2, 0.0), limits, 14_000.0, 60, 6.6)]
        )

    ahead = SafetyLimits(guard_look_ahead=look_ahead)
    level = run(ahead)
    margin = station.levels.alarm_m - ahead.guard_m(station)
    # the case is one a guard on the level alone cannot hold: the policy's steps rise by more
    assert np.diff(level).max() > margin
    assert level.max() > ahead.guard_m(station) - ahead.guard_release_m  # it was reached
    assert (level > station.levels.alarm_m).sum() == 0
    assert (run(SafetyLimits()) > station.levels.alarm_m).sum() > 0  # the default reads the level alone


@pytest.mark.parametrize("look_ahead", ["rise", "command"])
def test_the_look_ahead_holds_a_storm_on_a_station_of_other_pumps_and_a_15_min_step(look_ahead: str) -> None:
    """The tunnel (seven pumps of two sizes in service, 15-min steps, alarm at 5.5 m): 20,000 m³/h
    against a policy whose set-points are too low to lift any water raises the level 0.67 m in a
    step, three times the guard's margin; the level-alone guard lets steps end above the alarm
    level, either look-ahead none."""
    from pathlib import Path

    tunnel = load_station(Path(__file__).resolve().parents[2] / "stations" / "tunnel.yaml")
    v = np.zeros(tunnel.n_pumps)
    v[::2] = 0.2

    def run(limits: SafetyLimits) -> np.ndarray:
        start = tunnel.levels.setpoint_m
        return np.concatenate(
            [[start], _supervised_levels(tunnel, PumpCommand(power_frac=v), limits, 20_000.0, 40, start)]
        )

    ahead = SafetyLimits(guard_look_ahead=look_ahead)
    level = run(ahead)
    assert np.diff(level).max() > 3 * (tunnel.levels.alarm_m - ahead.guard_m(tunnel))
    assert level.max() > ahead.guard_m(tunnel) - ahead.guard_release_m  # it was reached
    assert (level > tunnel.levels.alarm_m).sum() == 0
    assert (run(SafetyLimits()) > tunnel.levels.alarm_m).sum() > 0


class FillThenEmpty:
    """Pumps little until the level reaches ``top_m``, then every pump flat out down to 6 m: a
    controller that lets a storm fill the tank fast and stops it in time (as MPC does)."""

    def __init__(self, n_pumps: int, top_m: float) -> None:
        self.n, self.top_m, self.emptying = n_pumps, top_m, False

    def reset(self, station: Station) -> None:
        self.emptying = False

    def act(self, obs: Observation) -> PumpCommand:
        if obs.level_m >= self.top_m:
            self.emptying = True
        elif obs.level_m < 6.0:
            self.emptying = False
        low = np.zeros(self.n)
        low[1::2] = 0.2
        return PumpCommand(power_frac=np.ones(self.n) if self.emptying else low)


def test_the_look_ahead_on_the_command_leaves_a_controller_that_answers_the_rise_in_charge(
    station: Station,
) -> None:
    """The same storm against a controller that fills the tank fast and turns every pump on at
    6.8 m: the look-ahead on the last rise takes it over while it is already pumping the tank
    down; the look-ahead on its command does not, and neither lets a step end above the alarm."""
    from wetwell.station.plant import VirtualStation
    from wetwell.station.simulate import run_closed_loop

    def run(look_ahead: str) -> tuple[np.ndarray, int]:
        recorded = Recorded(
            SafetySupervisor(
                FillThenEmpty(station.n_pumps, 6.8),
                RuleController(),
                SafetyLimits(guard_look_ahead=look_ahead),
            )
        )

        n = 60
        traj = run_closed_loop(
            VirtualStation(station),
            recorded,
            np.full(n, 14_000.0),
            np.ones((n, station.n_pumps), dtype=bool),
            6.0,
        )
        return traj["level_m"].to_numpy(), sum(d.fallback for d in recorded.decisions)

    rise_levels, rise_taken = run("rise")
    command_levels, command_taken = run("command")
    assert command_levels.max() > 6.8  # the controller's own turn to pump down was reached
    assert (rise_levels > station.levels.alarm_m).sum() == 0
    assert (command_levels > station.levels.alarm_m).sum() == 0
    assert command_taken * 3 <= rise_taken, (command_taken, rise_taken)
