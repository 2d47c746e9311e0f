"""The trained policy as a self-contained artifact, and a controller that runs it.

A policy folder holds two files and needs neither torch nor the trainer to run:

* ``policy.npz`` — the policy network's weights (``pi_w0, pi_b0, …, pi_out_w, pi_out_b``) and the
  observation normalisation (``obs_mean``, ``obs_std``);
* ``policy.json`` — ``format``, ``station`` (name, n_pumps, step_s), ``obs_names`` (the observation
  layout, one name per input column), ``forecast`` (the forecast rows the policy reads, see
  :class:`ForecastSpec`; absent for a policy without forecasts), ``act_dim``, the network's
  layout — ``hidden`` (the policy network's widths), ``hidden_vf`` (the value network's, kept
  for resuming) and ``activation`` (``relu`` or ``tanh``) — ``obs_clip`` and the training ``config``.

Format 2 records the activation. Format 1 (before it) is read as what it was: ReLU networks
with one width list for both; any other format is refused with a message.

``forecast`` is the forecaster → policy contract: which quantiles, how many lead steps, at which
step. A service selects exactly those rows from its forecaster's output (the forecaster may
issue more quantiles or a longer horizon) and refuses, before connecting, a forecaster that
cannot supply them. A policy written before the field existed gets it from ``obs_names``
(``fc_q25_k1 … fc_q75_k20``: quantiles 0.25/0.5/0.75, 20 leads, the station's step).

:func:`load_policy` refuses a policy for a station or observation layout it was not trained
for, with a :class:`~wetwell.errors.ModelError` that says what differs. The forward pass is
numpy: one observation takes a few tens of microseconds.
"""

from __future__ import annotations

import json
import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from wetwell.config import Station
from wetwell.control.base import Observation, PumpCommand
from wetwell.control.ppo.distribution import beta_mean, beta_params
from wetwell.control.ppo.network import ACTIVATIONS, Activation, normalize_obs, policy_forward
from wetwell.errors import ModelError

POLICY_FORMAT = 2
READABLE_FORMATS = (1, 2)
_WEIGHTS, _META = "policy.npz", "policy.json"

Array = npt.NDArray[np.floating]

_FC_QUANTILE = re.compile(r"^fc_q(\d+)_k(\d+)$")
_FC_TRUE = re.compile(r"^fc_true_k(\d+)$")


@dataclass(frozen=True)
class ForecastSpec:
    """The intake forecasts a policy reads: ``kind``, quantiles, leads 1…``horizon``, ``step_s``.

    ``kind`` is ``"quantiles"`` (rows = ``quantiles`` in that order, each over leads 1…H, as
    ``Observation.forecast_m3h`` of shape (len(quantiles), H)) or ``"perfect"`` (one row, the
    recorded intake: only a simulation can supply it).
    """

    kind: str
    quantiles: tuple[float, ...]
    horizon: int
    step_s: float

    @property
    def shape(self) -> tuple[int, int]:
        return (len(self.quantiles) if self.kind == "quantiles" else 1, self.horizon)

    def describe(self) -> str:
        if self.kind == "perfect":
            return f"perfect forecasts (the recorded intake), {self.horizon} leads at {self.step_s:g} s"
        qs = "/".join(f"q{round(q * 100):02d}" for q in self.quantiles)
        return f"quantiles {qs}, {self.horizon} leads at {self.step_s:g} s"

    def to_dict(self) -> dict[str, Any]:
        return {
            "kind": self.kind,
            "quantiles": list(self.quantiles),
            "horizon": self.horizon,
            "step_s": self.step_s,
        }

    @classmethod
    def from_dict(cls, doc: Mapping[str, Any]) -> ForecastSpec:
        return cls(
            kind=str(doc["kind"]),
            quantiles=tuple(float(q) for q in doc.get("quantiles", ())),
            horizon=int(doc["horizon"]),
            step_s=float(doc["step_s"]),
        )


