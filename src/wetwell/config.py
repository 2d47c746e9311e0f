"""The station file: schema, loading and validation.

A station is described in YAML (see ``stations/default.yaml``); this module is
the only place that reads it. Everything below takes a :class:`Station` and
derives pump counts, levels and time steps from it — nothing hard-codes them.

Validation happens once, here. Errors name the file, the field, the value and
the rule that was broken.
"""

from __future__ import annotations

import math
from datetime import date
from functools import cached_property
from pathlib import Path
from typing import Any, Literal
from zoneinfo import ZoneInfo, ZoneInfoNotFoundError

import numpy as np
import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from wetwell.errors import ConfigError, validation_message


class _Strict(BaseModel):
    # allow_inf_nan=False: ``.inf`` or ``.nan`` anywhere in a station file is refused, naming the field.
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


# ---------------------------------------------------------------- pumps


class VfdDrive(_Strict):
    """Variable-frequency drive: speed set between ``min_freq_hz`` and ``max_freq_hz``."""

    kind: Literal["vfd"] = "vfd"
    rated_freq_hz: float = Field(50.0, gt=0)
    min_freq_hz: float = Field(35.0, gt=0)
    max_freq_hz: float = Field(50.0, gt=0)

    @model_validator(mode="after")
    def _check(self) -> VfdDrive:
        if not self.min_freq_hz < self.max_freq_hz:
            raise ValueError(
                f"min_freq_hz ({self.min_freq_hz}) must be below max_freq_hz ({self.max_freq_hz})"
            )
        return self


class FixedSpeedDrive(_Strict):
    """Soft starter: the pump runs at rated speed or not at all."""

    kind: Literal["fixed"] = "fixed"
    rated_freq_hz: float = Field(50.0, gt=0)

    @property
    def min_freq_hz(self) -> float:
        return self.rated_freq_hz

    @property
    def max_freq_hz(self) -> float:
        return self.rated_freq_hz


class PumpCurve(_Strict):
    """Head versus flow at rated speed, ``H = shutoff_head_m - k_s2_m5 * q**2`` (q in [m³/s]).

    Either give the two coefficients, or datasheet ``points`` as ``[[flow_m3s, head_m], ...]``
    to which the quadratic is fitted by least squares.
    """

    shutoff_head_m: float | None = Field(None, gt=0)
    k_s2_m5: float | None = Field(None, gt=0)
    points: list[tuple[float, float]] | None = None

    @model_validator(mode="after")
    def _check(self) -> PumpCurve:
        if self.points is None and (self.shutoff_head_m is None or self.k_s2_m5 is None):
            raise ValueError("give shutoff_head_m and k_s2_m5, or datasheet points [[flow_m3s, head_m], ...]")
        if self.points is not None:
            if len(self.points) < 2:
                raise ValueError(f"points needs at least 2 (flow_m3s, head_m) pairs, got {len(self.points)}")
            flows = [p[0] for p in self.points]
            heads = [p[1] for p in self.points]
            if any(b <= a for a, b in zip(flows, flows[1:], strict=False)):
                raise ValueError(f"points: flows must be strictly increasing, got {flows}")
            if any(b >= a for a, b in zip(heads, heads[1:], strict=False)):
                raise ValueError(f"points: heads must fall as flow rises, got {heads}")
        return self

    @cached_property
    def coefficients(self) -> tuple[float, float]:
        """(shutoff head [m], k [s²/m⁵]) of the quadratic at rated speed."""
        if self.points is None:
            assert self.shutoff_head_m is not None and self.k_s2_m5 is not None
            return float(self.shutoff_head_m), float(self.k_s2_m5)
        q = np.array([p[0] for p in self.points])
        h = np.array([p[1] for p in self.points])
        design = np.column_stack([np.ones_like(q), -(q**2)])
        (h0, k), *_ = np.linalg.lstsq(design, h, rcond=None)
        return float(h0), float(k)


class EfficiencyCurve(_Strict):
    """Pump (hydraulic) efficiency, a parabola through the best-efficiency point at rated speed.

    ``eta(q) = bep_efficiency * (1 - ((q - q_bep) / q_bep)**2)`` with ``q_bep`` scaled by the
    speed ratio (affinity), floored at ``min_efficiency`` so power stays finite.
    """

    bep_flow_m3s: float = Field(gt=0)
    bep_efficiency: float = Field(gt=0, le=1)
    min_efficiency: float = Field(0.2, gt=0, le=1)


