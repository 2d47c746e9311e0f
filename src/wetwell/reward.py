"""The reward, defined once: its weights, its band, its start price and a slot for an energy price.

DIGEST §6: r = c1·r_level + c2·r_power, with r_level = R+ when the level reached by the step
lies in the band [``levels.band_low_m``, ``levels.band_high_m``] (:func:`wetwell.alarm.in_band`),
else R−, and r_power = −ΣP / P_installed (P the power each pump draws [kW], P_installed =
``station.installed_power_kw``). Paper values: R+ = 3, R− = −600, c1 = 1, c2 = 0.4 (Appendix B).
Ours, both 0 in the paper: ``start_cost`` per pump that starts (draws power after a step
without), and ``c_price`` × price [per kWh] × energy [kWh] once a price of energy is given.

``objective`` chooses what the power term weighs: ``energy`` (the paper's, above) or ``cost``
— r_power = −ΣP / P_installed × price / price_ref, the step's energy priced at the tariff
relative to its mean price ``price_ref_per_kwh`` (:func:`reference_price`), so a constant
price gives the paper's term back and ``c2`` keeps its meaning. ``cost`` needs the step's
price in :class:`StepOutcome` and a station with a ``tariff:``.

* :class:`RewardWeights` — the numbers a training config sets (``reward:`` of a PPO config);
* :class:`Reward` — the weights bound to a station's band and installed power: a frozen
  callable every environment takes, that training records beside the policy
  (``policy/reward.json``) and the service reads back (:func:`load_reward`) to log the
  reward the policy learned;
* :class:`StepOutcome` — what one step did, the reward's only input, so a new term needs
  only a new field here and a new entry in :meth:`Reward.terms`.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Literal, NamedTuple

import numpy as np
import numpy.typing as npt
import pandas as pd
from pydantic import BaseModel, ConfigDict, Field

from wetwell.alarm import in_band
from wetwell.config import Station
from wetwell.errors import ConfigError, ModelError
from wetwell.tariff import PriceBook

FloatArray = npt.NDArray[np.float64]

#: The file training writes beside ``policy.npz`` / ``policy.json``.
REWARD_JSON = "reward.json"


class RewardWeights(BaseModel):
    """The reward's weights (DIGEST §6, Appendix B); the ``reward:`` block of a training config."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    r_plus: float = Field(3.0, description="R+: level reward inside the band [-]")
    r_minus: float = Field(-600.0, description="R−: level reward outside the band [-]")
    c1: float = Field(1.0, ge=0, description="weight of the level term")
    c2: float = Field(0.4, ge=0, description="weight of the power term")
    start_cost: float = Field(
        0.0, ge=0, description="*ours*: subtracted per pump start (a pump drawing power that drew none) [-]"
    )
    c_price: float = Field(
        0.0, ge=0, description="*ours*: weight of price × energy, when the step has a price of energy [-]"
    )
    objective: Literal["energy", "cost"] = Field(
        "energy", description="*ours*: the power term weighs energy (the paper) or its cost at the tariff"
    )


class StepOutcome(NamedTuple):
    """What one step did, for ``n`` slots at once (a NamedTuple: built every env step).

    ``level_m`` (n,) the level reached [m]; ``total_power_kw`` (n,) the power all pumps drew
    over the step [kW]; ``started`` (n,) pumps that started this step [count] (None: not
    counted); ``energy_kwh`` (n,) [kWh] and ``price_per_kwh`` (n,) the price of that energy
    (None: no price, the price term is 0).
    """

    level_m: FloatArray
    total_power_kw: FloatArray
    started: npt.NDArray[np.integer] | None = None
    energy_kwh: FloatArray | None = None
    price_per_kwh: FloatArray | None = None


