"""The control service: read → validate → forecast → act → supervise → write → log, every step.

:class:`ControlService` runs one control step every ``station.step_s / speedup`` wall
seconds (DIGEST §8) until stopped or for ``steps`` steps:

1. read every mapped tag in one request (:class:`~wetwell.service.opcua_client.ScadaClient`);
2. validate them (:class:`~wetwell.service.validate.ReadingValidator`), holding the last valid
   value of an invalid signal;
3. build the :class:`~wetwell.control.base.Observation`, with live intake forecasts from the
   rolling window when a forecaster is given (the window is filled at start from the
   service's own log or a history export, :mod:`wetwell.service.history`);
4. act with the policy through the :class:`~wetwell.control.safety.SafetySupervisor`;
5. write the supervised set-points (not in shadow mode);
6. commit the step to the :class:`~wetwell.service.log.TransitionLog`.

A step that cannot read (connection lost, server restarting) is still logged, as a fallback
with reason ``connection_lost``; the service reconnects with exponential backoff. A watchdog
cancels any step that hangs longer than ``watchdog_s`` and forces a reconnect. On stop
(SIGINT/SIGTERM, or after ``steps``) it writes the rule control's last safe set-points, so
the pumps are left under today's rules, and closes the log.

The service keeps a *station clock*: step ``k`` of a run is at ``clock_start + k · step_s``.
It is the issue time of the forecasts (their calendar features) and is logged as
``state_json.station_time``. ``clock_start`` is, in this order: given; the log's last
station time plus the wall time since, scaled by the speed-up (a restart); the end of the
history export under a speed-up (a virtual station replaying the days after it); now.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import signal
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from wetwell.config import Station
from wetwell.control.base import Observation, PumpCommand
from wetwell.control.safety import REASON_CONNECTION, Decision, SafetySupervisor
from wetwell.errors import ConfigError
from wetwell.reward import Reward, started_pumps
from wetwell.service.forecasting import RollingForecast
from wetwell.service.log import StepRecord, TransitionLog, reward_terms
from wetwell.service.opcua_client import Backoff, ScadaClient, ScadaUnavailable, StationUnreachable
from wetwell.service.tags import TagMap
from wetwell.service.validate import RawReading, Reading, ReadingValidator


@dataclass(frozen=True)
class ServiceConfig:
    endpoint: str
    policy: str
    shadow: bool = False
    steps: int | None = None
    speedup: float = 1.0
    watchdog_s: float = 10.0
    backoff_initial_s: float = 0.2
    backoff_max_s: float = 10.0
    clock_start: pd.Timestamp | None = None
    connect_timeout_s: float | None = None  # give up the first connection after this [wall s]


def _command_dict(cmd: PumpCommand | None) -> dict[str, Any] | None:
    if cmd is None:
        return None
    kind = "power_frac" if cmd.power_frac is not None else "freq_hz"
    return {"kind": kind, "values": np.asarray(cmd.values, dtype=float).tolist()}


class ControlService:
    """One station, one policy, one log."""

    def __init__(
        self,
        station: Station,
        tagmap: TagMap,
        client: ScadaClient,
        supervisor: SafetySupervisor,
        log: TransitionLog,
        config: ServiceConfig,
        forecast: RollingForecast | None = None,
        needs_forecasts: bool = False,
        reward: Reward | None = None,
    ) -> None:
        tagmap.check_against(station)
        if needs_forecasts and forecast is None:
            raise ConfigError(
                f"--policy {config.policy} uses intake forecasts; give --forecaster MODEL_DIR "
                f"(the folder `wetwell forecast fit` wrote)"
            )
        self.station = station
        self.tagmap = tagmap
        self.client = client
        self.supervisor = supervisor
        self.log = log
        self.config = config
        self.forecast = forecast
        self.needs_forecasts = needs_forecasts
        # the reward the running policy was trained with (logged beside each state); the paper's
        # for the rules and for controllers that carry none
        self.reward = reward if reward is not None else Reward.for_station(station)
        self._last_power: np.ndarray | None = None  # per pump on the previous valid step [kW]
        # the station's energy prices (its tariff), as published at each step: in the observation
        self._prices = None
        if station.tariff is not None:
            from wetwell.tariff import PriceBook

            self._prices = PriceBook.of(station.tariff)
        self.validator = ReadingValidator(tagmap, config.speedup, station)
        self.backoff = Backoff(config.backoff_initial_s, config.backoff_max_s)
        self._retry_at = 0.0
        self._stop = asyncio.Event()
        self._clock0_sim = _utc(config.clock_start) if config.clock_start is not None else None
        self._first_step = log.next_step
        self.history_note = "no forecaster: no intake history needed"
        self.steps_done = 0
        self.last_decision: Decision | None = None

    # ------------------------------------------------------------------ history and clock
    def prepare(self, history: Path | None = None, now_s: float | None = None) -> str:
        """Set the station clock and fill the forecast window (before connecting); returns the note.

        Sources: this service's own log (a restart), then ``history`` (an export). Raises
        DataError for an unreadable export.
        """
        from wetwell.service.history import (
            History,
            fill_window,
            log_resume_time,
            read_history_file,
            read_log_history,
        )

        now = time.time() if now_s is None else now_s
        st = self.station
        exported = read_history_file(history, st) if history is not None else None
        if self._clock0_sim is None:
            resumed = log_resume_time(self.log.path, st, self.config.speedup, now)
            if resumed is not None:
                self._clock0_sim = resumed
            elif exported is not None and self.config.speedup != 1.0:
                self._clock0_sim = exported.end + pd.Timedelta(seconds=st.step_s)
            else:
                self._clock0_sim = pd.Timestamp(now, unit="s", tz="UTC").floor(f"{int(st.step_s)}s")
        if self.forecast is None:
            return self.history_note
        need = self.forecast.history_steps
        sources: list[History] = []
        logged = read_log_history(self.log.path, st, need)
        if logged is not None:
            sources.append(logged)
        if exported is not None:
            sources.append(exported)
        values, note = fill_window(sources, self.station_time(self.log.next_step), st, need)
        if values.size:
            self.forecast.prefill(values)
        self.history_note = note
        return note

    def station_time(self, step: int) -> pd.Timestamp:
        """Station time of ``step`` of this run [UTC] (see the module docstring)."""
        if self._clock0_sim is None:
            self._clock0_sim = pd.Timestamp.now(tz="UTC").floor(f"{int(self.station.step_s)}s")
        return self._clock0_sim + pd.Timedelta(seconds=(step - self._first_step) * self.station.step_s)

    # ------------------------------------------------------------------ lifecycle
    def request_stop(self) -> None:
        self._stop.set()

    async def run(self) -> int:
        """Run until stopped or ``config.steps`` steps; returns the number of steps run."""
        cfg = self.config
        self.supervisor.reset(self.station)
        if self._clock0_sim is None:
            self.prepare()
        self.log.start_run(
            policy=cfg.policy,
            shadow=cfg.shadow,
            endpoint=cfg.endpoint,
            config={
                "station": self.station.name,
                "n_pumps": self.station.n_pumps,
                "step_s": self.station.step_s,
                "speedup": cfg.speedup,
                "safety": self.supervisor.limits.model_dump(),
                "forecaster": None if self.forecast is None else type(self.forecast.forecaster).__name__,
                "forecast_rows": None
                if self.forecast is None or self.forecast.selection is None
                else self.forecast.selection.note,
                "history": self.history_note,
                "clock_start": str(self.station_time(self.log.next_step)),
                "reward": self.reward.to_dict(),
            },
        )
        loop = asyncio.get_running_loop()
        period_s = self.station.step_s / cfg.speedup
        try:
            self.log.event("history", self.history_note)
            await self._connect_first()
            next_t = loop.time()
            while not self._stop.is_set() and (cfg.steps is None or self.steps_done < cfg.steps):
                step = self.log.next_step
                try:
                    await asyncio.wait_for(self._step(step), timeout=cfg.watchdog_s)
                except TimeoutError:
                    self.log.event("watchdog", f"step hung > {cfg.watchdog_s} s; reconnecting", step)
                    await self.client.close()
                    if self.log.next_step == step:
                        self._log_unread(step, time.time(), f"watchdog:{cfg.watchdog_s}s", 0.0)
                self.steps_done += 1
                next_t += period_s
                if loop.time() - next_t > 10 * period_s:  # far behind (e.g. long reconnect): re-anchor
                    next_t = loop.time()
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(self._stop.wait(), timeout=max(0.0, next_t - loop.time()))
        finally:
            await self._shutdown()
        return self.steps_done

    async def _connect_first(self) -> None:
        """The first connection: configuration errors stop the service; outages are retried
        until ``connect_timeout_s``.

        A client connected beforehand (a caller that starts a virtual station's clock only once
        the service is connected) is used as it is.
        """
        if self.client.connected:
            self.log.event("connected", self.config.endpoint)
            return
        limit_s = self.config.connect_timeout_s
        deadline = None if limit_s is None else asyncio.get_running_loop().time() + limit_s
        attempts = 0
        while not self._stop.is_set():
            try:
                attempts += 1
                left_s = None if deadline is None else max(deadline - asyncio.get_running_loop().time(), 0.1)
                await asyncio.wait_for(self.client.connect(check_nodes=True), timeout=left_s)
            except (ScadaUnavailable, TimeoutError) as err:
                delay = self.backoff.failed()
                if deadline is not None:
                    left_s = deadline - asyncio.get_running_loop().time()
                    if left_s <= 0:
                        self.log.event("connect_failed", f"attempt {attempts}: {err}; giving up")
                        raise StationUnreachable(
                            f"{self.config.endpoint}: no connection after {attempts} attempts in "
                            f"{limit_s:g} s (--connect-timeout-s); last error: {err}"
                        ) from None
                    delay = min(delay, left_s)
                self.log.event("connect_failed", f"attempt {attempts}: {err}; retry in {delay:.1f} s")
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(self._stop.wait(), timeout=delay)
                continue
            self.backoff.succeeded()
            self.log.event("connected", self.config.endpoint)
            return

    async def _reconnect(self, step: int) -> bool:
        loop = asyncio.get_running_loop()
        if loop.time() < self._retry_at:
            return False
        try:
            await self.client.connect(check_nodes=True)
        except (ScadaUnavailable, ConfigError) as err:
            delay = self.backoff.failed()
            self._retry_at = loop.time() + delay
            self.log.event("reconnect_failed", f"{err}; retry in {delay:.1f} s", step)
            return False
        self.backoff.succeeded()
        self.log.event("reconnected", self.config.endpoint, step)
        return True

    async def _lost(self, step: int, err: Exception) -> None:
        await self.client.close()
        delay = self.backoff.failed()
        self._retry_at = asyncio.get_running_loop().time() + delay
        self.log.event("connection_lost", f"{err}; retry in {delay:.1f} s", step)

    async def _shutdown(self) -> None:
        """Leave the pumps on the rule control's last safe set-points, then close."""
        safe = self.supervisor.last_safe_command
        logged, wrote = self.log.written_count()
        if self.config.shadow:
            detail = "shadow mode: nothing written"
        elif safe is None:
            detail = "no set-point decided, nothing written on stop"
        else:
            if not self.client.connected:
                with contextlib.suppress(Exception):
                    await asyncio.wait_for(
                        self.client.connect(check_nodes=False), timeout=self.config.watchdog_s
                    )
            try:
                await asyncio.wait_for(self.client.write(safe), timeout=self.config.watchdog_s)
                detail = f"rule control's last safe set-points written: {_command_dict(safe)}"
            except Exception as err:
                detail = f"could not write the last safe set-points ({err!r}); the station's local control takes over"
        self.log.event("stop", f"{logged} steps logged, set-points written in {wrote} of them; {detail}")
        await self.client.close()
        self.log.close()

    # ------------------------------------------------------------------ one step
    async def _step(self, step: int) -> None:
        t0 = time.perf_counter()
        now_s = time.time()
        if not self.client.connected and not await self._reconnect(step):
            self._log_unread(step, now_s, REASON_CONNECTION, t0)
            return
        try:
            raw = await self.client.read()
        except ScadaUnavailable as err:
            await self._lost(step, err)
            self._log_unread(step, now_s, REASON_CONNECTION, t0)
            return
        readings = self.validator.validate(raw, now_s)
        obs, invalid = self._observation(step, readings, now_s)
        forecast_ok = not self.needs_forecasts or obs.forecast_m3h is not None
        decision = self.supervisor.decide(obs, invalid, forecast_ok)
        self.last_decision = decision
        reasons = list(decision.reasons)
        if not forecast_ok and self.forecast is not None:
            reasons = [f"{r}:{self.forecast.reason}" if r == "forecast_unavailable" else r for r in reasons]
        written: dict[str, Any] | None = None
        if not self.config.shadow:
            try:
                await self.client.write(decision.command)
                written = _command_dict(decision.command)
            except ScadaUnavailable as err:
                reasons.append(f"write_failed:{err}")
                await self._lost(step, err)
        self._log_step(step, now_s, raw, readings, obs, decision, reasons, written, t0)

    def _observation(self, step: int, r: dict[str, Reading], now_s: float) -> tuple[Observation, list[str]]:
        n = self.station.n_pumps
        invalid = [name for name, rd in r.items() if not rd.valid and self.tagmap.reads[name].critical]

        def val(name: str) -> float:
            return r[name].value if name in r else math.nan

        online = np.zeros(n, dtype=bool)
        power = np.zeros(n)
        freq = np.zeros(n)
        for i in range(n):
            p_kw, f_hz, on = self.station.pump_columns(i)
            alarm = f"pump{i + 1}_alarm"
            on_v = val(on)
            alarm_v = val(alarm) if alarm in r else 0.0
            online[i] = bool(on_v >= 0.5) and not (math.isfinite(alarm_v) and alarm_v >= 0.5)
            power[i], freq[i] = val(p_kw), val(f_hz)
        inflow = val("inflow_m3h")
        forecast = None
        if self.forecast is not None:
            self.forecast.push(inflow)
            forecast = self.forecast.forecast(self.station_time(step))
        now = self.station_time(step)
        prices = None
        if self._prices is not None:
            from wetwell.control.mpc import price_steps_wanted
            from wetwell.tariff import prices_ahead

            ahead = 0  # the forecast's horizon: the steps a policy sees ahead
            if self.forecast is not None:
                sel = self.forecast.selection
                ahead = (
                    len(sel.leads) if sel is not None else len(getattr(self.forecast.forecaster, "leads", ()))
                )
            # and a clean-out window's steps beyond it, so MPC sees every start it may choose
            # (a policy reads the first prices it needs)
            ahead = price_steps_wanted(self.station, ahead)
            prices = prices_ahead(self._prices, now, self.station.step_s, ahead)[0]
        obs = Observation(
            step=step,
            level_m=val("level_m"),
            inflow_m3h=inflow,
            online=online,
            power_kw=power,
            freq_hz=freq,
            forecast_m3h=forecast,
            time_utc=now,
            price_per_kwh=prices,
        )
        return obs, invalid

    def _log_step(
        self,
        step: int,
        now_s: float,
        raw: dict[str, RawReading],
        readings: dict[str, Reading],
        obs: Observation,
        decision: Decision,
        reasons: list[str],
        written: dict[str, Any] | None,
        t0: float,
    ) -> None:
        level_ok = readings["level_m"].valid
        power_ok = all(readings[self.station.pump_columns(i)[0]].valid for i in range(self.station.n_pumps))
        power_now = np.asarray(obs.power_kw, dtype=float)
        started = (
            0 if self._last_power is None or not power_ok else int(started_pumps(power_now, self._last_power))
        )
        if power_ok:
            self._last_power = power_now
        price = None if obs.price_per_kwh is None else float(np.asarray(obs.price_per_kwh)[0])
        r_level, r_power, reward = reward_terms(
            obs.level_m if level_ok else math.nan, obs.power_kw, self.station, self.reward, started, price
        )
        if not power_ok:
            r_power = reward = math.nan
        raw_out = {
            name: {
                "value": rr.value if isinstance(rr.value, int | float | bool) else None,
                "source_time_s": rr.source_time_s,
                "good": rr.good,
                **({"invalid": readings[name].reason} if not readings[name].valid else {}),
            }
            for name, rr in raw.items()
        }
        state = {
            "level_m": obs.level_m,
            "inflow_m3h": obs.inflow_m3h,
            "online": obs.online.astype(int).tolist(),
            "power_kw": obs.power_kw,
            "freq_hz": obs.freq_hz,
            "forecast_m3h": obs.forecast_m3h,
            "station_time": self.station_time(step).isoformat(),
            **({"price_per_kwh": obs.price_per_kwh} if obs.price_per_kwh is not None else {}),
        }
        self.log.append(
            StepRecord(
                step=step,
                time_s=now_s,
                level_m=obs.level_m,
                inflow_m3h=obs.inflow_m3h,
                total_power_kw=float(np.sum(obs.power_kw)),
                raw=raw_out,
                state=state,
                proposed=_command_dict(decision.proposed),
                written=written,
                fallback=decision.fallback,
                reason="; ".join(reasons + [f"limit:{x}" for x in decision.limited]),
                r_level=r_level,
                r_power=r_power,
                reward=reward,
                act_ms=decision.act_s * 1e3,
                cycle_ms=(time.perf_counter() - t0) * 1e3,
            )
        )

    def _log_unread(self, step: int, now_s: float, reason: str, t0: float) -> None:
        if self.forecast is not None:  # keep the window on the grid: this step has no intake
            self.forecast.push(math.nan)
        self.log.append(
            StepRecord(
                step=step,
                time_s=now_s,
                level_m=None,
                inflow_m3h=None,
                total_power_kw=None,
                raw={},
                state={"station_time": self.station_time(step).isoformat()},
                proposed=None,
                written=None,
                fallback=True,
                reason=reason,
                r_level=None,
                r_power=None,
                reward=None,
                act_ms=None,
                cycle_ms=(time.perf_counter() - t0) * 1e3 if t0 else None,
            )
        )


def _utc(t: pd.Timestamp | str) -> pd.Timestamp:
    ts = pd.Timestamp(t)
    return ts.tz_localize("UTC") if ts.tzinfo is None else ts.tz_convert("UTC")


def install_signal_handlers(service: ControlService) -> None:
    """SIGINT/SIGTERM stop the service cleanly after the current step."""
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        with contextlib.suppress(NotImplementedError, RuntimeError):
            loop.add_signal_handler(sig, service.request_stop)
