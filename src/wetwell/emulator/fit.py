"""Fitting the emulator from an ingest folder, scoring it out of sample, writing ``MODEL_DIR``.

Held-out part: the ingest's split, whatever its method. Every model — the identified
physics, the outflow GBT (residual or pure), the power and level models — is fitted on the
training episodes (the 4-min view rows inside them), and every score is on the test
episodes (the view rows inside those). The saved emulator is the one fitted on the training
part, so the test episodes the controller is evaluated on stay unseen by it too. With
``train_max_flow_m3h`` the training steps above that intake or outflow are left out too.

Scores (``MODEL_DIR/emulator.json``): ``outflow_mae_m3h``, ``outflow_rmse_m3h``,
``outflow_nmae`` (MAE / max intake of the test period), ``level_mae_cm``, ``level_rmse_cm``
(one step ahead from the recorded state, transitions below the alarm level),
``level_mae_cm_20_steps``, ``level_rmse_cm_20_steps`` (the level model alone, 20 steps open
loop from the recorded level, driven by the recorded flows, windows below the alarm level —
one-step scores cannot tell an attenuated tank from the true one, these can), the same for
persistence (``..._persistence``), ``level_method``, ``level_net_inflow_slope`` beside its
physics value ``level_net_inflow_slope_physics`` (step_s / 3600 / plan area), power-model MAE,
monotonicity violations on a dense grid, ``rules_vs_record`` and ``open_loop_drift``; for
physics+gbt ``identified`` and ``physics_only``; ``outflow_nmae_above_train_max`` (test rows
above the largest training outflow), ``envelope``, ``outside_envelope``, ``min_freq_hz``,
``compare`` (the other kind on the same split) and ``fitness``.
Figures: ``outflow_vs_power.png``, outflow against total power at four tank levels;
``identify_residuals.png``; and ``identified.yaml``, the identified station-file section.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import pandas as pd

from wetwell.config import Station
from wetwell.data.episodes import load_episodes, load_view
from wetwell.emulator.checks import fitness, open_loop_drift, rules_vs_record
from wetwell.emulator.envelope import Envelope
from wetwell.emulator.episodes import load_bank
from wetwell.emulator.identify import (
    RESIDUALS_PNG,
    identify,
    physics_outflow_m3h,
    plot_residuals,
    write_identified,
)
from wetwell.emulator.level import (
    DEFAULT_LEVEL_METHOD,
    LEVEL_TERMS,
    SCORE_STEPS,
    LevelMethod,
    LevelModel,
    fit_level,
    open_loop_level_errors_m,
    transitions,
)
from wetwell.emulator.model import KINDS, SCORES_JSON, Emulator, save_emulator
from wetwell.emulator.outflow import (
    adapted_params,
    fit_outflow,
    monotonicity_violations,
    one_leaf,
    outflow_features,
    residual_features,
)
from wetwell.emulator.power import (
    PhysicsPowerModel,
    PowerModel,
    fit_power,
    power_design,
    power_inputs,
    steady_mask,
)
from wetwell.errors import DataError
from wetwell.station.tank import TankGeometry

FloatArray = npt.NDArray[np.float64]
FIGURE = "outflow_vs_power.png"
#: Falls of the physics+gbt outflow smaller than this share of the flow are numerical (the
#: physics' outflow meets each pump's power in three rounds against the operating point, which
#: leaves ~1e-4 of the flow), not violations.
PHYSICS_MONOTONE_REL_TOL = 2e-4


@dataclass(frozen=True)
class FitResult:
    emulator: Emulator
    scores: dict[str, Any]
    model_dir: Path | None = None


def _view_arrays(
    view: pd.DataFrame, station: Station
) -> tuple[FloatArray, FloatArray, FloatArray, pd.DataFrame]:
    pcols = [station.pump_columns(i)[0] for i in range(station.n_pumps)]
    ok = (
        view["valid"].to_numpy(dtype=bool)
        & view[["level_m", "outflow_m3h", "inflow_m3h", *pcols]].notna().all(axis=1).to_numpy()
    )
    v = view.loc[ok]
    return (
        v[pcols].to_numpy(dtype=float),
        v["level_m"].to_numpy(dtype=float),
        v["outflow_m3h"].to_numpy(dtype=float),
        v,
    )


#: Shortest piece of a training episode kept after cutting storms out [steps] (the level
#: model's windows need ``WINDOW_STEPS`` + padding).
MIN_PIECE_STEPS = 30


def cut_steps(frame: pd.DataFrame, keep: npt.NDArray[np.bool_]) -> pd.DataFrame:
    """Rows of a grid frame where ``keep``; episodes split where rows were dropped (new ids, steps renumbered).

    Pieces shorter than :data:`MIN_PIECE_STEPS` are dropped. ``frame`` sorted by episode and step.
    """
    ep = frame["episode_id"].to_numpy()
    new_piece = np.ones(len(frame), dtype=bool)
    new_piece[1:] = (ep[1:] != ep[:-1]) | ~keep[:-1]
    piece = np.cumsum(new_piece)
    out = frame.assign(episode_id=piece).loc[keep]
    size = out.groupby("episode_id")["step"].transform("size")
    out = out.loc[size >= MIN_PIECE_STEPS].copy()
    out["step"] = out.groupby("episode_id").cumcount()
    return out.reset_index(drop=True)


def _in_spans(ts: pd.Series, frame: pd.DataFrame, step_s: float) -> npt.NDArray[np.bool_]:
    """Whether each timestamp lies inside one of ``frame``'s episodes (first step to last step + one step)."""
    spans = frame.groupby("episode_id")["timestamp"].agg(["min", "max"]).sort_values("min")
    lo = spans["min"].to_numpy(dtype="datetime64[ns]")
    hi = (spans["max"] + pd.Timedelta(seconds=step_s)).to_numpy(dtype="datetime64[ns]")
    t = ts.to_numpy(dtype="datetime64[ns]")
    i = np.searchsorted(lo, t, side="right") - 1
    return np.asarray((i >= 0) & (t < hi[np.clip(i, 0, None)]))