class MotorLimits(_Strict):
    """What a motor tolerates (FIELD: KSB UPA §6.2.1, Franklin Electric frequency of starts).

    Every limit is optional (None or 0: no limit). Starts are counted in a sliding window
    ending at the start (the last 3600 s, the last 86400 s); run and rest are measured from
    the step at which the pump started or stopped, in whole control steps.
    """

    max_starts_per_hour: int | None = Field(None, ge=1, description="starts in any 60 min [count]")
    max_starts_per_day: int | None = Field(None, ge=1, description="starts in any 24 h [count]")
    min_run_s: float = Field(0.0, ge=0, description="a started pump runs at least this long [s]")
    min_rest_s: float = Field(0.0, ge=0, description="a stopped pump rests at least this long [s]")

    @model_validator(mode="after")
    def _check(self) -> MotorLimits:
        h, d = self.max_starts_per_hour, self.max_starts_per_day
        if h is not None and d is not None and d < h:
            raise ValueError(f"max_starts_per_day ({d}) is below max_starts_per_hour ({h})")
        return self

    @property
    def any(self) -> bool:
        """True when at least one limit is set."""
        return bool(self.max_starts_per_hour or self.max_starts_per_day or self.min_run_s or self.min_rest_s)


class Pump(_Strict):
    name: str
    rated_power_kw: float = Field(gt=0)
    drive: VfdDrive | FixedSpeedDrive = Field(discriminator="kind")
    curve: PumpCurve
    efficiency: EfficiencyCurve
    motor_drive_efficiency: float = Field(gt=0, le=1)
    available: bool = Field(
        True,
        description="False: out of service for the whole history (ingest records it offline, "
        "the virtual station never runs it, later stages skip it)",
    )
    limits: MotorLimits = MotorLimits()


# ---------------------------------------------------------------- tank, main, levels


class Tank(_Strict):
    """The wet well: a constant plan area, or a level→volume table for non-prismatic wells."""

    plan_area_m2: float | None = Field(None, gt=0)
    level_m: list[float] | None = None
    volume_m3: list[float] | None = None

    @model_validator(mode="after")
    def _check(self) -> Tank:
        table = self.level_m is not None or self.volume_m3 is not None
        if (self.plan_area_m2 is None) == (not table):
            raise ValueError("give either plan_area_m2 or a level_m/volume_m3 table, not both or neither")
        if table:
            if self.level_m is None or self.volume_m3 is None or len(self.level_m) != len(self.volume_m3):
                raise ValueError("level_m and volume_m3 must both be given with the same length")
            if len(self.level_m) < 2:
                raise ValueError("the level→volume table needs at least 2 rows")
            if any(b <= a for a, b in zip(self.level_m, self.level_m[1:], strict=False)):
                raise ValueError(f"level_m must be strictly increasing, got {self.level_m}")
            # A flat start (equal volumes in the first rows) is the sump below the usable
            # volume; above it the volume must rise strictly.
            vol = self.volume_m3
            flat = 0
            while flat + 1 < len(vol) and vol[flat + 1] == vol[0]:
                flat += 1
            if flat == len(vol) - 1:
                raise ValueError(f"volume_m3 never rises ({vol}); the table holds no volume")
            if any(b <= a for a, b in zip(vol[flat:], vol[flat + 1 :], strict=False)):
                raise ValueError(
                    f"volume_m3 must rise strictly above the flat sump (equal volumes are accepted "
                    f"only in the first rows), got {vol}"
                )
            if self.volume_m3[0] < 0:
                raise ValueError(f"volume_m3 must not be negative, got {self.volume_m3[0]}")
        return self

    @property
    def sump_top_m(self) -> float | None:
        """Top of the flat sump of a level→volume table [m] (None: no flat part)."""
        if self.level_m is None or self.volume_m3 is None:
            return None
        flat = 0
        while flat + 1 < len(self.volume_m3) and self.volume_m3[flat + 1] == self.volume_m3[0]:
            flat += 1
        return float(self.level_m[flat]) if flat else None


