"""The observation layout, defined once: names, column slices, bounds, and the encoder.

A policy's input is a row of numbers; :class:`ObsLayout` says which (DIGEST §6). It is a
sequence of :class:`Feature` blocks, each a name per column, bounds, and one function that
takes the block's columns from an :class:`ObsSource` — the facts of ``n`` slots at once
(level, pumps online, intake, last set-points, forecasts). The batched emulator env, the
Gymnasium env (its ``Box`` from :attr:`ObsLayout.bounds`), the toy tank, the saved policy's
check (:meth:`ObsLayout.for_names`) and the service (:meth:`ObsLayout.encode` of a
controller's :class:`~wetwell.control.base.Observation`) all read the same object, so a new
feature is one :class:`Feature` here plus the field it reads.

The standard layout (:meth:`ObsLayout.standard`), for n pumps and forecast horizon H:

================== ============ ==========================================================
column              unit         meaning
================== ============ ==========================================================
``level_m``         [m]          tank level at the start of the step
``online1…n``       [0/1]        pump available (not in maintenance) this step
``inflow_m3h``      [m³/h]       intake of this step
``setpoint1…n``     [-]          power each pump drew last step / its rated power
``fc_qQ_kK``        [m³/h]       ``"probabilistic"``: intake forecast, quantile Q ∈ {25, 50,
                                 75}, K = 1…H steps ahead (3·H columns)
``fc_true_kK``      [m³/h]       ``"perfect"``: the actual intake K steps ahead
``tod_sin/cos``     [-]          ``clock=True``: local time of day (the tariff's zone, else
                                 UTC) on the unit circle, sin and cos of 2π·hour/24
``price_kK``        [cur./kWh]   ``price_steps=P``: the energy price of this step (K = 0) and
                                 the next P, as known then (``wetwell.tariff.prices_ahead``)
================== ============ ==========================================================

The last two are optional and come after the others, so a policy saved without them keeps
its layout (:meth:`ObsLayout.for_names` reads which are present from the names).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from functools import cached_property
from typing import TYPE_CHECKING, Final, NamedTuple

import numpy as np
import numpy.typing as npt
import pandas as pd

from wetwell.config import Station
from wetwell.errors import ConfigError, ModelError

if TYPE_CHECKING:  # the encoder reads its attributes only; no import of control/ at run time
    from wetwell.control.base import Observation

FloatArray = npt.NDArray[np.float64]

VARIANTS: Final = ("none", "probabilistic", "perfect")
QUANTILES: Final = (25, 50, 75)
#: Forecast rows per variant in ``Observation.forecast_m3h`` (q25, q50, q75; or the actual intake).
FORECAST_ROWS: Final = {"none": 0, "probabilistic": len(QUANTILES), "perfect": 1}
#: Upper bound of the flow columns [m³/h]: finite, far above any station.
FLOW_BOUND_M3H: Final = 1.0e6
#: Bound of the price columns [currency/kWh]: day-ahead prices can be negative, never near this.
PRICE_BOUND_PER_KWH: Final = 100.0
CLOCK_NAMES: Final = ("tod_sin", "tod_cos")


def forecast_names(variant: str, horizon: int) -> list[str]:
    """Names of the forecast columns of an observation variant, in order."""
    if variant == "none":
        return []
    if variant == "probabilistic":
        return [f"fc_q{q}_k{k}" for q in QUANTILES for k in range(1, horizon + 1)]
    if variant == "perfect":
        return [f"fc_true_k{k}" for k in range(1, horizon + 1)]
    raise ConfigError(f"forecasts={variant!r}: expected one of {', '.join(VARIANTS)}")


def variant_of(names: Sequence[str]) -> tuple[str, int]:
    """The forecast variant (``none``/``probabilistic``/``perfect``) and horizon of a list of names."""
    names = list(names)
    if any(n.startswith("fc_q") for n in names):
        return "probabilistic", sum(1 for n in names if n.startswith("fc_q50_"))
    if any(n.startswith("fc_true") for n in names):
        return "perfect", sum(1 for n in names if n.startswith("fc_true"))
    return "none", 0


class ObsSource(NamedTuple):
    """What observations are made of, for ``n`` slots (a NamedTuple: built every env step).

    ``level_m`` (n,) [m]; ``online`` (n, n_pumps) [0/1]; ``inflow_m3h`` (n,) [m³/h];
    ``setpoint`` (n, n_pumps) power drawn last step / rated [-]; ``forecast_m3h`` (n, F)
    [m³/h], the forecast rows flattened in the order of :func:`forecast_names`; ``hour_h``
    (n,) local hour of day [h] and ``price_per_kwh`` (n, P + 1) [currency/kWh] where the
    layout has a clock or prices.
    """

    level_m: npt.NDArray[np.floating]
    online: npt.NDArray[np.generic]
    inflow_m3h: npt.NDArray[np.floating]
    setpoint: npt.NDArray[np.floating]
    forecast_m3h: npt.NDArray[np.floating]
    hour_h: npt.NDArray[np.floating] | None = None  # (n,) local hour of day [h]
    price_per_kwh: npt.NDArray[np.floating] | None = None  # (n, P + 1) [currency/kWh]


def _clock(s: ObsSource) -> npt.NDArray[np.floating]:
    if s.hour_h is None:
        raise ConfigError("this observation layout has a clock; its source gives no hour_h")
    a = 2.0 * np.pi * np.asarray(s.hour_h, dtype=float) / 24.0
    return np.column_stack([np.sin(a), np.cos(a)])


def _prices(s: ObsSource) -> npt.NDArray[np.floating]:
    if s.price_per_kwh is None:
        raise ConfigError("this observation layout has prices; its source gives no price_per_kwh")
    return np.asarray(s.price_per_kwh)


@dataclass(frozen=True)
class Feature:
    """A block of observation columns: ``names``, bounds ``[low, high]`` and ``take(source)`` → (n, width)."""

    key: str
    names: tuple[str, ...]
    low: float
    high: float
    take: Callable[[ObsSource], npt.NDArray[np.generic]]

    @property
    def width(self) -> int:
        return len(self.names)


@dataclass(frozen=True)
class ObsLayout:
    """The observation of a station: features in order; see the module docstring."""

    features: tuple[Feature, ...]
    variant: str
    horizon: int
    rated_kw: tuple[float, ...]
    timezone: str = "UTC"

    # ------------------------------------------------------------------ build
    @classmethod
    def standard(
        cls,
        station: Station,
        variant: str,
        horizon: int,
        *,
        clock: bool = False,
        price_steps: int | None = None,
    ) -> ObsLayout:
        """DIGEST §6: level, pumps online, intake, set-points, forecasts of ``variant``; then,
        if asked, the local time of day (``clock``) and the prices now and ``price_steps`` ahead."""
        n = station.n_pumps
        fc = tuple(forecast_names(variant, horizon))
        feats = [
            Feature("level", ("level_m",), 0.0, station.levels.overflow_m, lambda s: s.level_m[:, None]),
            Feature("online", tuple(f"online{i + 1}" for i in range(n)), 0.0, 1.0, lambda s: s.online),
            Feature("inflow", ("inflow_m3h",), 0.0, FLOW_BOUND_M3H, lambda s: s.inflow_m3h[:, None]),
            Feature("setpoint", tuple(f"setpoint{i + 1}" for i in range(n)), 0.0, 1.0, lambda s: s.setpoint),
        ]
        if fc:
            feats.append(Feature("forecast", fc, 0.0, FLOW_BOUND_M3H, lambda s: s.forecast_m3h))
        if clock:
            feats.append(Feature("clock", CLOCK_NAMES, -1.0, 1.0, _clock))
        if price_steps is not None:
            if price_steps < 0:
                raise ConfigError(f"price_steps must be ≥ 0, got {price_steps}")
            if station.tariff is None:
                raise ConfigError(
                    f"an observation with prices needs a tariff: in station {station.name!r} (docs/tariffs.md)"
                )
            names = tuple(f"price_k{k}" for k in range(price_steps + 1))
            feats.append(Feature("price", names, -PRICE_BOUND_PER_KWH, PRICE_BOUND_PER_KWH, _prices))
        rated = tuple(float(p.rated_power_kw) for p in station.pumps)
        tz = station.tariff.timezone if station.tariff is not None else "UTC"
        return cls(tuple(feats), variant, horizon if fc else 0, rated, tz)

    @classmethod
    def for_names(cls, station: Station, names: Sequence[str]) -> ObsLayout:
        """The standard layout a saved policy's ``obs_names`` describe; refuses any other."""
        names = list(names)
        n_price = sum(1 for n in names if n.startswith("price_k"))
        clock = CLOCK_NAMES[0] in names
        try:
            layout = cls.standard(
                station, *variant_of(names), clock=clock, price_steps=n_price - 1 if n_price else None
            )
        except ConfigError as err:
            raise ModelError(
                f"the policy's observation layout does not fit station {station.name!r}: {err}"
            ) from None
        if layout.names != tuple(names):
            raise ModelError(
                f"the policy's observation layout ({len(names)} columns, starting {list(names)[:3]}) is not "
                f"the standard layout of station {station.name!r} ({layout.obs_dim} columns); "
                "retrain it with `wetwell train` for this station"
            )
        return layout

    def with_feature(self, feature: Feature) -> ObsLayout:
        """This layout with ``feature`` appended."""
        if feature.key in self.slices:
            raise ConfigError(f"the observation already has a feature {feature.key!r}")
        return replace(self, features=(*self.features, feature))

    # ------------------------------------------------------------------ read
    @property
    def names(self) -> tuple[str, ...]:
        return tuple(n for f in self.features for n in f.names)

    @property
    def obs_dim(self) -> int:
        return sum(f.width for f in self.features)

    @property
    def slices(self) -> dict[str, slice]:
        """Columns of each feature, by key (``level``, ``online``, ``inflow``, ``setpoint``, ``forecast``)."""
        out, a = {}, 0
        for f in self.features:
            out[f.key] = slice(a, a + f.width)
            a += f.width
        return out

    @property
    def bounds(self) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.float32]]:
        """(low, high) per column, float32, for a Gymnasium ``Box``."""
        low = np.concatenate([np.full(f.width, f.low, dtype=np.float32) for f in self.features])
        high = np.concatenate([np.full(f.width, f.high, dtype=np.float32) for f in self.features])
        return low, high

    # ------------------------------------------------------------------ encode
    @cached_property
    def _plan(self) -> tuple[tuple[slice, Callable[[ObsSource], npt.NDArray[np.generic]]], ...]:
        # (columns, take) per feature, computed once: fill runs every env step.
        cols = self.slices
        return tuple((cols[f.key], f.take) for f in self.features)

    def fill(self, out: npt.NDArray[np.floating], source: ObsSource) -> npt.NDArray[np.floating]:
        """Write the observation of every slot of ``source`` into ``out`` (n, obs_dim); returns ``out``."""
        for cols, take in self._plan:
            out[:, cols] = take(source)
        return out

    def encode(self, obs: Observation) -> FloatArray:
        """A controller's :class:`Observation` as this layout's vector (obs_dim,) [float64].

        ``obs.forecast_m3h`` must be (3, H) for ``"probabilistic"`` (rows q25, q50, q75) and
        (1, H) for ``"perfect"``; ``power_kw`` / rated gives the set-point columns.
        """
        rows = FORECAST_ROWS[self.variant]
        if rows:
            fc = obs.forecast_m3h
            if fc is None or np.shape(fc) != (rows, self.horizon):
                raise ConfigError(
                    f"the policy needs forecasts of shape ({rows}, {self.horizon}), "
                    f"got {None if fc is None else np.shape(fc)}"
                )
            forecast = np.asarray(fc, dtype=float).reshape(1, -1)
        else:
            forecast = np.zeros((1, 0))
        keys = self.slices
        hour = None
        if "clock" in keys:
            if obs.time_utc is None:
                raise ConfigError("the policy reads the time of day, but the observation has no time_utc")
            t = pd.Timestamp(obs.time_utc)
            local = (t.tz_localize("UTC") if t.tzinfo is None else t).tz_convert(self.timezone)
            hour = np.array([local.hour + local.minute / 60.0 + local.second / 3600.0])
        prices = None
        if "price" in keys:
            width = keys["price"].stop - keys["price"].start
            if obs.price_per_kwh is None or np.shape(obs.price_per_kwh) != (width,):
                raise ConfigError(
                    f"the policy reads {width} prices (now and {width - 1} ahead), got "
                    f"{None if obs.price_per_kwh is None else np.shape(obs.price_per_kwh)}"
                )
            prices = np.asarray(obs.price_per_kwh, dtype=float)[None, :]
        source = ObsSource(
            level_m=np.array([obs.level_m], dtype=float),
            online=np.asarray(obs.online, dtype=float)[None, :],
            inflow_m3h=np.array([obs.inflow_m3h], dtype=float),
            setpoint=(np.asarray(obs.power_kw, dtype=float) / np.asarray(self.rated_kw))[None, :],
            forecast_m3h=forecast,
            hour_h=hour,
            price_per_kwh=prices,
        )
        return self.fill(np.empty((1, self.obs_dim)), source)[0]
