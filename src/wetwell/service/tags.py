"""The tag map: station variables ↔ OPC UA node ids, declared in YAML and validated once.

A utility maps its own SCADA by writing a tag map file, no code (``stations/default.tags.yaml``
matches the virtual station served by ``wetwell plant serve``)::

    station: default
    stale_after_s: 360          # a reading older than this [station s] is stale
    reads:
      level_m: {node: "ns=2;s=Station.Level", unit: m, min: 0, max: 9.5,
                max_rate_per_s: 0.02, stuck_after_s: 900}
      inflow_m3h: {node: "ns=2;s=Station.Inflow", unit: l/s}      # converted to m³/h
      pump1_power_kw: {node: "ns=2;s=Station.Pumps.P1.Power", unit: kW}
      ...
    setpoints:
      pump1_power_frac: {node: "ns=2;s=Station.Pumps.P1.PowerSetpoint"}
      pump1_freq_hz: {node: "ns=2;s=Station.Pumps.P1.FrequencySetpoint"}
    safety: {guard_level_m: 7.0}   # wetwell.control.safety.SafetyLimits

Read names are canonical (``level_m``, ``inflow_m3h``, ``outflow_m3h``, ``pumpN_power_kw``,
``pumpN_freq_hz``, ``pumpN_online``, ``pumpN_alarm``); a reading converts to canonical units
as ``(raw * scale + offset) * factor(unit)``. Set-point names are ``pumpN_power_frac`` (a
fraction of rated power, [-]) and ``pumpN_freq_hz`` ([Hz]); a set-point is written as
``value * scale + offset``. The service writes only the nodes listed under ``setpoints``.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any, Literal

import numpy as np
import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from wetwell.config import Station
from wetwell.control.base import PumpCommand
from wetwell.control.safety import SafetyLimits
from wetwell.errors import ConfigError, validation_message
from wetwell.units import unit_factor

CommandKind = Literal["power_frac", "freq_hz"]

_PUMP_READ = re.compile(r"^pump(\d+)_(power_kw|freq_hz|online|alarm)$")
_PUMP_SET = re.compile(r"^pump(\d+)_(power_frac|freq_hz)$")
_STATION_READS = {"level_m": "level", "inflow_m3h": "flow", "outflow_m3h": "flow"}
_NODE = re.compile(r"^(ns=\d+;|nsu=[^;]+;)?[isgb]=.+$")


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


def _check_node(node: str) -> str:
    if not _NODE.match(node):
        raise ValueError(
            f"{node!r} is not an OPC UA node id; write it like 'ns=2;s=Station.Level' or 'ns=3;i=1042'"
        )
    return node


class ReadTag(_Strict):
    """One measured signal. ``min``/``max``/``max_rate_per_s`` are in canonical units."""

    node: str
    unit: str | None = Field(default=None, description="the SCADA's unit, e.g. cm, l/s, kW; None = canonical")
    scale: float = 1.0
    offset: float = 0.0
    min: float | None = None
    max: float | None = None
    max_rate_per_s: float | None = Field(
        default=None, gt=0, description="larger changes per station second are implausible"
    )
    stuck_after_s: float | None = Field(
        default=None, gt=0, description="an unchanged value this long [station s] is stuck"
    )
    stale_after_s: float | None = Field(default=None, gt=0, description="overrides the map's stale_after_s")
    critical: bool = Field(default=True, description="an invalid reading makes the supervisor fall back")

    @field_validator("node")
    @classmethod
    def _node(cls, v: str) -> str:
        return _check_node(v)

    @model_validator(mode="after")
    def _range(self) -> ReadTag:
        if self.min is not None and self.max is not None and not self.min < self.max:
            raise ValueError(f"min ({self.min}) must be below max ({self.max})")
        return self


class SetpointTag(_Strict):
    node: str
    scale: float = Field(default=1.0, description="raw = value * scale + offset, e.g. 100 for a % set-point")
    offset: float = 0.0

    @field_validator("node")
    @classmethod
    def _node(cls, v: str) -> str:
        return _check_node(v)


def _kind_of(name: str) -> str:
    """Quantity kind of a read name (for the unit factor): level, flow, power, frequency, bool."""
    if name in _STATION_READS:
        return _STATION_READS[name]
    m = _PUMP_READ.match(name)
    if m is None:
        raise ValueError(name)
    return {"power_kw": "power", "freq_hz": "frequency", "online": "bool", "alarm": "bool"}[m.group(2)]


class TagMap(_Strict):
    """The whole map; :meth:`check_against` ties it to a station."""

    station: str | None = Field(
        default=None, description="the station file this map belongs to (informative)"
    )
    stale_after_s: float = Field(
        default=360.0, gt=0, description="readings older than this [station s] are stale"
    )
    reads: dict[str, ReadTag]
    setpoints: dict[str, SetpointTag]
    safety: SafetyLimits = Field(default_factory=lambda: SafetyLimits.model_validate({}))

    @model_validator(mode="after")
    def _names(self) -> TagMap:
        for name in self.reads:
            if name not in _STATION_READS and not _PUMP_READ.match(name):
                raise ValueError(
                    f"reads.{name}: unknown signal; use level_m, inflow_m3h, outflow_m3h or "
                    f"pumpN_power_kw / pumpN_freq_hz / pumpN_online / pumpN_alarm"
                )
            tag = self.reads[name]
            kind = _kind_of(name)
            if tag.unit is not None and kind != "bool":
                try:
                    unit_factor(kind, tag.unit)
                except KeyError as err:
                    raise ValueError(f"reads.{name}.unit: {err.args[0]}") from None
        for name in self.setpoints:
            if not _PUMP_SET.match(name):
                raise ValueError(
                    f"setpoints.{name}: unknown set-point; use pumpN_power_frac or pumpN_freq_hz"
                )
        nodes = [t.node for t in self.setpoints.values()]
        if len(set(nodes)) != len(nodes):
            raise ValueError(f"setpoints: two set-points share a node: {sorted(nodes)}")
        read_nodes = {t.node for t in self.reads.values()}
        shared = sorted(read_nodes & set(nodes))
        if shared:
            raise ValueError(f"setpoints: node(s) {shared} are also mapped as measurements")
        return self

    # ------------------------------------------------------------------ station
    def check_against(self, station: Station, source: str = "tag map") -> None:
        """Every required signal of every pump is mapped, and every pump has a set-point."""
        n = station.n_pumps
        required = ["level_m", "inflow_m3h"]
        for i in range(1, n + 1):
            required += [f"pump{i}_power_kw", f"pump{i}_freq_hz", f"pump{i}_online"]
        missing = [r for r in required if r not in self.reads]
        if missing:
            raise ConfigError(f"{source}: reads lack {missing} for station {station.name!r} ({n} pumps)")
        for name in list(self.reads) + list(self.setpoints):
            m = _PUMP_READ.match(name) or _PUMP_SET.match(name)
            if m and not 1 <= int(m.group(1)) <= n:
                raise ConfigError(
                    f"{source}: {name} names pump {m.group(1)}, but station {station.name!r} has {n}"
                )
        if not self.kinds(n):
            raise ConfigError(
                f"{source}: setpoints must give pump1..pump{n}_power_frac or pump1..pump{n}_freq_hz "
                f"(found {sorted(self.setpoints)})"
            )
        self.safety.check_against(station)

    def kinds(self, n_pumps: int) -> list[CommandKind]:
        """The command kinds this map can write for all ``n_pumps`` pumps."""
        out: list[CommandKind] = []
        for kind in ("power_frac", "freq_hz"):
            if all(f"pump{i}_{kind}" in self.setpoints for i in range(1, n_pumps + 1)):
                out.append(kind)  # type: ignore[arg-type]
        return out

    # ------------------------------------------------------------------ conversion
    def to_canonical(self, name: str, raw: Any) -> float:
        """A raw reading in canonical units; NaN when it is not a number."""
        tag = self.reads[name]
        kind = _kind_of(name)
        if isinstance(raw, bool):
            value = float(raw)
        elif isinstance(raw, int | float | np.integer | np.floating):
            value = float(raw)
        else:
            return float("nan")
        if kind == "bool":
            return value
        factor = unit_factor(kind, tag.unit) if tag.unit is not None else 1.0
        return (value * tag.scale + tag.offset) * factor

    def writes(self, command: PumpCommand) -> list[tuple[str, float]]:
        """``(node id, raw value)`` for each pump of ``command``; only set-point nodes.

        Raises ConfigError when the map has no set-point of the command's kind.
        """
        kind = "power_frac" if command.power_frac is not None else "freq_hz"
        out: list[tuple[str, float]] = []
        for i, value in enumerate(np.asarray(command.values, dtype=float), start=1):
            tag = self.setpoints.get(f"pump{i}_{kind}")
            if tag is None:
                raise ConfigError(
                    f"tag map has no set-point pump{i}_{kind}; the controller sends {kind} set-points"
                )
            out.append((tag.node, float(value) * tag.scale + tag.offset))
        return out

    @property
    def writable_nodes(self) -> frozenset[str]:
        return frozenset(t.node for t in self.setpoints.values())


def tagmap_from_dict(data: dict[str, Any], source: str = "<dict>") -> TagMap:
    try:
        return TagMap.model_validate(data)
    except ValidationError as err:
        raise ConfigError(
            validation_message(source, "tag map", err, "see docs/service.md for the tag map fields")
        ) from None


def load_tagmap(path: str | Path, station: Station | None = None) -> TagMap:
    """Read and validate a tag map [YAML]; with ``station``, check it covers that station."""
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"{p}: tag map not found; the virtual station's is stations/default.tags.yaml")
    try:
        data = yaml.safe_load(p.read_text())
    except yaml.YAMLError as err:
        raise ConfigError(f"{p}: not valid YAML: {err}") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{p}: expected a mapping with reads/setpoints at the top level")
    tagmap = tagmap_from_dict(data, str(p))
    if station is not None:
        tagmap.check_against(station, str(p))
    return tagmap


def default_tagmap_path() -> Path:
    return Path(__file__).resolve().parents[1] / "stations" / "default.tags.yaml"