class RisingMain(_Strict):
    """System curve ``H = discharge_elevation_m - level_m + friction_s2_m5 * Q**2`` (Q in [m³/s])."""

    discharge_elevation_m: float = Field(gt=0)
    friction_s2_m5: float = Field(ge=0)


class Levels(_Strict):
    """Tank levels [m] above the floor (DIGEST §1, §6)."""

    bottom_m: float = 2.5
    band_low_m: float = 3.0
    band_high_m: float = 7.2
    setpoint_m: float = 6.0
    setpoint_tolerance_frac: float = Field(0.10, ge=0, lt=1)
    alarm_m: float = 7.2
    overflow_m: float = 8.0

    @model_validator(mode="after")
    def _check(self) -> Levels:
        order = [
            ("bottom_m", self.bottom_m),
            ("band_low_m", self.band_low_m),
            ("setpoint_m", self.setpoint_m),
            ("alarm_m", self.alarm_m),
            ("overflow_m", self.overflow_m),
        ]
        for (na, a), (nb, b) in zip(order, order[1:], strict=False):
            if not a < b:
                raise ValueError(f"{na} ({a}) must be below {nb} ({b})")
        if self.bottom_m < 0:
            raise ValueError(f"bottom_m must not be negative, got {self.bottom_m}")
        if not self.band_low_m < self.band_high_m <= self.overflow_m:
            raise ValueError(
                f"band_high_m ({self.band_high_m}) must lie above band_low_m ({self.band_low_m}) "
                f"and not above overflow_m ({self.overflow_m})"
            )
        return self


class Bypass(_Strict):
    """Above the alarm level a share of the intake goes straight to the outfall."""

    share: float = Field(0.5, ge=0, le=1)


#: Longest physics integration step the derived default gives [s]; 120-s control: 2 substeps.
PHYSICS_DT_MAX_S = 60.0


class Control(_Strict):
    step_s: float = Field(120.0, gt=0, description="control step [s]")
    physics_substeps: int = Field(
        2,
        ge=1,
        description="physics integration steps per control step; if not given, "
        "ceil(step_s / 60 s), at least 2 (so a 15-min step integrates in 1-min steps)",
    )
    power_stop_frac: float = Field(
        0.15, ge=0, lt=1, description="a power set-point below this fraction of rated stops the pump"
    )

    @model_validator(mode="before")
    @classmethod
    def _derived_substeps(cls, data: Any) -> Any:
        if isinstance(data, dict) and "physics_substeps" not in data:
            step = data.get("step_s", 120.0)
            if isinstance(step, int | float) and math.isfinite(step) and step > 0:
                data = {**data, "physics_substeps": max(2, math.ceil(step / PHYSICS_DT_MAX_S))}
        return data


class RuleTuning(_Strict):
    """Tuning of today's rule control (DIGEST §2)."""

    kp_hz_per_m: float = Field(12.0, ge=0)
    ki_hz_per_m_s: float = Field(0.02, ge=0)
    start_delay_s: float = Field(120.0, ge=0, description="time at max frequency before the next pump starts")
    stop_delay_s: float = Field(240.0, ge=0, description="time at min frequency before a pump stops")
    high_level_all_on_m: float | None = Field(
        None,
        description="high-level interlock [m]: at or above it every online pump runs at maximum "
        "(a float switch); None = no interlock",
    )
    high_level_off_m: float | None = Field(
        None, description="the interlock releases below this level [m]; None = high_level_all_on_m"
    )

    @model_validator(mode="after")
    def _interlock_levels(self) -> RuleTuning:
        if self.high_level_off_m is not None:
            if self.high_level_all_on_m is None:
                raise ValueError(
                    "high_level_off_m is set but high_level_all_on_m is not; set both or neither"
                )
            if self.high_level_off_m > self.high_level_all_on_m:
                raise ValueError(
                    f"high_level_off_m = {self.high_level_off_m} m lies above high_level_all_on_m = "
                    f"{self.high_level_all_on_m} m; the release level must be at or below the switch-on level"
                )
        return self


# ---------------------------------------------------------------- SCADA column map


class Column(_Strict):
    column: str
    unit: str | None = None


class TimestampColumn(_Strict):
    column: str = "timestamp"
    timezone: str = Field("UTC", description="zone of naive timestamps, e.g. Europe/Lisbon")
    format: str | None = Field(None, description="strftime format; None lets the parser infer ISO 8601")


