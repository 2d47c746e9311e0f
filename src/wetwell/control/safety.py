"""The safety supervisor: one safety layer around every controller.

:class:`SafetySupervisor` wraps any :class:`~wetwell.control.base.Controller` (PPO, an
optimiser, today's rules) together with a *fallback* controller (today's rule control,
DIGEST §2) and guarantees these things, whatever the inputs:

1. **Hard limits.** Every command it returns is finite and inside the drive limits of the
   station file: power set-points in [0, 1] of rated power, frequencies either 0 (stopped)
   or within ``[min_freq_hz, max_freq_hz]``, fixed-speed pumps either stopped or at rated
   speed, pumps that are not online stopped, and the policy's changes per step limited
   (``max_delta_frac``, ``max_delta_hz``).
2. **Fallback.** The fallback's command is used instead of the policy's whenever a sensor
   is invalid, the level is at or above ``guard_level_m`` (a guard below the alarm level,
   7.2 m in the paper), the policy raises, is slower than ``max_act_s``, returns a
   malformed command, or the forecasts it needs are unavailable. After a fault the policy
   gets control back only after ``recovery_steps`` consecutive clean steps; the level guard
   releases ``guard_release_m`` below the guard (hysteresis, so the two do not chatter) and
   hands back at once — a level is not a fault of the policy, and a recovery step there would
   send the fallback's command into the pumps' flat-out drain (on the demo's days +2.4 %
   energy for the agent without forecasts, no alarm record fewer).
   While the level guard holds, what is sent is every online pump at full speed
   (``guard_action: all_on``, the default — a high-level float switch at the guard, as the
   rules' own interlock is at ``rules.high_level_all_on_m``), not the fallback's command: the
   fallback's state is its own, not the plant's (a rule control that has run in the shadow
   of a policy holding the tank high may have one pump staged in while the policy ran three),
   so handing it a rising tank 0.2 m below the alarm lets the level run into the alarm band.
   ``guard_action: fallback`` sends the fallback's command instead.
3. **Motor limits.** A station whose pumps have ``limits:`` gets them enforced as hard
   constraints on whatever is sent (policy or fallback), by the same
   :class:`~wetwell.control.limits.MotorLimiter` the environments and the KPIs use: a start
   that would break a limit is refused (the pump stays stopped), a stop before ``min_run_s``
   is held (the pump runs on at its minimum). Each change is named in
   :attr:`Decision.limited` (``motor_limit:<pump>:start_refused:<limit>``,
   ``motor_limit:<pump>:stop_held:min_run_s``), which the service logs. The one exception:
   at or below ``levels.bottom_m`` every pump stops, whatever its run time.
   **The outflow limit** (``outflow_max_m3h``, what the downstream plant accepts) is kept the
   same way on whatever is sent, by the one reckoning the rules use
   (:class:`~wetwell.control.outflow.OutflowCap`: the pump curves at the highest level the step
   can reach): a command above it has its variable-speed pumps slowed, and if need be pumps
   stopped (only those their minimum run lets stop), named ``outflow_max:<m³/h>><cap>m3h`` in
   :attr:`Decision.limited` (``limit:outflow_max:…`` in the service's log). At or above
   ``levels.alarm_m`` the cap is lifted: overflow protection beats the plant's limit.
4. **Low-level guard.** When the level, or the level one step ahead at its last step's rate
   of fall, is at or below ``levels.band_low_m + low_guard_above_band_m``, the fallback
   takes over as well (it releases ``guard_release_m`` higher), and whatever is sent
   steps down to the rules' minimum: a running variable-speed pump at most at its minimum
   frequency (a power set-point at the stop threshold, which the drive realises at minimum
   speed), a fixed-speed pump stopped. At or below ``levels.bottom_m`` every pump stops. A
   policy that runs every pump flat out therefore cannot empty the tank.

5. **Clean-out.** On a station with ``cleanout:`` the well flush is a station function, run
   whatever controller is in charge: while the fallback's clean-out is under way (the rules'
   own schedule, :attr:`~wetwell.control.rules.RuleController.cleaning`, due as they reckon it
   from the levels and times observed, done when the level reaches ``cleanout.level_m``,
   :func:`wetwell.alarm.cleaned`), the fallback's pump-down is sent, with the reason
   ``cleanout:<level>m><clean-out level>m``; the policy gets control back ``recovery_steps``
   after it, as for any other reason. The guards, the motor limits and the outflow limit act on
   it as on any fallback command. A primary that runs its own clean-outs says so with a true
   ``does_cleanout`` attribute (the rules do) and is left in charge.

The fallback runs on every step, even while the policy is in charge, so its internal state
(PI integrator, pump staging) stays warm and the switch is bumpless. Each step's
:class:`Decision` records what was proposed, what was sent, and every reason.

What the supervisor does to a policy's power set-points on a step — the rate limit, the
fixed-speed snap, offline pumps stopped, the two level guards — is written once, vectorised over
a batch, in :mod:`wetwell.control.shaping` (with :class:`SafetyLimits`, re-exported here): the
supervisor calls it with one slot, the training environment (``EnvConfig.supervisor``) with
many, so an agent can be trained under what it will run with.

Nothing here knows about OPC UA; the service (``wetwell.service``) feeds it observations
and a list of invalid sensors.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from wetwell.config import Station
from wetwell.control.base import Controller, FloatArray, Observation, PumpCommand
from wetwell.control.limits import MotorLimiter, running_of
from wetwell.control.outflow import LIMIT_NAME as OUTFLOW_LIMIT
from wetwell.control.outflow import OutflowCap
from wetwell.control.shaping import (
    LevelGuards,
    SafetyLimits,
    rate_limit_frac,
    snap_frac,
    step_down_frac,
)
from wetwell.errors import ConfigError

#: Reasons recorded in :attr:`Decision.reasons` (a prefix, then ``:detail``).
REASON_SENSOR = "sensor_invalid"
REASON_GUARD = "level_guard"
REASON_LOW_GUARD = "low_level_guard"
REASON_POLICY_ERROR = "policy_error"
REASON_POLICY_SLOW = "policy_slow"
REASON_POLICY_OUTPUT = "policy_bad_output"
REASON_FORECAST = "forecast_unavailable"
REASON_RECOVERING = "recovering"
REASON_FALLBACK_ERROR = "fallback_error"
REASON_CONNECTION = "connection_lost"
REASON_CLEANOUT = "cleanout"


@dataclass(frozen=True)
class Decision:
    """What the supervisor decided on one step.

    ``proposed`` is the policy's raw command (``None`` when it raised or was not asked);
    ``command`` is what may be written; ``fallback`` is True when ``command`` came from the
    fallback controller; ``reasons`` lists every trigger (empty when the policy ran clean);
    ``limited`` lists the hard limits that changed the command; ``act_s`` is the policy's
    compute time [s].
    """

    step: int
    proposed: PumpCommand | None
    command: PumpCommand
    fallback: bool
    reasons: tuple[str, ...]
    limited: tuple[str, ...] = ()
    act_s: float = 0.0
    fallback_command: PumpCommand | None = field(default=None, repr=False)


class SafetySupervisor:
    """A controller that wraps ``primary`` with hard limits and a ``fallback`` controller.

    It implements the :class:`~wetwell.control.base.Controller` protocol itself
    (``act`` returns the supervised command), so it drops into any closed loop; the service
    calls :meth:`decide` to pass invalid sensors and forecast availability and to get the
    full :class:`Decision`.
    """

    def __init__(self, primary: Controller, fallback: Controller, limits: SafetyLimits | None = None) -> None:
        self.primary = primary
        self.fallback = fallback
        self.limits = limits if limits is not None else SafetyLimits.model_validate({})
        self._station: Station | None = None
        self.last: Decision | None = None

    # ------------------------------------------------------------------ protocol
    def reset(self, station: Station) -> None:
        self.limits.check_against(station)
        self._station = station
        self.primary.reset(station)
        if self.fallback is not self.primary:
            self.fallback.reset(station)
        self._is_vfd = station.is_vfd
        self._min_hz = np.array([p.drive.min_freq_hz for p in station.pumps], dtype=float)
        self._max_hz = np.array([p.drive.max_freq_hz for p in station.pumps], dtype=float)
        self._rated_hz = np.array([p.drive.rated_freq_hz for p in station.pumps], dtype=float)
        self._rated_kw = np.array([p.rated_power_kw for p in station.pumps], dtype=float)
        self._stop_frac = float(getattr(station.control, "power_stop_frac", 0.0))
        self._in_fallback = True  # until the policy has shown recovery_steps clean steps
        self._clean_steps = self.limits.recovery_steps  # a clean start hands over at once
        self._guards = LevelGuards(station, self.limits, 1)
        self._bottom_m = station.levels.bottom_m
        self._last_sent: PumpCommand | None = None
        self._last_fallback: PumpCommand | None = None
        self._motors = MotorLimiter(station, 1) if station.has_motor_limits else None
        self._motors_started = False
        self._cap = OutflowCap.of(station)
        self._names = tuple(p.name for p in station.pumps)
        self._cleanout = station.cleanout
        # a primary that cleans out by itself (the rules; the fallback itself) is left in charge
        self._runs_cleanout = self._cleanout is not None and not (
            self.primary is self.fallback or bool(getattr(self.primary, "does_cleanout", False))
        )
        if self._runs_cleanout and not hasattr(self.fallback, "cleaning"):
            raise ConfigError(
                f"station {station.name!r} has a cleanout: section, but the supervisor's fallback "
                f"{type(self.fallback).__name__} keeps no clean-out schedule (no `cleaning` attribute); "
                "use the rule control (RuleController) as the fallback"
            )
        self.last = None

    def act(self, obs: Observation) -> PumpCommand:
        return self.decide(obs).command

    @property
    def last_safe_command(self) -> PumpCommand | None:
        """The fallback controller's latest command after hard limits (what shutdown leaves)."""
        return self._last_fallback

    # ------------------------------------------------------------------ decision
    def decide(
        self,
        obs: Observation,
        invalid: Sequence[str] = (),
        forecast_ok: bool = True,
    ) -> Decision:
        """Supervise one step.

        ``invalid`` names the sensors the caller found invalid (their values in ``obs`` are
        substitutes, e.g. the last valid reading); ``forecast_ok`` is False when the policy
        needs forecasts that are not available this step.
        """
        station = self._require_station()
        lim = self.limits
        reasons: list[str] = [f"{REASON_SENSOR}:{name}" for name in invalid]
        if not math.isfinite(obs.level_m) and not any(r.endswith(":level_m") for r in reasons):
            reasons.append(f"{REASON_SENSOR}:level_m")
        if not forecast_ok:
            reasons.append(REASON_FORECAST)

        # The level guards with hysteresis (a NaN level keeps them as they were).
        self._guards.update(obs.level_m)
        if self._guard_on:
            reasons.append(f"{REASON_GUARD}:{obs.level_m:.3f}m")
        if self._low_on:
            reasons.append(f"{REASON_LOW_GUARD}:{obs.level_m:.3f}m")

        # The fallback runs every step so its state stays warm.
        fb_limited: list[str] = []
        try:
            fb_raw = self.fallback.act(obs)
            fb_cmd = self._limit(fb_raw, obs, rate_limit=False, notes=fb_limited)
        except Exception as err:  # the rule control itself failed: hold the last safe command
            reasons.append(f"{REASON_FALLBACK_ERROR}:{type(err).__name__}: {err}")
            fb_cmd = self._hold(obs)
        fb_cmd = self._step_down(fb_cmd, obs, fb_limited)
        if self._guard_on and lim.guard_action == "all_on":
            fb_cmd = self._all_on(obs, fb_limited)
        self._last_fallback = fb_cmd
        if self._runs_cleanout and bool(getattr(self.fallback, "cleaning", False)):
            c = self._cleanout
            assert c is not None
            reasons.append(f"{REASON_CLEANOUT}:{obs.level_m:.3f}m>{c.level_m:.2f}m")

        # The policy: every failure is a reason, never an exception.
        proposed: PumpCommand | None = None
        act_s = 0.0
        if self.primary is not self.fallback:
            t0 = time.perf_counter()
            try:
                proposed = self.primary.act(obs)
            except Exception as err:
                reasons.append(f"{REASON_POLICY_ERROR}:{type(err).__name__}: {err}")
            act_s = time.perf_counter() - t0
            if act_s > lim.max_act_s:
                reasons.append(f"{REASON_POLICY_SLOW}:{act_s:.3f}s>{lim.max_act_s}s")
            if proposed is not None:
                problem = self._malformed(proposed, station.n_pumps)
                if problem:
                    reasons.append(f"{REASON_POLICY_OUTPUT}:{problem}")
        else:
            proposed = fb_cmd

        # Hand control to the policy only after recovery_steps clean steps in a row. The level
        # guards are not faults of the policy: they hold while the level is outside their
        # hysteresis and hand back at once (a fault during them still needs its recovery).
        faults = [r for r in reasons if not r.startswith((f"{REASON_GUARD}:", f"{REASON_LOW_GUARD}:"))]
        if faults:
            self._clean_steps = 0
            self._in_fallback = True
        elif not reasons:
            self._clean_steps += 1
            if self._in_fallback and self._clean_steps >= lim.recovery_steps:
                self._in_fallback = False
            elif self._in_fallback:
                reasons.append(f"{REASON_RECOVERING}:{self._clean_steps}/{lim.recovery_steps}")

        limited: list[str] = []
        held = self._guard_on or self._low_on
        use_fallback = self._in_fallback or held or self.primary is self.fallback
        if use_fallback or proposed is None:
            command, limited = fb_cmd, fb_limited
        else:
            command = self._step_down(
                self._limit(proposed, obs, rate_limit=True, notes=limited), obs, limited
            )
        if self._guards.mode == "command":  # the level the command about to be sent would leave
            intake = float(self._guards.intake_ahead_m3h(obs.inflow_m3h)[0])
            values = np.asarray(command.values, dtype=float)
            online = self._online(obs, station.n_pumps)
            ahead = self._guards.command_ahead(
                0, values, command.power_frac is not None, online, obs.level_m, intake
            )
            if ahead is not None:
                reasons.append(f"{REASON_GUARD}:{obs.level_m:.3f}m, {ahead:.3f}m a step ahead")
                if lim.guard_action == "all_on":
                    fb_cmd = self._all_on(obs, fb_limited)
                    self._last_fallback = fb_cmd
                command, limited, use_fallback = fb_cmd, fb_limited, True
        if self._motors is not None:
            limited = list(limited)
            command = self._motor_limits(command, obs, limited)  # the outflow cap within
        elif self._cap is not None:
            limited = list(limited)
            command = self._outflow_cap(command, obs, limited)
        self._last_sent = command
        decision = Decision(
            step=obs.step,
            proposed=proposed,
            command=command,
            fallback=bool(use_fallback and self.primary is not self.fallback),
            reasons=tuple(reasons),
            limited=tuple(limited),
            act_s=act_s,
            fallback_command=fb_cmd,
        )
        self.last = decision
        return decision

    @property
    def _guard_on(self) -> bool:
        return bool(self._guards.high[0])

    @property
    def _low_on(self) -> bool:
        return bool(self._guards.low[0])

    # ------------------------------------------------------------------ limits
    def _require_station(self) -> Station:
        if self._station is None:
            raise RuntimeError("SafetySupervisor.reset(station) must be called before decide()")
        return self._station

    @staticmethod
    def _malformed(cmd: object, n_pumps: int) -> str:
        """'' when ``cmd`` is a usable PumpCommand, else what is wrong with it."""
        if not isinstance(cmd, PumpCommand):
            return f"not a PumpCommand but {type(cmd).__name__}"
        values = np.asarray(cmd.values, dtype=float)
        if values.shape != (n_pumps,):
            return f"shape {values.shape}, expected ({n_pumps},)"
        if not np.isfinite(values).all():
            return f"non-finite values {values.tolist()}"
        return ""

    def _online(self, obs: Observation, n: int) -> np.ndarray:
        online = np.asarray(obs.online, dtype=bool).reshape(-1)
        if online.shape != (n,):
            return np.zeros(n, dtype=bool)
        return online

    def _limit(
        self, cmd: PumpCommand, obs: Observation, *, rate_limit: bool, notes: list[str]
    ) -> PumpCommand:
        """``cmd`` inside the hard limits; a malformed command becomes the held one."""
        station = self._require_station()
        n = station.n_pumps
        if self._malformed(cmd, n):
            notes.append("malformed→hold")
            return self._hold(obs)
        online = self._online(obs, n)
        values = np.asarray(cmd.values, dtype=float).copy()
        if cmd.power_frac is not None:
            out = self._limit_frac(values, online, obs, rate_limit, notes)
            return PumpCommand(power_frac=out)
        out = self._limit_hz(values, online, obs, rate_limit, notes)
        return PumpCommand(freq_hz=out)

    def _reference(self, kind: str, obs: Observation) -> FloatArray:
        """Previous set-points of ``kind``: the last command sent, else the measurement."""
        last = self._last_sent
        n = len(self._rated_kw)
        if last is not None and (last.power_frac is not None) == (kind == "power_frac"):
            return np.asarray(last.values, dtype=float)
        if kind == "power_frac":
            ref = np.asarray(obs.power_kw, dtype=float).reshape(-1)
            ref = ref / self._rated_kw if ref.shape == (n,) else np.zeros(n)
        else:
            ref = np.asarray(obs.freq_hz, dtype=float).reshape(-1)
            ref = ref if ref.shape == (n,) else np.zeros(n)
        return np.where(np.isfinite(ref), ref, 0.0)

    def _limit_frac(
        self, v: FloatArray, online: np.ndarray, obs: Observation, rate_limit: bool, notes: list[str]
    ) -> FloatArray:
        if (v < 0).any() or (v > 1).any():
            notes.append("power_frac clipped to [0, 1]")
        v = np.clip(v, 0.0, 1.0)
        if rate_limit:
            d = self.limits.max_delta_frac
            stepped = rate_limit_frac(v, self._reference("power_frac", obs), d, self._stop_frac)
            if not np.allclose(stepped, v):
                notes.append(f"power_frac rate-limited to ±{d}/step")
            v = stepped
        if (snap_frac(v, np.ones_like(online), self._is_vfd)[~online] > 0).any():
            notes.append("offline pumps stopped")
        return snap_frac(v, online, self._is_vfd)

    def _limit_hz(
        self, v: FloatArray, online: np.ndarray, obs: Observation, rate_limit: bool, notes: list[str]
    ) -> FloatArray:
        run = v > 0
        clipped = np.where(run, np.clip(v, self._min_hz, self._max_hz), 0.0)
        if not np.allclose(clipped, np.where(run, v, 0.0)) or (v < 0).any():
            notes.append("freq_hz clipped to drive limits")
        v = clipped
        if rate_limit:
            ref = self._reference("freq_hz", obs)
            d = self.limits.max_delta_hz
            start = run & (ref <= 0)
            hi = np.where(start, self._min_hz + d, ref + d)
            lo = np.where(start, self._min_hz, ref - d)
            stepped = np.where(run, np.clip(v, lo, hi), 0.0)
            stepped = np.where(run, np.clip(stepped, self._min_hz, self._max_hz), 0.0)
            if not np.allclose(stepped, v):
                notes.append(f"freq_hz rate-limited to ±{d} Hz/step")
            v = stepped
        v = np.where(~self._is_vfd & (v > 0), self._rated_hz, v)
        if (v[~online] > 0).any():
            notes.append("offline pumps stopped")
        return np.where(online, v, 0.0)

    def _step_down(self, cmd: PumpCommand, obs: Observation, notes: list[str]) -> PumpCommand:
        """The low-level guard's cap: the rules' minimum while it is on, every pump stopped at the bottom."""
        if not math.isfinite(obs.level_m):
            return cmd
        if obs.level_m <= self._bottom_m:
            if (cmd.values > 0).any():
                notes.append("stopped at the bottom level")
            zeros = np.zeros_like(cmd.values, dtype=float)
            return PumpCommand(power_frac=zeros) if cmd.power_frac is not None else PumpCommand(freq_hz=zeros)
        if not self._low_on:
            return cmd
        v = np.asarray(cmd.values, dtype=float)
        if cmd.power_frac is not None:
            out = step_down_frac(v, obs.level_m, True, self._is_vfd, self._stop_frac, self._bottom_m)
        else:
            out = np.where(self._is_vfd, np.where(v > 0, np.minimum(v, self._min_hz), 0.0), 0.0)
        if not np.allclose(out, v):
            notes.append("stepped down to minimum speed (low level)")
        return PumpCommand(power_frac=out) if cmd.power_frac is not None else PumpCommand(freq_hz=out)

    def _motor_limits(self, cmd: PumpCommand, obs: Observation, notes: list[str]) -> PumpCommand:
        """``cmd`` with starts that break a motor limit refused and early stops held; records the step."""
        motors = self._motors
        assert motors is not None
        is_power = cmd.power_frac is not None
        if not self._motors_started:  # what runs now is the history's start; nothing before it counts
            motors.reset(running=np.asarray(obs.power_kw, dtype=float).reshape(1, -1) > 0)
            self._motors_started = True
        online = self._online(obs, len(self._rated_kw))
        want = running_of(cmd.values, is_power, self._is_vfd, self._stop_frac)
        at_bottom = math.isfinite(obs.level_m) and obs.level_m <= self._bottom_m
        run, changes = motors.enforce(want[None, :], online[None, :])
        v = np.asarray(cmd.values, dtype=float).copy()
        for _, i, why in changes:
            if at_bottom and why.startswith("stop_held"):
                run[0, i] = False  # dry running beats the motor's minimum run
                continue
            notes.append(f"motor_limit:{self._names[i]}:{why}")
            if why.startswith("start_refused"):
                v[i] = 0.0
            elif is_power:
                v[i] = max(self._stop_frac, 1e-3) if self._is_vfd[i] else 1.0
            else:
                v[i] = self._min_hz[i] if self._is_vfd[i] else self._rated_hz[i]
        out = PumpCommand(power_frac=v) if is_power else PumpCommand(freq_hz=v)
        if self._cap is not None and not at_bottom:
            # the cap may stop only what the motor limits let stop (a held stop stays held)
            may_stop = ~motors.running[0] | motors.allowed()[1][0]
            out = self._outflow_cap(out, obs, notes, may_stop)
            run = running_of(out.values, is_power, self._is_vfd, self._stop_frac)[None, :] & online[None, :]
        motors.commit(run)
        return out

    def _outflow_cap(
        self, cmd: PumpCommand, obs: Observation, notes: list[str], may_stop: np.ndarray | None = None
    ) -> PumpCommand:
        """``cmd`` within ``outflow_max_m3h`` (:class:`~wetwell.control.outflow.OutflowCap`), the cut named."""
        cap = self._cap
        assert cap is not None
        if not cap.applies(obs.level_m) or not math.isfinite(obs.inflow_m3h):
            return cmd
        is_power = cmd.power_frac is not None
        online = self._online(obs, len(self._rated_kw))
        level_m = cap.reckon_level_m(obs.level_m, obs.inflow_m3h)
        speed = cap.speeds(cmd.values, is_power, online, level_m)
        new, _, cut = cap.cut(speed, obs.level_m, obs.inflow_m3h, may_stop)
        if not cut:
            return cmd
        notes.append(f"{OUTFLOW_LIMIT}:{cap.outflow_m3h(speed, level_m):.0f}>{cap.cap_m3h:.0f}m3h")
        if is_power:
            return PumpCommand(power_frac=cap.power_frac(new, level_m))
        freq = np.where(new > 0, np.where(self._is_vfd, new * self._rated_hz, self._rated_hz), 0.0)
        return PumpCommand(freq_hz=freq)

    def _all_on(self, obs: Observation, notes: list[str]) -> PumpCommand:
        """Every online pump at full speed (a VFD at its maximum, a fixed-speed pump at rated)."""
        full = np.where(self._is_vfd, self._max_hz, self._rated_hz)
        notes.append(f"{REASON_GUARD}:all_on")
        return self._limit(PumpCommand(freq_hz=full), obs, rate_limit=False, notes=[])

    def _hold(self, obs: Observation) -> PumpCommand:
        """The last command sent, re-limited; all stopped when there is none."""
        n = len(self._rated_kw)
        last = self._last_fallback or self._last_sent
        if last is None or self._malformed(last, n):
            return PumpCommand(freq_hz=np.zeros(n))
        return self._limit(last, obs, rate_limit=False, notes=[])