def _outflow_scores(
    pred: FloatArray, meas: FloatArray, max_in: float, above: npt.NDArray[np.bool_]
) -> dict[str, Any]:
    err = pred - meas
    out: dict[str, Any] = {
        "outflow_mae_m3h": float(np.abs(err).mean()),
        "outflow_rmse_m3h": float(np.sqrt(np.mean(err**2))),
        "outflow_nmae": float(np.abs(err).mean() / max_in),
        "outflow_nrmse": float(np.sqrt(np.mean(err**2)) / max_in),
        "outflow_rows_above_train_max": int(above.sum()),
    }
    if above.any():
        out["outflow_nmae_above_train_max"] = float(np.abs(err[above]).mean() / max_in)
        out["outflow_bias_above_train_max_m3h"] = float(err[above].mean())
    return out


def fit_emulator(
    data_dir: str | Path,
    station: Station,
    out_dir: str | Path | None = None,
    *,
    kind: str = "physics+gbt",
    compare: bool = False,
    checks: bool = True,
    drift: bool = True,
    drift_windows: int = 40,
    level_method: LevelMethod = DEFAULT_LEVEL_METHOD,
    train_max_flow_m3h: float | None = None,
    progress: Callable[[str], None] | None = None,
) -> FitResult:
    """Fit the emulator on the training episodes of ``data_dir`` (an ingest folder); score on its test episodes.

    ``kind``: ``"physics+gbt"`` (identified physics + monotone GBT residual, physics power) or
    ``"gbt"`` (the paper's pure GBT and the frequency→power regression). ``compare``: also fit
    the other kind on the same split and put its outflow scores and rules check under
    ``scores["compare"]``. ``train_max_flow_m3h``: leave the training steps whose intake or
    outflow is higher out (storms, and the pumping-down after them, cut from the training
    part, to test extrapolation).
    ``level_method``: how the level model is fitted (:func:`wetwell.emulator.level.fit_level`).
    """
    if kind not in KINDS:
        raise ValueError(f"kind must be one of {KINDS}, got {kind!r}")
    say = progress or (lambda _msg: None)
    root = Path(data_dir)
    say("reading the 4-min view and the episodes")
    view = load_view(root, station)
    episodes = load_episodes(root, station).sort_values(["episode_id", "step"]).reset_index(drop=True)
    test_ep = (episodes["split"] == "test").to_numpy()
    if not test_ep.any() or test_ep.all():
        raise DataError(
            f"{root}: the episodes need both a train and a test split to score the emulator; re-run the ingest"
        )
    train_frame = episodes.loc[~test_ep].reset_index(drop=True)
    test_frame = episodes.loc[test_ep].reset_index(drop=True)
    if train_max_flow_m3h is not None:
        keep = (train_frame["inflow_m3h"].to_numpy(dtype=float) <= train_max_flow_m3h) & (
            train_frame["outflow_m3h"].to_numpy(dtype=float) <= train_max_flow_m3h
        )
        train_frame = cut_steps(train_frame, keep)
    source = str(root / "episodes.parquet")

    power_kw, level_m, outflow, v = _view_arrays(view, station)
    train_rows = _in_spans(v["timestamp"], train_frame, station.step_s)
    if train_max_flow_m3h is not None:
        train_rows &= (v["inflow_m3h"].to_numpy(dtype=float) <= train_max_flow_m3h) & (
            outflow <= train_max_flow_m3h
        )
    held = _in_spans(v["timestamp"], test_frame, station.step_s)
    if held.sum() < 10 or train_rows.sum() < 100:
        raise DataError(
            f"{root / 'view4min.parquet'}: {int(train_rows.sum())} usable rows inside the training episodes and "
            f"{int(held.sum())} inside the test episodes; need at least 100 and 10"
        )
    max_in = float(v["inflow_m3h"].to_numpy()[held].max())
    above = outflow[held] > outflow[train_rows].max()

    say("fitting the level model")
    level = fit_level(train_frame, station, source, method=level_method)
    built: dict[str, Emulator] = {}
    failed: dict[str, str] = {}
    for k in (kind, *(o for o in KINDS if o != kind)) if compare else (kind,):
        say(f"fitting the outflow and power models ({k})")
        try:
            built[k] = _fit_kind(
                k,
                station,
                train_frame,
                power_kw[train_rows],
                level_m[train_rows],
                outflow[train_rows],
                level,
                source,
            )
        except DataError as err:
            if k == kind:
                raise
            failed[k] = str(err)  # the comparison kind cannot be fitted on this data: say so
    emulator = built[kind]

    say("scoring on the test episodes")
    scores: dict[str, Any] = {
        "station": station.name,
        "kind": kind,
        "held_out_from": test_frame["timestamp"].min().isoformat(),
        "split": "test episodes of the ingest's split",
        "train_max_flow_m3h": train_max_flow_m3h,
        "outflow_rows_train": int(train_rows.sum()),
        "outflow_rows_test": int(held.sum()),
        "outflow_train_max_m3h": float(outflow[train_rows].max()),
        "max_intake_m3h": max_in,
        **_outflow_scores(emulator.outflow_m3h(power_kw[held], level_m[held]), outflow[held], max_in, above),
        "outflow_booster_trees": emulator.booster.num_trees(),
        "outflow_booster_one_leaf": one_leaf(emulator.booster),
        "outflow_tree_params": adapted_params(int(train_rows.sum())),
    }
    if emulator.identified is not None:
        scores["identified"] = emulator.identified.to_json()
        scores["physics_only"] = _outflow_scores(
            emulator.physics_outflow_m3h(power_kw[held], level_m[held]), outflow[held], max_in, above
        )
    xt, yt, below = transitions(test_frame, station)
    lerr = level.next_level_m(xt[below, 1], xt[below, 2], xt[below, 3]) - yt[below]
    scores.update(
        level_mae_cm=float(np.abs(lerr).mean() * 100.0),
        level_rmse_cm=float(np.sqrt(np.mean(lerr**2)) * 100.0),
        level_transitions_test=int(below.sum()),
    )
    scores.update(_level_scores(level, test_frame, station, level_method))
    scores.update(_power_scores(emulator, test_frame, station))
    scores["min_freq_hz"] = _min_freq(emulator, station)
    scores["monotonicity_violations"] = check_monotone(emulator, power_kw[train_rows])
    scores["level_coef"] = dict(zip(LEVEL_TERMS, level.coef.tolist(), strict=True))
    envelope = Envelope.of(train_frame, station)
    emulator = dataclasses.replace(emulator, envelope=envelope)
    built = {k: dataclasses.replace(e, envelope=envelope) for k, e in built.items()}
    scores["envelope"] = envelope.to_json()
    scores["outside_envelope"] = envelope.outside(test_frame, station)

    bank = load_bank(root, station, "none").select("test") if checks else None
    if bank is not None:
        say("rule control on the emulator vs the record (test episodes)")
        scores["rules_vs_record"] = rules_vs_record(emulator, bank)
        if drift:
            say("open-loop drift against the virtual station")
            scores["open_loop_drift"] = open_loop_drift(emulator, bank, max_windows=drift_windows)
    if compare:
        scores["compare"] = {k: {"error": msg} for k, msg in failed.items()}
        for k, other in built.items():
            row = _outflow_scores(
                other.outflow_m3h(power_kw[held], level_m[held]), outflow[held], max_in, above
            )
            row["outflow_booster_one_leaf"] = one_leaf(other.booster)
            if bank is not None:
                row["rules_vs_record"] = (
                    scores["rules_vs_record"] if k == kind else rules_vs_record(other, bank)
                )
            scores["compare"][k] = row
    scores["fitness"] = fitness(scores)

    model_dir = None
    if out_dir is not None:
        say("writing")
        model_dir = save_emulator(emulator, out_dir)
        (model_dir / SCORES_JSON).write_text(json.dumps(scores, indent=2) + "\n")
        plot_outflow_vs_power(emulator, power_kw[held], level_m[held], outflow[held], model_dir / FIGURE)
        if emulator.identified is not None:
            write_identified(emulator.identified, station, model_dir, source)
            plot_residuals(emulator.identified, station, train_frame, model_dir / RESIDUALS_PNG)
    return FitResult(emulator=emulator, scores=scores, model_dir=model_dir)