def forecast_spec_from_obs_names(obs_names: Sequence[str], step_s: float) -> ForecastSpec | None:
    """The forecast rows an observation layout reads (``fc_qQ_kK`` or ``fc_true_kK``), or None.

    Quantiles keep their order of first appearance (the layout is row-major: all leads of
    one quantile, then the next). Raises :class:`ModelError` when the leads are not 1…H for
    every quantile.
    """
    quantiles: dict[int, list[int]] = {}
    true_leads: list[int] = []
    for name in obs_names:
        m = _FC_QUANTILE.match(str(name))
        if m:
            quantiles.setdefault(int(m.group(1)), []).append(int(m.group(2)))
            continue
        t = _FC_TRUE.match(str(name))
        if t:
            true_leads.append(int(t.group(1)))
    if not quantiles and not true_leads:
        return None
    leads = list(quantiles.values()) + ([true_leads] if true_leads else [])
    horizon = len(leads[0])
    if any(sorted(ls) != list(range(1, horizon + 1)) for ls in leads):
        raise ModelError(
            f"forecast columns of the policy do not cover leads 1…H alike for every row: "
            f"{ {q: (min(ls), max(ls), len(ls)) for q, ls in quantiles.items()} }; re-export the policy"
        )
    if true_leads:
        return ForecastSpec("perfect", (), horizon, float(step_s))
    return ForecastSpec("quantiles", tuple(q / 100.0 for q in quantiles), horizon, float(step_s))


@dataclass(frozen=True)
class PolicyMeta:
    """What a policy was trained for (``policy.json``)."""

    station_name: str
    n_pumps: int
    step_s: float
    obs_names: tuple[str, ...]
    hidden: tuple[int, ...]
    obs_clip: float
    config: dict[str, Any] = field(default_factory=dict)
    activation: Activation = "relu"
    hidden_vf: tuple[int, ...] | None = None  # the value network's widths (None: ``hidden``)

    @property
    def obs_dim(self) -> int:
        return len(self.obs_names)

    @property
    def forecast(self) -> ForecastSpec | None:
        """The forecast rows the policy reads (from ``obs_names`` and the station step)."""
        return forecast_spec_from_obs_names(self.obs_names, self.step_s)


class PPOPolicy:
    """The deterministic Beta policy: observation → mean set-point per pump in [0, 1]."""

    def __init__(self, weights: dict[str, Array], obs_mean: Array, obs_std: Array, meta: PolicyMeta):
        self.weights, self.obs_mean, self.obs_std, self.meta = weights, obs_mean, obs_std, meta

    def beta_params(self, obs: Array) -> tuple[Array, Array]:
        """(α, β), each (n, n_pumps), for raw observations (n, obs_dim)."""
        x = normalize_obs(np.atleast_2d(obs), self.obs_mean, self.obs_std, self.meta.obs_clip)
        return beta_params(policy_forward(self.weights, x, self.meta.activation))

    def act(self, obs: Array) -> Array:
        """Mean action α/(α+β) [-]: (n, n_pumps) for (n, obs_dim), or (n_pumps,) for (obs_dim,)."""
        a = beta_mean(*self.beta_params(obs))
        return a[0] if np.ndim(obs) == 1 else a

    __call__ = act

    def check_fits(self, station: Station | None = None, obs_names: Sequence[str] | None = None) -> None:
        """Raise :class:`ModelError` if the station or observation layout differ from training."""
        m = self.meta
        if station is not None:
            trained = (m.station_name, m.n_pumps, m.step_s)
            given = (station.name, station.n_pumps, station.step_s)
            if trained != given:
                raise ModelError(
                    f"policy trained for station {m.station_name!r} ({m.n_pumps} pumps, step {m.step_s} s) "
                    f"cannot drive station {station.name!r} ({station.n_pumps} pumps, step {station.step_s} s); "
                    "train a policy for this station with `wetwell train`"
                )
        if obs_names is not None and tuple(obs_names) != m.obs_names:
            names = tuple(obs_names)
            diff = [
                f"column {i}: trained {a!r}, given {b!r}"
                for i, (a, b) in enumerate(zip(m.obs_names, names, strict=False))
                if a != b
            ][:3]
            raise ModelError(
                f"observation layout does not match the policy: trained on {m.obs_dim} columns, given "
                f"{len(names)}; {'; '.join(diff) or 'one is a prefix of the other'}. Use the same "
                "forecast setting (none/probabilistic/perfect) and station the policy was trained with"
            )


