"""The learned emulator: outflow, level and power models chained into one step, saved and loaded.

One control step (DIGEST §4): power set-points [kW] and level → outflow model → level
model → next level. Two outflow models (``kind``): ``"physics+gbt"`` (default) — the
station's physics identified from its history (``wetwell.emulator.identify``) plus a
monotone GBT residual on (physics outflow, level), with pump power from the identified
curves (:class:`~wetwell.emulator.power.PhysicsPowerModel`); ``"gbt"`` — the paper's pure
GBT on per-pump power and the frequency→power regression. :meth:`Emulator.advance` is that step for a batch of states; the
batched environment, the single Gymnasium environment and :class:`EmulatorPlant` all call it,
so they cannot disagree.

On disk (``MODEL_DIR``): ``outflow.lgb.txt`` (LightGBM text model), ``model.json`` (format,
station name, pump count, step, feature order, level and power coefficients),
``station.json`` (the station file the emulator was fitted for, so the environment can be
built from the folder alone) and ``emulator.json`` (the out-of-sample scores). ``model.json``
also keeps the training envelope (``wetwell.emulator.envelope``), so every run of a loaded
emulator can say which of its steps lie outside what it was trained on.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final

import lightgbm as lgb
import numpy as np
import numpy.typing as npt

from wetwell.config import Station, station_from_dict
from wetwell.emulator.envelope import Envelope
from wetwell.emulator.identify import Identified, physics_outflow_m3h
from wetwell.emulator.level import LEVEL_TERMS, LevelModel
from wetwell.emulator.outflow import (
    ACTIVE_FRAC,
    RESIDUAL_FEATURES,
    outflow_feature_names,
    outflow_features,
    residual_features,
)
from wetwell.emulator.power import POWER_TERMS, PhysicsPowerModel, PowerModel
from wetwell.emulator.trees import TreeArrays, predict_trees, tree_arrays
from wetwell.errors import ModelError

FloatArray = npt.NDArray[np.float64]

FORMAT: Final = 2
#: Formats this version reads (1: pure GBT only, before identification).
READS: Final = (1, 2)
KINDS: Final = ("physics+gbt", "gbt")
OUTFLOW_FILE: Final = "outflow.lgb.txt"
MODEL_JSON: Final = "model.json"
STATION_JSON: Final = "station.json"
SCORES_JSON: Final = "emulator.json"


@dataclass(frozen=True)
class Emulator:
    """The station learned from its data. ``trees`` is the numpy form of ``booster``."""

    station: Station
    booster: lgb.Booster
    trees: TreeArrays
    level: LevelModel
    power: PowerModel | PhysicsPowerModel
    identified: Identified | None = None
    #: What the training steps covered (``wetwell.emulator.envelope``); None for folders fitted before it.
    envelope: Envelope | None = None

    @property
    def kind(self) -> str:
        return "gbt" if self.identified is None else "physics+gbt"

    @classmethod
    def build(
        cls,
        station: Station,
        booster: lgb.Booster,
        level: LevelModel,
        power: PowerModel | PhysicsPowerModel,
        identified: Identified | None = None,
        envelope: Envelope | None = None,
    ) -> Emulator:
        n_feat = len(outflow_feature_names(station.n_pumps)) if identified is None else len(RESIDUAL_FEATURES)
        if booster.num_feature() != n_feat:
            raise ModelError(
                f"outflow model takes {booster.num_feature()} inputs, station {station.name!r} needs {n_feat} "
                f"({station.n_pumps} pumps); refit with `wetwell emulator fit`"
            )
        if (identified is None) != isinstance(power, PowerModel):
            raise ModelError(
                "a physics+gbt emulator needs the physics power model, a pure GBT the regression"
            )
        return cls(station, booster, tree_arrays(booster), level, power, identified, envelope)

    def physics_outflow_m3h(self, power_kw: npt.ArrayLike, level_m: npt.ArrayLike) -> FloatArray:
        """The identified physics' outflow [m³/h] (n,) alone; only for ``kind == "physics+gbt"``."""
        assert isinstance(self.power, PhysicsPowerModel)
        p = np.asarray(power_kw, dtype=float)
        h = np.asarray(level_m, dtype=float)
        known = self.power.known_flow(p, h)
        if known is not None and known.shape == p.shape[:-1]:
            return known
        q, _ = physics_outflow_m3h(self.power.pumps, self.power.drives, p, h)
        return q

    @property
    def rated_kw(self) -> FloatArray:
        return self.power.rated_kw

    def outflow_m3h(self, power_kw: npt.ArrayLike, level_m: npt.ArrayLike) -> FloatArray:
        """Outflow [m³/h] (n,) of power (n, n_pumps) [kW] at level (n,) [m]; 0 with every pump stopped."""
        p = np.asarray(power_kw, dtype=float)
        if self.identified is None:
            q = predict_trees(self.trees, outflow_features(p, level_m, self.rated_kw))
        else:
            q_phys = self.physics_outflow_m3h(p, level_m)
            q = q_phys + predict_trees(self.trees, residual_features(q_phys, level_m))
        return np.where(p.sum(axis=1) > 0, np.maximum(q, 0.0), 0.0)

    def advance(
        self, power_kw: npt.ArrayLike, level_m: npt.ArrayLike, inflow_m3h: npt.ArrayLike
    ) -> tuple[FloatArray, FloatArray]:
        """One control step: (outflow [m³/h], next level [m]), each (n,).

        Above ``levels.alarm_m`` the station's bypass share of the intake skips the tank; the
        next level is kept within [0, ``levels.overflow_m``] (above it the tank spills).
        """
        h = np.asarray(level_m, dtype=float)
        q_out = self.outflow_m3h(power_kw, h)
        return q_out, self.next_level_m(h, inflow_m3h, q_out)

    def next_level_m(
        self, level_m: npt.ArrayLike, inflow_m3h: npt.ArrayLike, outflow_m3h: npt.ArrayLike
    ) -> FloatArray:
        """The level model's next level [m] (inputs broadcast), with the bypass above the alarm level."""
        lv = self.station.levels
        h = np.asarray(level_m, dtype=float)
        q_in = np.asarray(inflow_m3h, dtype=float)
        q_in = np.where(h > lv.alarm_m, q_in * (1.0 - self.station.bypass.share), q_in)
        return np.clip(self.level.next_level_m(h, q_in, outflow_m3h), 0.0, lv.overflow_m)