class StuckCheck(_Strict):
    """Thresholds of the frozen-sensor rule (``wetwell.data.stuck``), for ingest and service."""

    min_s: float = Field(1800.0, gt=0, description="shortest flat run that is a frozen sensor [s]")
    min_records: int = Field(5, ge=2, description="... spanning at least this many records")
    noise_frac: float = Field(0.1, ge=0, description="values within this × the signal's noise σ are equal")
    limits: dict[str, list[float]] = Field(
        default_factory=dict,
        description="per canonical signal, values where a flat reading is true (meter range ends)",
    )


class ScadaMap(_Strict):
    """How a utility's export names and scales each canonical signal.

    Keys of ``columns`` are canonical names (``level_m``, ``inflow_m3h``, ``outflow_m3h``,
    ``pump<N>_power_kw``, ``pump<N>_freq_hz``, ``pump<N>_online``); missing keys map to
    themselves in canonical units, so the virtual station's own output needs no map.
    """

    timestamp: TimestampColumn = TimestampColumn()
    columns: dict[str, Column] = Field(default_factory=dict)
    gap_tolerance_s: float = Field(
        600.0,
        gt=0,
        description="longest gap bridged by resampling [s]; if not given, max(600 s, 2.5 control steps)",
    )
    sheet: str | int | None = Field(
        None, description="Excel sheet (name or 0-based index); None = the first sheet"
    )
    header_rows: int | None = Field(
        None,
        ge=0,
        le=10,
        description="rows under the header that are not records (units, tag names); None = detect",
    )
    mass_balance_confirmed: float | None = Field(
        None,
        gt=0,
        description="a unit factor (3.6, 10, 1000, ...) that the ingest's mass-balance check "
        "measured and that you confirm is right as the export is mapped; without it the ingest "
        "stops on such a factor",
    )
    zero_offset_frac: float = Field(
        0.001,
        ge=0,
        le=0.05,
        description="negative readings within this share of the signal's scale (smallest pump's "
        "best-efficiency flow, rated power, maximum frequency) are zero offsets: clipped to 0 and "
        "counted (beyond it they are out of range)",
    )
    stuck: StuckCheck = StuckCheck()
    spike_z: float = Field(
        8.0,
        gt=0,
        description="a record that jumps out and straight back, both rates of change this many robust "
        "standard deviations from the typical rate, is a spike (the score is of the signal's own rates "
        "at its sampling, so it needs no scaling with the step)",
    )


class RainSource(_Strict):
    """Rain for the intake forecast (optional): a gauge and, if there is one, a rain forecast [mm/h].

    Read from ``file`` (CSV or Parquet with a UTC ``timestamp`` column, any step; a
    relative path is taken from the station file's folder), or from the grid the ingest
    wrote when ``file`` is None. Past sums over ``windows_h`` and the forecast depth up to
    each lead become forecast features (``docs/forecast.md``).
    """

    file: str | None = None
    column: str = "rain_mm_h"
    forecast_column: str | None = Field(None, description="rain forecast intensity [mm/h], e.g. rain_fc_mm_h")
    windows_h: list[float] = Field(default_factory=lambda: [1.0, 3.0, 12.0], min_length=1)


# ---------------------------------------------------------------- money and motors

Weekday = Literal["mon", "tue", "wed", "thu", "fri", "sat", "sun", "holiday"]
WEEKDAYS: tuple[str, ...] = ("mon", "tue", "wed", "thu", "fri", "sat", "sun")


class TouPeriod(_Strict):
    """One band of a time-of-use table, in the tariff's local time.

    It applies from ``from_h`` to ``to_h`` [local hour, 0-24] (``from_h > to_h`` wraps past
    midnight), on ``days`` (None: every day; ``holiday`` matches the tariff's holidays, which
    then match no weekday) and in ``months`` (1-12, the season; None: all year).
    """

    price_per_kwh: float = Field(description="[currency/kWh]")
    from_h: float = Field(0.0, ge=0, le=24)
    to_h: float = Field(24.0, ge=0, le=24)
    days: list[Weekday] | None = None
    months: list[int] | None = None

    @model_validator(mode="after")
    def _check(self) -> TouPeriod:
        if self.from_h == self.to_h:
            raise ValueError(f"from_h and to_h are both {self.from_h}: the period is empty")
        if self.months is not None and any(not 1 <= m <= 12 for m in self.months):
            raise ValueError(f"months must lie in 1-12, got {self.months}")
        return self