@dataclass(frozen=True)
class Reward:
    """The reward of a station: ``reward(outcome)`` → (n,) [paper units]; see the module docstring."""

    weights: RewardWeights
    band_low_m: float
    band_high_m: float
    installed_power_kw: float
    price_ref_per_kwh: float | None = None

    @classmethod
    def for_station(cls, station: Station, weights: RewardWeights | dict[str, Any] | None = None) -> Reward:
        """The reward with ``weights`` (default: the paper's) on ``station``'s band and installed power."""
        w = weights if isinstance(weights, RewardWeights) else RewardWeights.model_validate(weights or {})
        lv = station.levels
        ref = None
        if w.objective == "cost":
            if station.tariff is None:
                raise ConfigError(
                    f"reward.objective = 'cost' but station {station.name!r} has no tariff:; add one to the "
                    "station file (docs/tariffs.md) or use objective: energy"
                )
            ref = reference_price(station)
        return cls(w, float(lv.band_low_m), float(lv.band_high_m), float(station.installed_power_kw), ref)

    def terms(self, step: StepOutcome) -> dict[str, FloatArray]:
        """Each weighted term of the reward, (n,) each; the reward is their sum."""
        w = self.weights
        power = -np.asarray(step.total_power_kw) / self.installed_power_kw
        if w.objective == "cost":
            if step.price_per_kwh is None or self.price_ref_per_kwh is None:
                raise ModelError(
                    "reward.objective = 'cost' needs the step's energy price (StepOutcome.price_per_kwh) "
                    "and the tariff's reference price; this environment provides none"
                )
            power = power * np.asarray(step.price_per_kwh) / self.price_ref_per_kwh
        out = {
            "level": w.c1 * np.where(in_band(step.level_m, self), w.r_plus, w.r_minus),
            "power": w.c2 * power,
        }
        if w.start_cost and step.started is not None:
            out["start"] = -w.start_cost * np.asarray(step.started, dtype=float)
        if w.c_price and step.price_per_kwh is not None and step.energy_kwh is not None:
            out["price"] = -w.c_price * np.asarray(step.price_per_kwh) * np.asarray(step.energy_kwh)
        return out

    def __call__(self, step: StepOutcome) -> FloatArray:
        terms = iter(self.terms(step).values())
        total = next(terms) + next(terms)  # level + power: a new array, safe to add into
        for t in terms:
            total += t
        return np.asarray(total, dtype=np.float64)

    def in_band(self, level_m: npt.ArrayLike) -> npt.NDArray[np.bool_]:
        """Where the level [m] earns R+ (the band this reward was built with)."""
        return in_band(level_m, self)

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["weights"] = self.weights.model_dump()
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Reward:
        ref = d.get("price_ref_per_kwh")  # absent in reward.json files written before prices
        return cls(
            RewardWeights.model_validate(d["weights"]),
            float(d["band_low_m"]),
            float(d["band_high_m"]),
            float(d["installed_power_kw"]),
            None if ref is None else float(ref),
        )


def reference_price(station: Station) -> float:
    """The tariff's mean price [currency/kWh]: a series' mean, or a table's over one year of hours (2024)."""
    tariff = station.tariff
    if tariff is None:
        raise ConfigError(f"station {station.name!r} has no tariff: to take a reference price from")
    book = PriceBook.of(tariff)
    if book.series is not None:
        ref = float(book.series.mean())
    else:
        hours = pd.date_range("2024-01-01", "2025-01-01", freq="1h", inclusive="left", tz=tariff.timezone)
        ref = float(book.price_at(hours).mean())
    if not ref > 0:
        raise ConfigError(
            f"station {station.name!r}: the tariff's mean price is {ref:g}; objective: cost needs a positive one"
        )
    return ref


def started_pumps(power_kw: npt.ArrayLike, prev_power_kw: npt.ArrayLike) -> npt.NDArray[np.int64]:
    """Pumps that draw power now and drew none the step before, per slot (n,) [count]."""
    return np.asarray(((np.asarray(power_kw) > 0) & (np.asarray(prev_power_kw) <= 0)).sum(axis=-1))


def save_reward(policy_dir: str | Path, reward: Reward) -> Path:
    """Write ``reward.json`` into a policy folder (training does, beside the weights)."""
    path = Path(policy_dir) / REWARD_JSON
    path.write_text(json.dumps(reward.to_dict(), indent=2) + "\n")
    return path


def load_reward(policy_dir: str | Path, station: Station) -> Reward:
    """The reward a saved policy was trained with.

    ``reward.json`` when training wrote one; else the weights in ``policy.json``'s training
    config on ``station``'s band (policies trained before ``reward.json`` existed).
    """
    d = Path(policy_dir)
    if (d / "policy").is_dir():
        d = d / "policy"
    path = d / REWARD_JSON
    try:
        if path.is_file():
            return Reward.from_dict(json.loads(path.read_text()))
        config = json.loads((d / "policy.json").read_text()).get("config", {})
        return Reward.for_station(station, config.get("reward"))
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise ModelError(f"{path}: cannot read the policy's reward ({err}); re-run `wetwell train`") from None