def check_station(station: Station, meta: dict[str, Any], source: str) -> None:
    """Refuse an emulator fitted for another pump count or control step."""
    problems = []
    if meta.get("n_pumps") != station.n_pumps:
        problems.append(f"{meta.get('n_pumps')} pumps, station has {station.n_pumps}")
    if meta.get("step_s") != station.step_s:
        problems.append(f"step_s {meta.get('step_s')} s, station has {station.step_s} s")
    if problems:
        raise ModelError(
            f"{source}: emulator fitted for station {meta.get('station')!r} does not fit station "
            f"{station.name!r} ({'; '.join(problems)}); refit with `wetwell emulator fit --station ...`"
        )


def save_emulator(emulator: Emulator, model_dir: str | Path) -> Path:
    """Write the model files of ``emulator`` into ``model_dir`` (created)."""
    out = Path(model_dir)
    out.mkdir(parents=True, exist_ok=True)
    st = emulator.station
    emulator.booster.save_model(str(out / OUTFLOW_FILE))
    meta: dict[str, Any] = {
        "format": FORMAT,
        "kind": emulator.kind,
        "station": st.name,
        "n_pumps": st.n_pumps,
        "step_s": st.step_s,
        "outflow_features": outflow_feature_names(st.n_pumps)
        if emulator.identified is None
        else list(RESIDUAL_FEATURES),
        "outflow_active_frac": ACTIVE_FRAC,
        "level_terms": list(LEVEL_TERMS),
        "level_coef": emulator.level.coef.tolist(),
        "power_terms": list(POWER_TERMS),
    }
    if emulator.envelope is not None:
        meta["envelope"] = emulator.envelope.to_json()
    if isinstance(emulator.power, PowerModel):
        meta["power_coef"] = emulator.power.coef.tolist()
    else:
        meta["identified"] = emulator.identified.to_json() if emulator.identified else None
        meta["min_speed_ratio"] = emulator.power.min_speed.tolist()
    (out / MODEL_JSON).write_text(json.dumps(meta, indent=2) + "\n")
    (out / STATION_JSON).write_text(json.dumps(st.model_dump(mode="json"), indent=2) + "\n")
    return out