def _fit_kind(
    kind: str,
    station: Station,
    train_frame: pd.DataFrame,
    power_kw: FloatArray,
    level_m: FloatArray,
    outflow_m3h: FloatArray,
    level: LevelModel,
    source: str,
) -> Emulator:
    """One kind of emulator on the training part: its outflow and power models, the shared level model."""
    if kind == "gbt":
        rated = np.array([p.rated_power_kw for p in station.pumps])
        booster = fit_outflow(outflow_features(power_kw, level_m, rated), outflow_m3h)
        power, _ = fit_power(train_frame, station, source)
        return Emulator.build(station, booster, level, power)
    ident = identify(train_frame, station, source=source)
    drive_min = np.array([p.drive.min_freq_hz for p in station.pumps])
    rated_hz = np.array([p.drive.rated_freq_hz for p in station.pumps])
    agent_min = np.fmin(drive_min, ident.min_freq_data_hz)  # NaN (never ran) → the drive's
    physics_power = PhysicsPowerModel.build(ident.station(station), agent_min / rated_hz)
    q_phys, _ = physics_outflow_m3h(physics_power.pumps, physics_power.drives, power_kw, level_m)
    booster = fit_outflow(residual_features(q_phys, level_m), outflow_m3h - q_phys)
    return Emulator.build(station, booster, level, physics_power, ident)


