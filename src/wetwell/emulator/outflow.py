"""The outflow model: pump power set-points and tank level → outflow, monotone GBT (DIGEST §4).

Inputs per sample (column order of :func:`outflow_feature_names`): each pump's power
set-point [kW], whether it is active [0/1], how many are active [-], total power [kW] and the
tank level [m]. Output: outflow [m³/h]. Fitted with LightGBM on the 4-min view, which holds
no record above the alarm level (the bypass makes those wrong).

Outflow must not fall when any pump's power or the level rises: otherwise a learning agent
finds the pocket where less power lifts more water. Every input is a non-decreasing
function of each pump's power (active = power above 1 % of rated), so constraining the
trees to be non-decreasing in *every* input (``monotone_constraints`` = +1) makes the model
non-decreasing in each pump's power and in the level. The trees are shallow (depth 3,
8 leaves) for the same reason the paper gives: a small model has no room for pockets.
"""

from __future__ import annotations

from typing import Any, Final

import lightgbm as lgb
import numpy as np
import numpy.typing as npt

from wetwell.config import Station

FloatArray = npt.NDArray[np.float64]

#: A pump counts as active above this share of its rated power [-] (SCADA noise on a
#: stopped pump is well below it: 0.5 kW of 110 kW in the virtual station).
ACTIVE_FRAC: Final = 0.01

#: Our defaults, chosen on the virtual station (docs/emulator.md): shallow trees, few leaves.
DEFAULT_PARAMS: Final[dict[str, Any]] = {
    "objective": "regression",
    "learning_rate": 0.15,
    "num_leaves": 8,
    "max_depth": 3,
    "min_data_in_leaf": 40,
    "lambda_l2": 1.0,
    "monotone_constraints_method": "intermediate",
    "num_threads": 1,
    "deterministic": True,
    "force_row_wise": True,
    "verbose": -1,
    "seed": 0,
}
DEFAULT_ROUNDS: Final = 100


def outflow_feature_names(n_pumps: int) -> list[str]:
    """Column names of the outflow model's inputs, in order."""
    return [
        *(f"pump{i + 1}_power_kw" for i in range(n_pumps)),
        *(f"pump{i + 1}_active" for i in range(n_pumps)),
        "n_active",
        "total_power_kw",
        "level_m",
    ]


def outflow_features(power_kw: npt.ArrayLike, level_m: npt.ArrayLike, rated_kw: npt.ArrayLike) -> FloatArray:
    """The model's input matrix (n, 2·n_pumps + 3) from power (n, n_pumps) [kW] and level (n,) [m]."""
    p = np.asarray(power_kw, dtype=np.float64)
    active = (p > ACTIVE_FRAC * np.asarray(rated_kw, dtype=np.float64)).astype(np.float64)
    n_act = active.sum(axis=1, keepdims=True)
    total = p.sum(axis=1, keepdims=True)
    h = np.asarray(level_m, dtype=np.float64).reshape(-1, 1)
    return np.concatenate([p, active, n_act, total, h], axis=1)


#: The residual model's inputs (``kind = "physics+gbt"``): the identified physics' outflow and the level.
RESIDUAL_FEATURES: Final = ("physics_outflow_m3h", "level_m")


def residual_features(physics_outflow_m3h: npt.ArrayLike, level_m: npt.ArrayLike) -> FloatArray:
    """Inputs (n, 2) of the residual GBT: physics outflow [m³/h] and level [m].

    Both monotone inputs: physics + a residual non-decreasing in the physics' own outflow and
    the level is non-decreasing in every pump's power. The residual sees no pump identity, so
    a combination that never ran together gets the physics' answer plus the residual learned
    at the same flow; above the largest training flow the trees hold their last value, a
    constant offset on a curve that keeps rising with the physics.
    """
    q = np.asarray(physics_outflow_m3h, dtype=np.float64).reshape(-1, 1)
    h = np.asarray(level_m, dtype=np.float64).reshape(-1, 1)
    return np.concatenate([q, h], axis=1)