def load_emulator(model_dir: str | Path, station: Station | None = None) -> Emulator:
    """Read an emulator saved by :func:`save_emulator`; with ``station`` given, check that it fits.

    Without ``station`` the one saved beside the model (``station.json``) is used.
    """
    root = Path(model_dir)
    meta_path = root / MODEL_JSON
    for path in (meta_path, root / OUTFLOW_FILE, root / STATION_JSON):
        if not path.is_file():
            raise ModelError(
                f"{path}: not found; fit the emulator with `wetwell emulator fit --data DIR --out {root}`"
            )
    try:
        meta = json.loads(meta_path.read_text())
    except json.JSONDecodeError as err:
        raise ModelError(f"{meta_path}: not valid JSON ({err}); refit the emulator") from None
    if meta.get("format") not in READS:
        raise ModelError(
            f"{meta_path}: format {meta.get('format')!r}, this version reads {list(READS)}; refit the emulator"
        )
    kind = meta.get("kind", "gbt")
    if kind not in KINDS:
        raise ModelError(f"{meta_path}: kind {kind!r}, expected one of {list(KINDS)}; refit the emulator")
    saved = station_from_dict(json.loads((root / STATION_JSON).read_text()), str(root / STATION_JSON))
    st = station if station is not None else saved
    check_station(st, meta, str(meta_path))
    names = outflow_feature_names(st.n_pumps) if kind == "gbt" else list(RESIDUAL_FEATURES)
    if meta.get("outflow_features") != names or meta.get("outflow_active_frac") != ACTIVE_FRAC:
        raise ModelError(
            f"{meta_path}: outflow inputs {meta.get('outflow_features')} differ from {names}; refit"
        )
    if tuple(meta.get("level_terms", ())) != LEVEL_TERMS or tuple(meta.get("power_terms", ())) != POWER_TERMS:
        raise ModelError(f"{meta_path}: level/power terms differ from this version's; refit the emulator")
    booster = lgb.Booster(model_file=str(root / OUTFLOW_FILE))
    level = LevelModel(coef=np.asarray(meta["level_coef"], dtype=float))
    envelope = _saved_envelope(meta, root)
    if kind == "gbt":
        return Emulator.build(
            st, booster, level, PowerModel.from_coef(st, meta["power_coef"]), None, envelope
        )
    identified = Identified.from_json(meta["identified"])
    power = PhysicsPowerModel.build(identified.station(st), meta["min_speed_ratio"])
    return Emulator.build(st, booster, level, power, identified, envelope)


def _saved_envelope(meta: dict[str, Any], root: Path) -> Envelope | None:
    """The training envelope in ``model.json``, else (folders fitted before it was kept there) ``emulator.json``'s."""
    saved = meta.get("envelope")
    if saved is None and (root / SCORES_JSON).is_file():
        try:
            saved = json.loads((root / SCORES_JSON).read_text()).get("envelope")
        except json.JSONDecodeError:
            saved = None
    return Envelope.from_json(saved) if saved else None