def _power_scores(emulator: Emulator, test: pd.DataFrame, station: Station) -> dict[str, float]:
    """Per-pump power MAE [kW] on the test episodes' steady-speed steps."""
    s, pw, h, m = power_inputs(test, station)
    out = {}
    for i in range(station.n_pumps):
        sel = steady_mask(test, station, i)
        if not sel.any():
            continue
        if isinstance(emulator.power, PowerModel):
            pred = power_design(s[sel, i], h[sel], m[sel]) @ emulator.power.coef[i]
        else:
            pred = emulator.power.power_at_speed(np.where(s[sel] > 0, s[sel], 0.0), h[sel])[:, i]
        out[f"pump{i + 1}_power_mae_kw"] = float(np.abs(pred - pw[sel, i]).mean())
    return out


def _min_freq(emulator: Emulator, station: Station) -> dict[str, list[float | None]]:
    """Per pump: the drive's minimum frequency, the lowest steady one in the data, and the agent's [Hz]."""
    rated_hz = np.array([p.drive.rated_freq_hz for p in station.pumps])
    data = (
        [None if not np.isfinite(x) else float(x) for x in emulator.identified.min_freq_data_hz]
        if emulator.identified is not None
        else [None] * station.n_pumps
    )
    return {
        "drive": [float(p.drive.min_freq_hz) for p in station.pumps],
        "data": data,
        "agent": (np.asarray(emulator.power.min_speed) * rated_hz).tolist(),
    }


