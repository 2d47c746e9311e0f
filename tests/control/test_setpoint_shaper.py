"""The supervisor's per-step shaping, vectorised (``SetpointShaper``), against ``SafetySupervisor`` itself.

The reference is the supervisor's own decision on the same observations: on every step the
policy is in charge its power command must equal the shaper's bit for bit; on the high guard's
steps every online pump runs flat out in both; the guards engage on the same steps. Stations:
the default (four VFDs and a fixed-speed pump, 2-min step), ``default_motors`` and the tunnel
(eight VFDs, 15-min step) — with motor limits, the outflow cap and the clean-out taken off, as
they act after the shaping (the environment applies the motor limits itself).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from wetwell.config import Station, load_station
from wetwell.control.base import Observation, PumpCommand
from wetwell.control.rules import RuleController
from wetwell.control.safety import REASON_GUARD, REASON_LOW_GUARD, SafetySupervisor
from wetwell.control.shaping import SafetyLimits, SetpointShaper, rate_limit_frac

STATIONS = Path(__file__).resolve().parents[2] / "stations"


def _bare(name: str) -> Station:
    """The station without what acts after the shaping (motor limits, outflow cap, clean-out)."""
    s = load_station(STATIONS / f"{name}.yaml")
    pumps = [p.model_copy(update={"limits": type(p.limits)()}) for p in s.pumps]
    out = s.model_copy(update={"pumps": pumps, "outflow_max_m3h": None, "cleanout": None})
    assert not out.has_motor_limits
    return out


_BY_NAME = {n: _bare(n) for n in ("default", "default_motors", "tunnel")}


class Replay:
    """A primary that sends the given power set-points, one row per step."""

    def __init__(self, rows: np.ndarray) -> None:
        self.rows, self.k = rows, 0

    def reset(self, station: Station) -> None:
        self.k = 0

    def act(self, obs: Observation) -> PumpCommand:
        row = self.rows[self.k]
        self.k += 1
        return PumpCommand(power_frac=row.copy())


ACTION = st.one_of(
    st.sampled_from([0.0, 0.1, 0.15, 0.2, 0.5, 0.49, 0.7, 1.0]), st.floats(-0.2, 1.2, allow_nan=False)
)


@st.composite
def sequences(
    draw: st.DrawFn,
) -> tuple[str, int, np.ndarray, np.ndarray, np.ndarray, np.ndarray, SafetyLimits]:
    name = draw(st.sampled_from(sorted(_BY_NAME)))
    s = _BY_NAME[name]
    n_slots = draw(st.integers(1, 3))
    n_steps = draw(st.integers(1, 30))
    n_p, lv = s.n_pumps, s.levels
    shape = (n_steps, n_slots, n_p)
    actions = np.array(draw(st.lists(ACTION, min_size=int(np.prod(shape)), max_size=int(np.prod(shape)))))
    online = np.array(
        draw(st.lists(st.booleans() | st.just(True), min_size=actions.size, max_size=actions.size))
    )
    measured = np.array(draw(st.lists(st.floats(0, 1), min_size=actions.size, max_size=actions.size)))
    start = draw(st.lists(st.floats(lv.bottom_m - 0.2, lv.overflow_m), min_size=n_slots, max_size=n_slots))
    moves = draw(st.lists(st.floats(-0.7, 0.7), min_size=n_steps * n_slots, max_size=n_steps * n_slots))
    levels = np.asarray(start) + np.cumsum(np.reshape(moves, (n_steps, n_slots)), axis=0)
    levels = np.clip(levels, lv.bottom_m - 0.3, lv.overflow_m)
    limits = SafetyLimits(
        max_delta_frac=draw(st.sampled_from([0.1, 0.15, 0.3, 0.5, 1.0])),
        guard_action=draw(st.sampled_from(["all_on", "fallback"])),
        guard_look_ahead=draw(st.sampled_from(["off", "rise", "command"])),
    )
    # the intake: up to what lifts an empty tank ~1.5 m in one step (storms beyond the pumps)
    top_m3h = 1.5 * s.tank.plan_area_m2 * 3600.0 / s.step_s if s.tank.plan_area_m2 else 20_000.0
    intake = draw(st.lists(st.floats(0, top_m3h), min_size=n_steps * n_slots, max_size=n_steps * n_slots))
    return (
        name,
        n_slots,
        actions.reshape(shape),
        online.reshape(shape),
        measured.reshape(shape),
        levels,
        np.reshape(intake, (n_steps, n_slots)),
        limits,
    )


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(sequences())
def test_the_shaper_sends_what_the_supervisor_sends(case):
    name, n_slots, actions, online, measured, levels, intake, limits = case
    s = _BY_NAME[name]
    rated = np.array([p.rated_power_kw for p in s.pumps])
    sups = [SafetySupervisor(Replay(actions[:, i]), RuleController(), limits) for i in range(n_slots)]
    for sup in sups:
        sup.reset(s)
    shaper = SetpointShaper(s, limits, n_slots)
    last: list[PumpCommand | None] = [None] * n_slots
    policy_steps = 0
    for t in range(len(levels)):
        obs = [
            Observation(
                step=t,
                level_m=float(levels[t, i]),
                inflow_m3h=float(intake[t, i]),
                online=online[t, i],
                power_kw=measured[t, i] * rated,
                freq_hz=np.zeros(s.n_pumps),
            )
            for i in range(n_slots)
        ]
        # the supervisor's reference: the last power command sent, else the measurement
        ref = np.array(
            [
                last[i].values
                if last[i] is not None and last[i].power_frac is not None
                else o.power_kw / rated
                for i, o in enumerate(obs)
            ]
        )
        shaped = shaper.shape(actions[t], ref, online[t], levels[t], intake[t])
        for i, sup in enumerate(sups):
            d = sup.decide(obs[i])
            high = any(r.startswith(f"{REASON_GUARD}:") for r in d.reasons)
            if any(r.endswith("a step ahead") for r in d.reasons):
                event("the high guard engaged on the command's level a step ahead")
            low = any(r.startswith(f"{REASON_LOW_GUARD}:") for r in d.reasons)
            assert (bool(shaper.guards.high[i]), bool(shaper.guards.low[i])) == (high, low)
            assert bool(shaper.held[i]) == d.fallback
            if not d.fallback:
                policy_steps += 1
                assert d.command.power_frac is not None
                np.testing.assert_array_equal(shaped[i], d.command.power_frac)
            elif high and limits.guard_action == "all_on":
                assert d.command.freq_hz is not None
                np.testing.assert_array_equal(shaped[i] > 0, d.command.freq_hz > 0)
                np.testing.assert_array_equal(shaped[i], np.where(online[t, i], 1.0, 0.0))
            elif levels[t, i] <= s.levels.bottom_m:
                assert not shaped[i].any()
            elif low and not high:  # the agent stands in for the rules, stepped down the same way
                floor = max(s.control.power_stop_frac, 1e-3)
                assert (shaped[i][~s.is_vfd] == 0).all() and (shaped[i] <= floor).all()
            last[i] = d.command


@pytest.mark.parametrize("stop_frac", [0.0, 0.15, 0.6])
def test_rate_limit_by_hand(stop_frac):
    """Stopping always allowed; a start reaches max(d, stop); otherwise ±d of the last set-point."""
    d = 0.5
    v = np.array([0.0, 1.0, 1.0, 0.1, 0.9, 0.05])
    ref = np.array([1.0, 0.0, 0.3, 0.9, 0.2, 0.05])
    out = rate_limit_frac(v, ref, d, stop_frac)
    start = max(d, stop_frac)
    want = [
        0.0,  # a stop from full power
        start,  # a start from standstill
        0.3 + d if 0.3 > stop_frac else 0.3 + start,
        0.1 if 0.1 <= stop_frac else 0.9 - d,
        0.9 if 0.9 <= 0.2 + (d if 0.2 > stop_frac else start) else 0.2 + (d if 0.2 > stop_frac else start),
        0.05,
    ]
    np.testing.assert_allclose(out, want)
