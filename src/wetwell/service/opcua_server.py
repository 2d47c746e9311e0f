"""The virtual station behind an OPC UA server (``wetwell plant serve``).

:class:`PlantServer` advances any :class:`~wetwell.plant.Plant` one control step every
``station.step_s / speedup`` wall seconds under the set-points last written by a client, and
publishes the result. Address space (namespace ``urn:wetwell:station``, string node ids;
``stations/default.tags.yaml`` maps it)::

    Objects/Station                         ns=2;s=Station
      Level [m], Inflow [m³/h], Outflow [m³/h], Step [-], SimTime, LocalControl (bool)
      Alarms/HighLevel, Alarms/Overflow     level ≥ levels.alarm_m / ≥ levels.overflow_m
      Pump<N>/Power [kW], Frequency [Hz], Online, Alarm          (N = 1…n, station order)
      Pump<N>/PowerSetpoint [-], FrequencySetpoint [Hz]          writable

Like a station PLC, it keeps the pumps under a local controller (today's rules) until a
client writes set-points, and returns to it when no set-point has been written for
``local_timeout_steps`` control steps (a crashed or disconnected service). The plant keeps
running while the OPC UA endpoint restarts (:meth:`restart_endpoint`), like pumps during a
SCADA server reboot. :meth:`inject` corrupts what a published signal shows (NaN, stuck,
stale, bad status, a fixed value) to test the service's fault handling.

Like a PLC's input checks, the server refuses a set-point it could not apply: a value that is
not a finite number in the set-point's range (power ``[0, 1]``, frequency ``[0, max_freq_hz]``
of the pump's drive) gets ``BadOutOfRange``, anything but one Double or Float (an array, a
string, a Boolean) ``BadTypeMismatch``; the last good set-point stays in force, and each
refusal is logged and kept in :attr:`PlantServer.rejected`.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
from dataclasses import dataclass
from datetime import UTC, datetime
from typing import Any, Literal

import numpy as np
import pandas as pd
from asyncua import Server, ua
from asyncua.common.callback import CallbackType
from asyncua.common.node import Node

from wetwell.config import Station
from wetwell.control.base import Controller, Observation, PumpCommand
from wetwell.plant import Plant, PlantStep
from wetwell.service.security import (
    SERVER_URI,
    PasswordUserManager,
    ServerSecurity,
    client_validator,
    ensure_certificate,
)
from wetwell.station.intake import generate_intake

NAMESPACE_URI = "urn:wetwell:station"
_log = logging.getLogger(__name__)

FaultKind = Literal["nan", "stuck", "stale", "bad"]


@dataclass(frozen=True)
class Fault:
    """What a corrupted signal shows: ``kind``, or a fixed ``value`` when kind is None."""

    kind: FaultKind | None = None
    value: float | None = None


class _GuardedWrites:
    """asyncua's attribute service with a check in front of every write.

    ``check`` returns None to pass a node's write on, or the status that refuses it; the
    refused ones never reach the address space, the others are written as usual.
    """

    def __init__(self, inner: Any, check: Any) -> None:
        self._inner = inner
        self._check = check

    def __getattr__(self, name: str) -> Any:
        return getattr(self._inner, name)

    async def write(self, params: ua.WriteParameters, user: Any = None) -> list[ua.StatusCode]:
        verdicts = [self._check(wv) for wv in params.NodesToWrite]
        passed = [wv for wv, v in zip(params.NodesToWrite, verdicts, strict=True) if v is None]
        done: list[ua.StatusCode] = []
        if passed:
            sub = ua.WriteParameters(NodesToWrite=passed)
            done = await (self._inner.write(sub) if user is None else self._inner.write(sub, user=user))
        it = iter(done)
        return [next(it) if v is None else v for v in verdicts]


def node_id(path: str) -> str:
    """The node id string of ``Station.<path>`` in namespace 2."""
    return f"ns=2;s=Station.{path}" if path else "ns=2;s=Station"


class PlantServer:
    """A plant, a clock, and an OPC UA address space over them."""

    def __init__(
        self,
        station: Station,
        plant: Plant,
        endpoint: str,
        security: ServerSecurity,
        *,
        speedup: float = 1.0,
        rng: np.random.Generator,
        local_controller: Controller | None = None,
        local_timeout_steps: int = 3,
        start_time: pd.Timestamp | None = None,
        initial_level_m: float | None = None,
        inflow_m3h: np.ndarray | None = None,
    ) -> None:
        if speedup <= 0:
            raise ValueError(f"speedup must be positive, got {speedup}")
        security.check(endpoint)
        self.station = station
        self.plant = plant
        self.endpoint = endpoint
        self.security = security
        self.speedup = float(speedup)
        self.rng = rng
        self.local = local_controller
        self.local_timeout_steps = local_timeout_steps
        self.start_time = pd.Timestamp(start_time if start_time is not None else "2014-01-06T00:00:00Z")
        self._fixed_inflow = None if inflow_m3h is None else np.asarray(inflow_m3h, dtype=float)
        self._intake = np.empty(0)
        n = station.n_pumps
        self.online = np.ones(n, dtype=bool)
        self.pump_alarm = np.zeros(n, dtype=bool)
        self.step_count = 0
        self.faults: dict[str, Fault] = {}
        self.setpoint_frac = np.zeros(n)
        self.setpoint_hz = np.zeros(n)
        self._written_kind: str | None = None
        self._last_write_step: int | None = None
        self.local_control = True
        self.writes: list[tuple[int, str, float]] = []  # (step, node id, value) of every client write
        self.rejected: list[tuple[int, str, str, str]] = []  # (step, node id, value repr, status name)
        self.user_manager: PasswordUserManager | None = None
        level0 = initial_level_m
        if level0 is None:
            level0 = station.virtual.initial_level_m or station.levels.setpoint_m
        self.last: PlantStep = plant.reset(float(level0), self.online.copy())
        self.last_inflow_m3h = float(self._inflow(0))
        if self.local is not None:
            self.local.reset(station)
        self._server: Server | None = None
        self._nodes: dict[str, Node] = {}
        self._setpoint_nodes: dict[str, tuple[str, int]] = {}
        self._published: dict[str, ua.DataValue] = {}
        self._task: asyncio.Task[None] | None = None

    # ------------------------------------------------------------------ lifecycle
    async def start(self) -> None:
        """Open the endpoint and start the plant clock."""
        await self.start_endpoint()
        self._task = asyncio.create_task(self._run())

    async def stop(self) -> None:
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task
            self._task = None
        await self.stop_endpoint()

    async def restart_endpoint(self, down_s: float = 0.0) -> None:
        """Stop the OPC UA server, wait ``down_s`` wall seconds, start a fresh one (plant keeps running)."""
        await self.stop_endpoint()
        await asyncio.sleep(down_s)
        await self.start_endpoint()

    async def __aenter__(self) -> PlantServer:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.stop()

    async def start_endpoint(self) -> None:
        sec = self.security
        if self.user_manager is None:  # one manager across endpoint restarts: back-offs persist
            self.user_manager = PasswordUserManager(sec.users, sec.allow_anonymous)
        server = Server(user_manager=self.user_manager)
        await server.init()
        server.set_endpoint(self.endpoint)
        server.set_server_name(f"wetwell virtual station {self.station.name}")
        await server.set_application_uri(SERVER_URI)
        pair = await ensure_certificate(sec.pki_dir, "server", SERVER_URI, server=True)
        await server.load_certificate(str(pair.cert_der))
        await server.load_private_key(str(pair.key_pem), pair.passphrase)
        policies = [ua.SecurityPolicyType.Basic256Sha256_SignAndEncrypt]
        tokens: list[type] = [ua.UserNameIdentityToken]
        if sec.allow_anonymous:
            policies.insert(0, ua.SecurityPolicyType.NoSecurity)
            tokens.insert(0, ua.AnonymousIdentityToken)
        server.set_security_policy(policies)
        server.set_identity_tokens(tokens)
        if sec.trusted_clients is not None:
            server.set_certificate_validator(await client_validator(sec.trusted_clients))
        idx = await server.register_namespace(NAMESPACE_URI)
        if idx != 2:  # the tag map's node ids assume ns=2
            raise RuntimeError(f"namespace {NAMESPACE_URI} got index {idx}, expected 2")
        await self._build(server)
        server.subscribe_server_callback(CallbackType.PostWrite, self._on_write)
        guarded: Any = _GuardedWrites(server.iserver.attribute_service, self._check_setpoint)
        server.iserver.attribute_service = guarded
        await server.start()
        self._server = server
        await self._publish()

    async def stop_endpoint(self) -> None:
        if self._server is not None:
            server, self._server = self._server, None
            await server.stop()

    # ------------------------------------------------------------------ address space
    async def _build(self, server: Server) -> None:
        objects = server.nodes.objects
        root = await objects.add_object(ua.NodeId.from_string(node_id("")), "2:Station")
        alarms = await root.add_object(ua.NodeId.from_string(node_id("Alarms")), "2:Alarms")
        self._nodes = {}

        async def var(parent: Node, path: str, name: str, value: Any, vtype: ua.VariantType) -> Node:
            node = await parent.add_variable(
                ua.NodeId.from_string(node_id(path)), f"2:{name}", ua.Variant(value, vtype)
            )
            self._nodes[path] = node
            return node

        d, b = ua.VariantType.Double, ua.VariantType.Boolean
        await var(root, "Level", "Level", 0.0, d)
        await var(root, "Inflow", "Inflow", 0.0, d)
        await var(root, "Outflow", "Outflow", 0.0, d)
        await var(root, "Step", "Step", 0, ua.VariantType.Int64)
        await var(root, "SimTime", "SimTime", self._sim_time(), ua.VariantType.DateTime)
        await var(root, "LocalControl", "LocalControl", True, b)
        await var(alarms, "Alarms.HighLevel", "HighLevel", False, b)
        await var(alarms, "Alarms.Overflow", "Overflow", False, b)
        self._setpoint_nodes = {}
        for i, pump in enumerate(self.station.pumps):
            p = f"Pump{i + 1}"
            obj = await root.add_object(ua.NodeId.from_string(node_id(p)), f"2:{p}")
            await obj.add_property(ua.NodeId.from_string(node_id(f"{p}.Name")), "2:Name", pump.name)
            for name in ("Power", "Frequency"):
                await var(obj, f"{p}.{name}", name, 0.0, d)
            for name in ("Online", "Alarm"):
                await var(obj, f"{p}.{name}", name, False, b)
            sp_frac = await var(obj, f"{p}.PowerSetpoint", "PowerSetpoint", float(self.setpoint_frac[i]), d)
            sp_hz = await var(
                obj, f"{p}.FrequencySetpoint", "FrequencySetpoint", float(self.setpoint_hz[i]), d
            )
            for node in (sp_frac, sp_hz):
                await node.set_writable()
            self._setpoint_nodes[sp_frac.nodeid.to_string()] = ("power_frac", i)
            self._setpoint_nodes[sp_hz.nodeid.to_string()] = ("freq_hz", i)

    def _setpoint_limits(self, kind: str, i: int) -> tuple[float, float]:
        """The range [min, max] a set-point of ``kind`` for pump ``i`` may take."""
        if kind == "power_frac":
            return 0.0, 1.0
        return 0.0, float(self.station.pumps[i].drive.max_freq_hz)

    def _check_setpoint(self, wv: ua.WriteValue) -> ua.StatusCode | None:
        """None to let a write through, else the status that refuses it (logged)."""
        key = wv.NodeId.to_string()
        if key not in self._setpoint_nodes:
            return None
        kind, i = self._setpoint_nodes[key]
        variant = wv.Value.Value if wv.Value is not None else None
        value = None if variant is None else variant.Value
        code = None
        if wv.AttributeId != ua.AttributeIds.Value:
            code = ua.StatusCodes.BadNotWritable
        elif (
            variant is None
            or variant.VariantType not in (ua.VariantType.Double, ua.VariantType.Float)
            or variant.is_array
            or variant.Dimensions
            or not isinstance(value, float | int)
            or isinstance(value, bool)
        ):
            code = ua.StatusCodes.BadTypeMismatch
        else:
            lo, hi = self._setpoint_limits(kind, i)
            if not (math.isfinite(value) and lo <= value <= hi):
                code = ua.StatusCodes.BadOutOfRange
        if code is None:
            return None
        status = ua.StatusCode(code)  # type: ignore[arg-type]
        shown = repr(value)[:80]
        self.rejected.append((self.step_count, key, shown, status.name))
        _log.warning("refused set-point %s = %s at step %d: %s", key, shown, self.step_count, status.name)
        return status

    async def _on_write(self, event: Any, _dispatcher: Any) -> None:
        """Record which set-point kind a client wrote last (the plant follows that kind)."""
        params = event.request_params
        results = event.response_params or []
        for wv, status in zip(params.NodesToWrite, results, strict=False):
            key = wv.NodeId.to_string()
            if key not in self._setpoint_nodes or not status.is_good():
                continue
            kind, i = self._setpoint_nodes[key]
            value = float(wv.Value.Value.Value)
            (self.setpoint_frac if kind == "power_frac" else self.setpoint_hz)[i] = value
            self._written_kind = kind
            self._last_write_step = self.step_count
            self.writes.append((self.step_count, key, value))

    # ------------------------------------------------------------------ plant clock
    def _sim_time(self) -> datetime:
        t = self.start_time + pd.Timedelta(seconds=self.step_count * self.station.step_s)
        return t.to_pydatetime()

    def _inflow(self, k: int) -> float:
        if self._fixed_inflow is not None:
            return float(self._fixed_inflow[k % len(self._fixed_inflow)])
        if k >= len(self._intake):
            block = max(int(86400 / self.station.step_s), 1)
            start = self.start_time + pd.Timedelta(seconds=len(self._intake) * self.station.step_s)
            new = generate_intake(self.station.virtual.intake, start, block, self.station.step_s, self.rng)
            self._intake = np.concatenate([self._intake, new["inflow_m3h"].to_numpy()])
        return float(self._intake[k])

    def _command(self) -> PumpCommand:
        since = None if self._last_write_step is None else self.step_count - self._last_write_step
        self.local_control = since is None or since > self.local_timeout_steps
        if self.local_control and self.local is not None:
            return self.local.act(self._observation())
        if self._written_kind == "power_frac":
            return PumpCommand(power_frac=self.setpoint_frac.copy())
        return PumpCommand(freq_hz=self.setpoint_hz.copy())

    def _observation(self) -> Observation:
        return Observation(
            step=self.step_count,
            level_m=self.last.level_m,
            inflow_m3h=self.last_inflow_m3h,
            online=self.online.copy(),
            power_kw=np.asarray(self.last.power_kw, dtype=float),
            freq_hz=np.asarray(self.last.freq_hz, dtype=float),
        )

    def advance(self) -> PlantStep:
        """One control step of the plant under the current set-points."""
        command = self._command()
        self.online = ~self.pump_alarm & self.online
        inflow = self._inflow(self.step_count)
        self.last = self.plant.step(command, inflow, self.online.copy())
        self.last_inflow_m3h = inflow
        self.step_count += 1
        return self.last

    async def _run(self) -> None:
        loop = asyncio.get_running_loop()
        period_s = self.station.step_s / self.speedup
        next_t = loop.time()
        while True:
            next_t += period_s
            await asyncio.sleep(max(0.0, next_t - loop.time()))
            if loop.time() - next_t > 10 * period_s:  # fell far behind (debugger, suspend): re-anchor
                next_t = loop.time()
            self.advance()
            try:
                await self._publish()
            except Exception:  # the endpoint is restarting; the plant goes on
                _log.debug("publish skipped", exc_info=True)

    # ------------------------------------------------------------------ publishing
    def inject(self, path: str, fault: Fault | None) -> None:
        """Corrupt (or, with None, repair) what the node ``Station.<path>`` shows."""
        if fault is None:
            self.faults.pop(path, None)
        else:
            self.faults[path] = fault

    async def _publish(self) -> None:
        server = self._server
        if server is None:
            return
        now = datetime.now(UTC)
        ps = self.last
        lv = self.station.levels
        values: dict[str, tuple[Any, ua.VariantType]] = {
            "Level": (float(ps.level_m), ua.VariantType.Double),
            "Inflow": (self.last_inflow_m3h, ua.VariantType.Double),
            "Outflow": (float(ps.outflow_m3h), ua.VariantType.Double),
            "Step": (self.step_count, ua.VariantType.Int64),
            "SimTime": (self._sim_time(), ua.VariantType.DateTime),
            "LocalControl": (bool(self.local_control), ua.VariantType.Boolean),
            "Alarms.HighLevel": (bool(ps.level_m >= lv.alarm_m), ua.VariantType.Boolean),
            "Alarms.Overflow": (bool(ps.level_m >= lv.overflow_m), ua.VariantType.Boolean),
        }
        for i in range(self.station.n_pumps):
            p = f"Pump{i + 1}"
            values[f"{p}.Power"] = (float(ps.power_kw[i]), ua.VariantType.Double)
            values[f"{p}.Frequency"] = (float(ps.freq_hz[i]), ua.VariantType.Double)
            values[f"{p}.Online"] = (bool(self.online[i]), ua.VariantType.Boolean)
            values[f"{p}.Alarm"] = (bool(self.pump_alarm[i]), ua.VariantType.Boolean)
        for path, (value, vtype) in values.items():
            dv = self._faulted(path, value, vtype, now)
            if dv is None:
                continue
            self._published[path] = dv
            await server.write_attribute_value(self._nodes[path].nodeid, dv)

    def _faulted(self, path: str, value: Any, vtype: ua.VariantType, now: datetime) -> ua.DataValue | None:
        fault = self.faults.get(path)
        previous = self._published.get(path)
        status = ua.StatusCode(ua.StatusCodes.Good)  # type: ignore[arg-type]
        if fault is not None:
            if fault.kind == "stale":
                return None  # the value and its timestamp freeze
            if fault.kind == "stuck" and previous is not None:
                value = previous.Value.Value if previous.Value is not None else value
            elif fault.kind == "nan":
                value = math.nan
            elif fault.kind == "bad":
                status = ua.StatusCode(ua.StatusCodes.BadSensorFailure)  # type: ignore[arg-type]
            elif fault.kind is None and fault.value is not None:
                value = float(fault.value)
        stamp: Any = now  # ua.DateTime is datetime at run time
        return ua.DataValue(
            ua.Variant(value, vtype), StatusCode=status, SourceTimestamp=stamp, ServerTimestamp=stamp
        )