def _level_scores(level: LevelModel, test: pd.DataFrame, station: Station, method: str) -> dict[str, Any]:
    """Open-loop level scores over ``SCORE_STEPS`` steps (model and persistence) and the fitted slope."""
    err = open_loop_level_errors_m(level, test, station, SCORE_STEPS)
    still = open_loop_level_errors_m(
        LevelModel(np.array([0.0, 1.0, 0.0, 0.0, 0.0])), test, station, SCORE_STEPS
    )
    k = SCORE_STEPS
    area_m2 = TankGeometry.from_station(station).area_m2(station.levels.setpoint_m)  # at the set-point
    return {
        "level_method": method,
        f"level_mae_cm_{k}_steps": float(np.abs(err).mean() * 100.0) if err.size else float("nan"),
        f"level_rmse_cm_{k}_steps": float(np.sqrt(np.mean(err**2)) * 100.0) if err.size else float("nan"),
        f"level_mae_cm_{k}_steps_persistence": float(np.abs(still).mean() * 100.0)
        if err.size
        else float("nan"),
        f"level_windows_{k}_steps_test": int(err.size),
        "level_net_inflow_slope": level.net_inflow_slope_m_per_m3h,
        "level_net_inflow_slope_physics": station.step_s / 3600.0 / float(area_m2),
    }


def check_monotone(emulator: Emulator, power_kw: FloatArray, n_backgrounds: int = 24) -> dict[str, int]:
    """Monotonicity violations of the emulator's outflow on a dense power × level grid.

    Backgrounds: all pumps stopped plus ``n_backgrounds`` recorded power configurations
    (evenly spaced through ``power_kw``); levels: 31 from ``bottom_m`` to ``overflow_m``.
    """
    st = emulator.station
    idx = (
        np.linspace(0, len(power_kw) - 1, n_backgrounds).astype(int)
        if len(power_kw)
        else np.zeros(0, dtype=int)
    )
    backgrounds = np.vstack([np.zeros((1, st.n_pumps)), power_kw[idx]])
    levels = np.linspace(st.levels.bottom_m, st.levels.overflow_m, 31)
    rel = PHYSICS_MONOTONE_REL_TOL if emulator.identified is not None else 0.0
    return monotonicity_violations(emulator.outflow_m3h, st, backgrounds, levels, rel_tol=rel)


def plot_outflow_vs_power(
    emulator: Emulator, power_kw: FloatArray, level_m: FloatArray, outflow_m3h: FloatArray, path: Path
) -> None:
    """Outflow against total power at four level bands: measured (grey) and emulated (colour)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    edges = np.quantile(level_m, [0.02, 0.27, 0.52, 0.77, 0.98])
    fig, axes = plt.subplots(1, 4, figsize=(16, 4), sharey=True)
    total = power_kw.sum(axis=1)
    pred = emulator.outflow_m3h(power_kw, level_m)
    for ax, lo, hi in zip(axes, edges[:-1], edges[1:], strict=True):
        sel = (level_m >= lo) & (level_m < hi)
        ax.scatter(total[sel], outflow_m3h[sel], s=3, c="0.6", label="measured")
        ax.scatter(total[sel], pred[sel], s=3, c="tab:blue", label="emulator")
        # The model along one sweep: the rule control's staging, equal power on k pumps.
        h_mid = 0.5 * (lo + hi)
        grid = np.linspace(0, emulator.rated_kw.sum(), 200)
        per = np.minimum(grid[:, None] / len(emulator.rated_kw), emulator.rated_kw[None, :])
        ax.plot(
            grid,
            emulator.outflow_m3h(per, np.full(grid.size, h_mid)),
            c="tab:red",
            lw=1,
            label="all pumps equal",
        )
        ax.set_title(f"level {lo:.2f}–{hi:.2f} m")
        ax.set_xlabel("total power [kW]")
    axes[0].set_ylabel("outflow [m³/h]")
    axes[0].legend(loc="upper left", markerscale=3)
    fig.suptitle(f"{emulator.station.name}: outflow vs total power, held-out period")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