class TimeOfUse(_Strict):
    """A time-of-use table: the first period that matches gives the price, else ``default_per_kwh``."""

    default_per_kwh: float = Field(description="price outside every period [currency/kWh]")
    periods: list[TouPeriod] = Field(default_factory=list)


class PriceSeries(_Strict):
    """Prices from a file (CSV or Parquet): a ``timestamp`` column (UTC, or with an offset) and ``column``.

    Each price holds from its timestamp to the next one (any step: 15-min or hourly market
    time units). A relative ``file`` is taken from the station file's folder.
    """

    file: str
    column: str = "price"
    unit: Literal["per_kwh", "per_mwh"] = Field("per_mwh", description="currency per kWh or per MWh")


class Tariff(_Strict):
    """What energy costs: a time-of-use table or a price series, and when prices are known.

    ``known_ahead``: ``all`` — every price is known (a published time-of-use table);
    ``day_ahead`` — as a day-ahead market publishes them: at ``publish_h`` local time the next
    local day's prices become known (SDAC results about 12:55 CET/CEST, FIELD), so from then
    on prices are known to the end of tomorrow, before it to the end of today. Default: ``all``
    for a table, ``day_ahead`` for a series.
    """

    currency: str = "EUR"
    timezone: str = Field("UTC", description="local time of the table and of the publication rule")
    holidays: list[date] = Field(default_factory=list)
    time_of_use: TimeOfUse | None = None
    series: PriceSeries | None = None
    known_ahead: Literal["all", "day_ahead"] | None = None
    publish_h: float = Field(13.0, ge=0, lt=24, description="local hour the next day's prices are known")
    demand_charge_per_kw_month: float = Field(
        0.0, ge=0, description="charge on each local month's peak of step-mean power [currency/kW]"
    )

    @model_validator(mode="after")
    def _check(self) -> Tariff:
        if (self.time_of_use is None) == (self.series is None):
            raise ValueError(
                "give either time_of_use (a table) or series (a price file), not both or neither"
            )
        try:
            ZoneInfo(self.timezone)
        except (ZoneInfoNotFoundError, ValueError):
            raise ValueError(f"timezone {self.timezone!r} is not an IANA zone (e.g. Europe/Lisbon)") from None
        return self

    @property
    def rule(self) -> str:
        """The known-ahead rule in force (``all`` or ``day_ahead``)."""
        if self.known_ahead is not None:
            return self.known_ahead
        return "all" if self.time_of_use is not None else "day_ahead"


class Cleanout(_Strict):
    """The well flush: pump down to ``level_m`` at least once every ``every_h`` hours.

    ``window_h`` [local hours, start and end; may wrap midnight] restricts when a clean-out may
    start (e.g. a night window at low prices); the time zone is the tariff's, else UTC.
    """

    level_m: float
    every_h: float = Field(24.0, gt=0)
    window_h: tuple[float, float] | None = None
    lead_h: float = Field(
        2.0, ge=0, description="without a window: start the pump-down this long before it is due [h]"
    )
    tolerance_m: float = Field(
        0.05, ge=0, description="the level counts as reached this close above level_m [m]"
    )

    @model_validator(mode="after")
    def _check(self) -> Cleanout:
        if self.window_h is not None:
            a, b = self.window_h
            if not (0 <= a <= 24 and 0 <= b <= 24) or a == b:
                raise ValueError(
                    f"window_h must be two different local hours in 0-24, got {list(self.window_h)}"
                )
            if self.every_h < 24:
                raise ValueError(
                    f"every_h = {self.every_h} h with a daily window_h cannot be kept (the window opens once "
                    "a day); use every_h ≥ 24 or drop window_h"
                )
        return self


class Alternation(_Strict):
    """Which pump the rules start and stop.

    ``by``: within a pump type (same rated power, drive and curve), ``run_hours`` starts the
    one with the fewest run hours and stops the one with the most; ``none`` keeps the rules' own
    order (stopped longest first, running longest first). ``sizes``: which type, on a station of
    several sizes — ``smallest_first`` starts the smallest type first and stops the largest
    first; ``none`` takes the type of the pump the rules' own order picks.
    """

    by: Literal["run_hours", "none"] = "run_hours"
    sizes: Literal["smallest_first", "none"] = "none"