def save_policy(
    out_dir: str | Path, weights: Mapping[str, Array], obs_mean: Array, obs_std: Array, meta: PolicyMeta
) -> Path:
    """Write ``policy.npz`` and ``policy.json`` into ``out_dir``; returns the folder."""
    d = Path(out_dir)
    d.mkdir(parents=True, exist_ok=True)
    arrays: dict[str, Any] = {k: np.asarray(v) for k, v in weights.items()}
    np.savez(d / _WEIGHTS, obs_mean=obs_mean, obs_std=obs_std, **arrays)
    doc = {
        "format": POLICY_FORMAT,
        "station": {"name": meta.station_name, "n_pumps": meta.n_pumps, "step_s": meta.step_s},
        "obs_names": list(meta.obs_names),
        "forecast": None if meta.forecast is None else meta.forecast.to_dict(),
        "act_dim": meta.n_pumps,
        "hidden": list(meta.hidden),
        "hidden_vf": list(meta.hidden_vf or meta.hidden),
        "activation": meta.activation,
        "obs_clip": meta.obs_clip,
        "config": meta.config,
    }
    (d / _META).write_text(json.dumps(doc, indent=2))
    return d


def load_policy(
    path: str | Path, station: Station | None = None, obs_names: Sequence[str] | None = None
) -> PPOPolicy:
    """Read a policy folder; with ``station``/``obs_names`` given, refuse one that does not fit."""
    d = Path(path)
    if not (d / _META).is_file() or not (d / _WEIGHTS).is_file():
        raise ModelError(
            f"{d}: not a policy folder (needs {_META} and {_WEIGHTS}); give the policy/ folder of a training run"
        )
    try:
        doc = json.loads((d / _META).read_text())
        fmt = doc["format"]
        if fmt not in READABLE_FORMATS:
            raise ModelError(
                f"{d / _META}: policy format {fmt!r}; this wetwell reads formats "
                f"{', '.join(map(str, READABLE_FORMATS))} — use the wetwell that trained it, or re-train"
            )
        activation = doc["activation"] if fmt >= 2 else "relu"  # format 1: ReLU networks only
        if activation not in ACTIVATIONS:
            raise ModelError(
                f"{d / _META}: activation {activation!r}; this wetwell runs {', '.join(ACTIVATIONS)}"
            )
        meta = PolicyMeta(
            station_name=doc["station"]["name"],
            n_pumps=int(doc["station"]["n_pumps"]),
            step_s=float(doc["station"]["step_s"]),
            obs_names=tuple(doc["obs_names"]),
            hidden=tuple(int(h) for h in doc["hidden"]),
            obs_clip=float(doc["obs_clip"]),
            config=dict(doc.get("config", {})),
            activation=activation,
            hidden_vf=tuple(int(h) for h in doc["hidden_vf"]) if fmt >= 2 else None,
        )
    except (KeyError, TypeError, ValueError) as err:
        raise ModelError(
            f"{d / _META}: malformed policy description ({err!r}); re-export the policy"
        ) from None
    recorded = doc.get("forecast")
    if recorded is not None:  # written since the field exists: it must agree with the layout
        try:
            spec = ForecastSpec.from_dict(recorded)
        except (KeyError, TypeError, ValueError) as err:
            raise ModelError(f"{d / _META}: malformed 'forecast' ({err!r}); re-export the policy") from None
        if spec != meta.forecast:
            inferred = "none" if meta.forecast is None else meta.forecast.describe()
            raise ModelError(
                f"{d / _META}: 'forecast' says {spec.describe()} but obs_names read {inferred}; "
                "the file was edited or comes from another run"
            )
    with np.load(d / _WEIGHTS) as z:
        arrays = {k: z[k] for k in z.files}
    obs_mean, obs_std = arrays.pop("obs_mean"), arrays.pop("obs_std")
    w0 = arrays.get("pi_w0")
    out_w = arrays.get("pi_out_w")
    widths = [arrays[f"pi_w{k}"].shape[1] for k in range(len(meta.hidden)) if f"pi_w{k}" in arrays]
    if (
        w0 is None
        or out_w is None
        or w0.shape[0] != meta.obs_dim
        or out_w.shape[1] != 2 * meta.n_pumps
        or tuple(widths) != meta.hidden
    ):
        raise ModelError(
            f"{d / _WEIGHTS}: weights do not match {_META} (expected {meta.obs_dim} inputs, hidden "
            f"{list(meta.hidden)} and {2 * meta.n_pumps} outputs); the two files come from different runs"
        )
    policy = PPOPolicy(arrays, obs_mean, obs_std, meta)
    policy.check_fits(station, obs_names)
    return policy