def adapted_params(n_rows: int) -> dict[str, Any]:
    """Tree sizes for ``n_rows`` training rows: leaves of at least ~1 % of the rows (5–40), ≤ 8 leaves.

    On 800 rows that is 8 rows a leaf (not 40, let alone the 500 a default would ask), so a
    small history still gets trees that split; on tens of thousands the defaults stand.
    """
    min_leaf = int(np.clip(n_rows // 100, 5, DEFAULT_PARAMS["min_data_in_leaf"]))
    leaves = int(np.clip(n_rows // (4 * min_leaf), 2, DEFAULT_PARAMS["num_leaves"]))
    return {"min_data_in_leaf": min_leaf, "num_leaves": leaves, "min_data_in_bin": min(3, min_leaf)}


def one_leaf(booster: lgb.Booster) -> bool:
    """True when every tree of ``booster`` is a single leaf: the model is a constant."""
    trees = booster.dump_model()["tree_info"]
    return all(t["num_leaves"] <= 1 for t in trees)


def fit_outflow(
    x: FloatArray,
    outflow_m3h: FloatArray,
    params: dict[str, Any] | None = None,
    rounds: int = DEFAULT_ROUNDS,
) -> lgb.Booster:
    """Fit the monotone GBT on inputs ``x`` and target [m³/h]; tree sizes adapted to the rows (:func:`adapted_params`)."""
    p = {**DEFAULT_PARAMS, **adapted_params(len(x)), **(params or {})}
    p["monotone_constraints"] = [1] * x.shape[1]
    data = lgb.Dataset(
        x,
        label=outflow_m3h,
        params={"verbose": -1, "min_data_in_bin": p["min_data_in_bin"]},
        free_raw_data=True,
    )
    return lgb.train(p, data, num_boost_round=rounds)


def monotonicity_violations(
    predict: Any,
    station: Station,
    backgrounds_kw: FloatArray,
    level_grid_m: FloatArray,
    n_power: int = 41,
    tol_m3h: float = 1e-9,
    rel_tol: float = 0.0,
) -> dict[str, int]:
    """Count falls of predicted outflow on a dense grid of power × level.

    For every background configuration (rows of ``backgrounds_kw``, (m, n_pumps) [kW]) and
    every pump, the pump's power sweeps 0 … rated in ``n_power`` steps at every level of
    ``level_grid_m``; ``predict`` maps (power_kw, level_m) to outflow [m³/h]. Returns the
    number of neighbouring grid points where outflow falls by more than ``tol_m3h`` as power
    rises (``"power"``) and as level rises (``"level"``), and the points checked. ``rel_tol``
    adds a tolerance relative to the outflow (the physics' inverted power loop is exact to
    ~1e-4 of the speed).
    """
    rated = np.array([p.rated_power_kw for p in station.pumps])
    sweep = np.linspace(0.0, 1.0, n_power)
    levels = np.asarray(level_grid_m, dtype=np.float64)
    n_l = levels.size
    bad_power = bad_level = checked = 0
    for i in range(station.n_pumps):
        # (m backgrounds, n_power, n_levels, n_pumps)
        p = np.broadcast_to(
            backgrounds_kw[:, None, None, :], (len(backgrounds_kw), n_power, n_l, len(rated))
        ).copy()
        p[..., i] = (sweep * rated[i])[None, :, None]
        h = np.broadcast_to(levels[None, None, :], p.shape[:3])
        q = np.asarray(predict(p.reshape(-1, len(rated)), h.ravel())).reshape(p.shape[:3])
        tol = tol_m3h + rel_tol * np.abs(q)
        bad_power += int(np.count_nonzero(np.diff(q, axis=1) < -tol[:, 1:]))
        bad_level += int(np.count_nonzero(np.diff(q, axis=2) < -tol[:, :, 1:]))
        checked += q.size
    return {"power": bad_power, "level": bad_level, "points": checked}