# ---------------------------------------------------------------- virtual station only


class IntakeModel(_Strict):
    """Parameters of the stochastic intake generator (``station/intake.py``)."""

    dry_weather_mean_m3h: float = Field(6500.0, gt=0)
    daily_amplitude_frac: float = Field(0.30, ge=0, lt=1)
    weekend_factor: float = Field(0.93, gt=0)
    winter_factor: float = Field(
        1.12, gt=0, description="infiltration uplift of the dry-weather flow in winter"
    )
    storms_per_day_winter: float = Field(0.35, ge=0)
    storms_per_day_summer: float = Field(0.08, ge=0)
    storm_peak_mean_m3h: float = Field(4000.0, ge=0)
    storm_duration_h_mean: float = Field(3.0, gt=0)
    fast_response_h: float = Field(1.0, gt=0)
    slow_response_h: float = Field(24.0, gt=0)
    slow_share: float = Field(0.45, ge=0, le=1)
    wet_spell_boost: float = Field(2.5, ge=1, description="storm-rate multiplier during a wet spell")
    wet_spell_days_mean: float = Field(10.0, gt=0)
    wet_spells_per_year: float = Field(3.0, ge=0)
    noise_frac: float = Field(0.03, ge=0, description="multiplicative short-term variability")
    max_m3h: float = Field(18000.0, gt=0)


class RecorderModel(_Strict):
    """How the SCADA historian samples (``station/scada.py``); shares of sampling intervals."""

    interval_min: list[float] = Field(default_factory=lambda: [2.0, 3.0, 4.0, 5.0])
    interval_share: list[float] = Field(default_factory=lambda: [0.689, 0.161, 0.040, 0.025])
    long_interval_min: tuple[float, float] = (6.0, 20.0)
    level_noise_m: float = Field(0.01, ge=0)
    flow_noise_frac: float = Field(0.015, ge=0)
    power_noise_kw: float = Field(0.5, ge=0)
    outages_per_year: float = Field(12.0, ge=0)
    outage_hours_mean: float = Field(6.0, gt=0)

    @model_validator(mode="after")
    def _check(self) -> RecorderModel:
        if len(self.interval_min) != len(self.interval_share):
            raise ValueError("interval_min and interval_share must have the same length")
        if sum(self.interval_share) > 1:
            raise ValueError(f"interval_share sums to {sum(self.interval_share):.3f} > 1")
        return self


class MaintenanceModel(_Strict):
    outages_per_pump_per_year: float = Field(3.0, ge=0)
    duration_days_mean: float = Field(2.0, gt=0)


class Virtual(_Strict):
    """What only the virtual station needs: intake, historian, maintenance."""

    initial_level_m: float | None = None
    intake: IntakeModel = IntakeModel()
    recorder: RecorderModel = RecorderModel()
    maintenance: MaintenanceModel = MaintenanceModel()


# ---------------------------------------------------------------- the station


