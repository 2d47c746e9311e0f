"""Fitting the emulator from an ingest folder, scoring it out of sample, writing ``MODEL_DIR``.

Held-out part: chronological. Everything from the first test episode's start on (the
ingest's split, chronological by default) is held out — the outflow model is fitted on the
4-min view before that time, the level and power models on the train episodes; all scores
are on the test period. The saved emulator is the one fitted on the training period, so the
test episodes the controller is evaluated on stay unseen by it too.

Scores (``MODEL_DIR/emulator.json``): ``outflow_mae_m3h``, ``outflow_rmse_m3h``,
``outflow_nmae`` (MAE / max intake of the test period), ``level_mae_cm``, ``level_rmse_cm``
(one step ahead from the recorded state, transitions below the alarm level),
``level_mae_cm_20_steps``, ``level_rmse_cm_20_steps`` (the level model alone, 20 steps open
loop from the recorded level, driven by the recorded flows, windows below the alarm level —
one-step scores cannot tell an attenuated tank from the true one, these can), the same for
persistence (``..._persistence``), ``level_method``, ``level_net_inflow_slope`` beside its
physics value ``level_net_inflow_slope_physics`` (step_s / 3600 / plan area), power-model MAE,
monotonicity violations on a dense grid, ``rules_vs_record`` and ``open_loop_drift``.
Figure: ``outflow_vs_power.png``, outflow against total power at four tank levels.
"""

from __future__ import annotations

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
from wetwell.emulator.checks import open_loop_drift, rules_vs_record
from wetwell.emulator.episodes import load_bank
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
from wetwell.emulator.model import SCORES_JSON, Emulator, save_emulator
from wetwell.emulator.outflow import fit_outflow, monotonicity_violations, outflow_features
from wetwell.emulator.power import fit_power, power_design, power_inputs, steady_mask
from wetwell.errors import DataError
from wetwell.station.tank import TankGeometry

FloatArray = npt.NDArray[np.float64]
FIGURE = "outflow_vs_power.png"


@dataclass(frozen=True)
class FitResult:
    emulator: Emulator
    scores: dict[str, Any]
    model_dir: Path | None = None


def _view_arrays(
    view: pd.DataFrame, station: Station
) -> tuple[FloatArray, FloatArray, FloatArray, pd.Series]:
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


def fit_emulator(
    data_dir: str | Path,
    station: Station,
    out_dir: str | Path | None = None,
    *,
    checks: bool = True,
    drift: bool = True,
    drift_windows: int = 40,
    level_method: LevelMethod = DEFAULT_LEVEL_METHOD,
    progress: Callable[[str], None] | None = None,
) -> FitResult:
    """Fit outflow, level and power models on ``data_dir`` (an ingest folder); score; save to ``out_dir``.

    ``level_method``: how the level model is fitted (:func:`wetwell.emulator.level.fit_level`).
    """
    say = progress or (lambda _msg: None)
    root = Path(data_dir)
    say("reading the 4-min view and the episodes")
    view = load_view(root, station)
    episodes = load_episodes(root, station).sort_values(["episode_id", "step"]).reset_index(drop=True)
    test_ep = episodes["split"] == "test"
    if not test_ep.any() or test_ep.all():
        raise DataError(
            f"{root}: the episodes need both a train and a test split to score the emulator; re-run the ingest"
        )
    cutoff = episodes.loc[test_ep, "timestamp"].min()
    rated = np.array([p.rated_power_kw for p in station.pumps])

    say("fitting the outflow model (monotone GBT)")
    power_kw, level_m, outflow, v = _view_arrays(view, station)
    held = (v["timestamp"] >= cutoff).to_numpy()
    if held.sum() < 10 or (~held).sum() < 100:
        raise DataError(
            f"{root / 'view4min.parquet'}: {int((~held).sum())} usable rows before the test period starts "
            f"({cutoff}) and {int(held.sum())} after; need at least 100 and 10"
        )
    x = outflow_features(power_kw, level_m, rated)
    booster = fit_outflow(x[~held], outflow[~held])

    say("fitting the level and power models")
    train_ep = episodes.loc[~test_ep]
    level = fit_level(train_ep, station, str(root / "episodes.parquet"), method=level_method)
    power, _ = fit_power(train_ep, station, str(root / "episodes.parquet"))
    emulator = Emulator.build(station, booster, level, power)

    say("scoring on the held-out period")
    err = emulator.outflow_m3h(power_kw[held], level_m[held]) - outflow[held]
    max_in = float(v["inflow_m3h"].to_numpy()[held].max())
    scores: dict[str, Any] = {
        "station": station.name,
        "held_out_from": cutoff.isoformat(),
        "outflow_rows_train": int((~held).sum()),
        "outflow_rows_test": int(held.sum()),
        "outflow_mae_m3h": float(np.abs(err).mean()),
        "outflow_rmse_m3h": float(np.sqrt(np.mean(err**2))),
        "outflow_nmae": float(np.abs(err).mean() / max_in),
        "outflow_nrmse": float(np.sqrt(np.mean(err**2)) / max_in),
        "max_intake_m3h": max_in,
    }
    test_frame = episodes.loc[test_ep]
    xt, yt, below = transitions(test_frame, station)
    lerr = level.next_level_m(xt[below, 1], xt[below, 2], xt[below, 3]) - yt[below]
    scores.update(
        level_mae_cm=float(np.abs(lerr).mean() * 100.0),
        level_rmse_cm=float(np.sqrt(np.mean(lerr**2)) * 100.0),
        level_transitions_test=int(below.sum()),
    )
    scores.update(_level_scores(level, test_frame, station, level_method))
    s, pw, h, m = power_inputs(test_frame, station)
    for i in range(station.n_pumps):
        sel = steady_mask(test_frame, station, i)
        if sel.any():
            pred = power_design(s[sel, i], h[sel], m[sel]) @ power.coef[i]
            scores[f"pump{i + 1}_power_mae_kw"] = float(np.abs(pred - pw[sel, i]).mean())
    scores["monotonicity_violations"] = check_monotone(emulator, power_kw[~held])
    scores["level_coef"] = dict(zip(LEVEL_TERMS, level.coef.tolist(), strict=True))

    if checks:
        say("rule control on the emulator vs the record (test episodes)")
        bank = load_bank(root, station, "none").select("test")
        scores["rules_vs_record"] = rules_vs_record(emulator, bank)
        if drift:
            say("open-loop drift against the virtual station")
            scores["open_loop_drift"] = open_loop_drift(emulator, bank, max_windows=drift_windows)

    model_dir = None
    if out_dir is not None:
        say("writing")
        model_dir = save_emulator(emulator, out_dir)
        (model_dir / SCORES_JSON).write_text(json.dumps(scores, indent=2) + "\n")
        plot_outflow_vs_power(emulator, power_kw[held], level_m[held], outflow[held], model_dir / FIGURE)
    return FitResult(emulator=emulator, scores=scores, model_dir=model_dir)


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
    return monotonicity_violations(emulator.outflow_m3h, st, backgrounds, levels)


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