class PolicyController:
    """A saved policy behind the :class:`~wetwell.control.base.Controller` protocol.

    ``encode`` turns an :class:`Observation` into the policy's observation vector (obs_dim,);
    it belongs to the environment that defined the layout (the emulator's encoder), so the
    controller and the training environment can never disagree on it.
    """

    def __init__(self, policy: PPOPolicy, encode: Callable[[Observation], Array], obs_names: Sequence[str]):
        policy.check_fits(obs_names=obs_names)
        self.policy, self.encode = policy, encode

    def reset(self, station: Station) -> None:
        self.policy.check_fits(station=station)

    def act(self, obs: Observation) -> PumpCommand:
        a = self.policy.act(np.asarray(self.encode(obs), dtype=np.float64))
        return PumpCommand(power_frac=np.asarray(a, dtype=np.float64) * obs.online)


def policy_folder(path: str | Path) -> Path:
    """A policy folder given as itself or as the training run folder that holds it (``policy/``)."""
    p = Path(path)
    return p / "policy" if (p / "policy").is_dir() else p


def load_policy_controller(path: str | Path, station: Station) -> PolicyController:
    """A saved policy (its folder, or the run folder holding ``policy/``) as a :class:`Controller`.

    The controller encodes each :class:`Observation` with the one observation layout
    (:class:`wetwell.observation.ObsLayout`) its ``obs_names`` describe, the layout the
    environments trained it on; a policy for another station or layout is refused by
    :func:`load_policy`. A policy that reads prices (``price_k0 … price_kP``, ``wetwell train
    --price-steps P``) takes the first P + 1 of the observation's ``price_per_kwh``; where the
    caller gives fewer (the service gives as many as its forecast's horizon), they are read
    from the station's tariff as published at ``time_utc`` (:func:`wetwell.tariff.prices_ahead`,
    the rule every caller uses).
    """
    from wetwell.observation import ObsLayout

    policy = load_policy(policy_folder(path), station=station)
    layout = ObsLayout.for_names(station, policy.meta.obs_names)
    encode: Callable[[Observation], Array] = layout.encode
    cols = layout.slices.get("price")
    if cols is not None and station.tariff is not None:
        encode = _with_prices(layout.encode, station, cols.stop - cols.start)
    return PolicyController(policy, encode, layout.names)


def _with_prices(
    encode: Callable[[Observation], Array], station: Station, width: int
) -> Callable[[Observation], Array]:
    """``encode`` fed exactly ``width`` prices: this step's and the next ``width − 1`` (see above)."""
    from wetwell.tariff import PriceBook, prices_ahead

    book = PriceBook.of(station.tariff) if station.tariff is not None else None

    def fed(obs: Observation) -> Array:
        have = None if obs.price_per_kwh is None else np.asarray(obs.price_per_kwh, dtype=float)
        if have is not None and have.shape[0] >= width:
            prices = have[:width]
        elif obs.time_utc is not None and book is not None:
            prices = prices_ahead(book, obs.time_utc, station.step_s, width - 1)[0]
        else:
            return encode(obs)  # the layout's own error names what is missing
        return encode(replace(obs, price_per_kwh=prices))

    return fed