class Station(_Strict):
    """A pumping station, as its file describes it."""

    name: str = "station"
    pumps: list[Pump] = Field(min_length=1)
    tank: Tank
    rising_main: RisingMain
    levels: Levels = Levels()
    bypass: Bypass = Bypass()
    control: Control = Control()
    rules: RuleTuning = RuleTuning()
    scada: ScadaMap = ScadaMap()
    rain: RainSource | None = None
    tariff: Tariff | None = None
    cleanout: Cleanout | None = None
    alternation: Alternation = Alternation(by="none")
    outflow_max_m3h: float | None = Field(None, gt=0, description="what the downstream plant accepts [m³/h]")
    virtual: Virtual = Virtual()

    @model_validator(mode="before")
    @classmethod
    def _derived_gap_tolerance(cls, data: Any) -> Any:
        # The gap bridged by resampling follows the control step: one missing record of a
        # 15-min export (a 30-min interval) is bridged, two (45 min) are a gap. Midway between
        # them, so a historian's clock jitter (a few seconds) cannot tip one missing record over.
        if not isinstance(data, dict):
            return data
        scada = data.get("scada") or {}
        control = data.get("control") or {}
        if isinstance(scada, dict) and isinstance(control, dict) and "gap_tolerance_s" not in scada:
            step = control.get("step_s", 120.0)
            if isinstance(step, int | float) and math.isfinite(step) and step > 0:
                data = {**data, "scada": {**scada, "gap_tolerance_s": max(600.0, 2.5 * float(step))}}
        return data

    @model_validator(mode="after")
    def _check(self) -> Station:
        names = [p.name for p in self.pumps]
        if len(set(names)) != len(names):
            raise ValueError(f"pump names must be unique, got {names}")
        if self.tank.level_m is not None and self.tank.level_m[-1] < self.levels.overflow_m:
            raise ValueError(
                f"tank.level_m table ends at {self.tank.level_m[-1]} m, below levels.overflow_m "
                f"({self.levels.overflow_m} m); extend the table to the overflow level"
            )
        if self.control.step_s / self.control.physics_substeps > 600:
            raise ValueError("physics step (control.step_s / physics_substeps) above 600 s is too coarse")
        if not any(p.available for p in self.pumps):
            raise ValueError("every pump is marked available: false; at least one must be in service")
        if self.cleanout is not None:
            c, lv = self.cleanout, self.levels
            if not lv.band_low_m <= c.level_m < lv.setpoint_m:
                raise ValueError(
                    f"cleanout.level_m = {c.level_m} m must lie at or above levels.band_low_m "
                    f"({lv.band_low_m} m, below it is dry running) and below levels.setpoint_m ({lv.setpoint_m} m)"
                )
            if c.every_h * 3600.0 < 2 * self.control.step_s:
                raise ValueError(f"cleanout.every_h = {c.every_h} h is shorter than two control steps")
        r = self.rules
        for field, value in (
            ("high_level_all_on_m", r.high_level_all_on_m),
            ("high_level_off_m", r.high_level_off_m),
        ):
            if value is not None and value >= self.levels.overflow_m:
                raise ValueError(
                    f"rules.{field} = {value} m is at or above levels.overflow_m = "
                    f"{self.levels.overflow_m} m: the interlock would act only after the tank overflows"
                )
        # Every pump must lift at the alarm level at its top speed: at shut-off head above the
        # static head there (hydraulics.py: H(q, s) = H0 s^2 - k q^2).
        static_m = self.rising_main.discharge_elevation_m - self.levels.alarm_m
        for i, p in enumerate(self.pumps):
            h0, _ = p.curve.coefficients
            s_max = p.drive.max_freq_hz / p.drive.rated_freq_hz
            if h0 * s_max**2 <= static_m:
                raise ValueError(
                    f"pumps[{i}] ({p.name}): shut-off head {h0 * s_max**2:.1f} m at "
                    f"{p.drive.max_freq_hz:g} Hz does not exceed the static head at the alarm level "
                    f"({static_m:.1f} m = rising_main.discharge_elevation_m - levels.alarm_m): the pump "
                    f"cannot lift; check curve.shutoff_head_m or discharge_elevation_m"
                )
        return self

    # Derived values: properties, never stored state.
    @property
    def n_pumps(self) -> int:
        return len(self.pumps)

    @property
    def installed_power_kw(self) -> float:
        return float(sum(p.rated_power_kw for p in self.pumps))

    @property
    def step_s(self) -> float:
        return self.control.step_s

    @property
    def physics_dt_s(self) -> float:
        return self.control.step_s / self.control.physics_substeps

    @property
    def available(self) -> np.ndarray:
        """(n_pumps,) bool: False for a pump the station file marks out of service."""
        return np.array([p.available for p in self.pumps])

    @property
    def pump_types(self) -> np.ndarray:
        """(n_pumps,) int: pumps with the same rated power, drive and curve share a type (first seen = 0)."""
        keys: list[tuple[Any, ...]] = []
        out = []
        for p in self.pumps:
            key = (p.rated_power_kw, p.drive.model_dump_json(), p.curve.coefficients)
            if key not in keys:
                keys.append(key)
            out.append(keys.index(key))
        return np.array(out, dtype=int)

    @property
    def has_motor_limits(self) -> bool:
        return any(p.limits.any for p in self.pumps)

    @property
    def is_vfd(self) -> np.ndarray:
        """(n_pumps,) bool: True where the pump has a variable-frequency drive."""
        return np.array([p.drive.kind == "vfd" for p in self.pumps])

    def pump_columns(self, i: int) -> tuple[str, str, str]:
        """Canonical column names of pump ``i`` (0-based): power, frequency, online."""
        n = i + 1
        return f"pump{n}_power_kw", f"pump{n}_freq_hz", f"pump{n}_online"

    @property
    def canonical_columns(self) -> list[str]:
        cols = ["level_m", "inflow_m3h", "outflow_m3h"]
        for i in range(self.n_pumps):
            cols.extend(self.pump_columns(i))
        return cols


def station_from_dict(data: dict[str, Any], source: str = "<dict>") -> Station:
    """Validate a station given as a mapping; ``source`` names it in errors."""
    try:
        return Station.model_validate(data)
    except ValidationError as err:
        raise ConfigError(
            validation_message(source, "station file", err, "check its spelling against docs/glossary.md")
        ) from None


class _UniqueKeyLoader(yaml.SafeLoader):
    """``yaml.safe_load`` that refuses a key given twice in one mapping (YAML keeps the last)."""


def _unique_mapping(loader: yaml.SafeLoader, node: yaml.MappingNode, deep: bool = False) -> Any:
    seen: dict[Any, Any] = {}
    # Only the keys written in this mapping count: overriding a key merged in with "<<" is fine.
    for key_node, _ in node.value:
        if key_node.tag == "tag:yaml.org,2002:merge":
            continue
        key = loader.construct_object(key_node, deep=deep)
        if key in seen:
            raise yaml.constructor.ConstructorError(
                None,
                None,
                f"key {key!r} is given twice in one mapping (line {seen[key] + 1} and line "
                f"{key_node.start_mark.line + 1}); YAML would silently keep the last, remove one",
                key_node.start_mark,
            )
        seen[key] = key_node.start_mark.line
    return loader.construct_mapping(node, deep=deep)


_UniqueKeyLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _unique_mapping)


def _deep_merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    """``over`` on top of ``base``: mappings merge key by key, anything else (lists too) is replaced."""
    out = dict(base)
    for k, v in over.items():
        out[k] = _deep_merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def _read_station_data(p: Path, chain: tuple[Path, ...] = ()) -> dict[str, Any]:
    """A station file's mapping, with ``extends: <file>`` resolved (the named file first, then this one)."""
    if not p.is_file():
        where = f" (extends: in {chain[-1]})" if chain else ""
        raise ConfigError(f"{p}: station file not found{where}; the built-in one is stations/default.yaml")
    if p.resolve() in chain:
        raise ConfigError(f"{p}: extends itself through {' → '.join(str(c) for c in chain)}; break the loop")
    try:
        data = yaml.load(p.read_text(), Loader=_UniqueKeyLoader)  # noqa: S506 - a SafeLoader subclass
    except yaml.YAMLError as err:
        raise ConfigError(f"{p}: not valid YAML: {err}") from None
    if not isinstance(data, dict):
        raise ConfigError(
            f"{p}: expected a mapping of station fields at the top level, got {type(data).__name__}"
        )
    # Top-level keys that start with "_" hold YAML anchors (shared pump definitions) only.
    data = {k: v for k, v in data.items() if not str(k).startswith("_")}
    # A price file named relative to the station file is taken from its folder.
    series = (data.get("tariff") or {}).get("series") if isinstance(data.get("tariff"), dict) else None
    if isinstance(series, dict) and isinstance(series.get("file"), str):
        f = Path(series["file"])
        if not f.is_absolute():
            data["tariff"] = {**data["tariff"], "series": {**series, "file": str(p.parent / f)}}
    parent = data.pop("extends", None)
    if parent is None:
        return data
    if not isinstance(parent, str):
        raise ConfigError(f"{p}: extends = {parent!r}: expected the path of another station file")
    base = _read_station_data(p.parent / parent, (*chain, p.resolve()))
    return _deep_merge(base, data)


def load_station(path: str | Path) -> Station:
    """Read and validate a station file [YAML].

    ``extends: other.yaml`` (relative to this file) takes that file's fields first and lays
    this file's over them: mappings merge key by key, lists (``pumps``) are replaced whole.
    """
    p = Path(path)
    return station_from_dict(_read_station_data(p), str(p))


def default_station_path() -> Path:
    """The built-in station file shipped inside the package."""
    return Path(__file__).parent / "stations" / "default.yaml"
