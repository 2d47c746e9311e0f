"""Periods and the forecasts written into the episodes (DIGEST §5–6).

Every step of every episode gets the q25/q50/q75 forecasts for the next H steps, so the
agent's state holds them. None of them comes from a model that saw its period:

* test episodes — from the model fitted on the training period only (rows near a test
  span are purged: a training row must neither target nor read a test value);
* training episodes — out of fold: the training episodes are cut into K consecutive
  blocks over time; each block is forecast by a model fitted on the other blocks (with
  the same purge around the block and around every test span).

So the agent never learns from forecasts sharper than it will meet in operation.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import numpy.typing as npt
import pandas as pd

from wetwell.errors import DataError
from wetwell.forecast import features as ft
from wetwell.forecast.forecaster import Forecaster

BoolArray = npt.NDArray[np.bool_]
IntArray = npt.NDArray[np.int64]

STATE_QUANTILES = (0.25, 0.50, 0.75)


def fc_columns(quantiles: Sequence[float], horizon: int) -> list[str]:
    """``fc_q25_k1 … fc_q25_kH, fc_q50_k1 …`` — the contract's column names."""
    return [f"fc_q{round(t * 100):02d}_k{k}" for t in quantiles for k in range(1, horizon + 1)]


def near(mask: BoolArray, before: int, after: int) -> BoolArray:
    """True at rows that have a True of ``mask`` within ``before`` rows after them or ``after`` rows before them.

    A training row ``i`` is purged when a masked row ``j`` has ``i - after <= j <= i + before``:
    its targets (up to ``before`` = H ahead) or its features (up to ``after`` = history
    back) would touch the masked period.
    """
    c = np.concatenate([[0], np.cumsum(mask.astype(np.int64))])
    n = mask.size
    i = np.arange(n)
    lo = np.clip(i - after, 0, n)
    hi = np.clip(i + before + 1, 0, n)
    return np.asarray((c[hi] - c[lo]) > 0)


def episode_positions(index: pd.DatetimeIndex, episodes: pd.DataFrame) -> IntArray:
    """Grid row of every episode row (by timestamp); an unknown time is an error."""
    pos = index.get_indexer(pd.DatetimeIndex(episodes["timestamp"]).as_unit("ns"))
    if (pos < 0).any():
        bad = episodes.loc[pos < 0, ["episode_id", "step", "timestamp"]].head(3).to_dict("records")
        raise DataError(
            f"{int((pos < 0).sum())} episode rows have timestamps that are not on grid.parquet, e.g. {bad}; "
            "grid and episodes must come from the same ingest run"
        )
    return np.asarray(pos, dtype=np.int64)


def span_mask(n: int, pos: IntArray, groups: npt.ArrayLike) -> BoolArray:
    """True on every grid row from the first to the last row of each group."""
    frame = pd.DataFrame({"g": np.asarray(groups), "p": pos}).groupby("g")["p"].agg(["min", "max"])
    mask = np.zeros(n, dtype=bool)
    for lo, hi in frame.itertuples(index=False):
        mask[int(lo) : int(hi) + 1] = True
    return mask


def out_of_sample_rows(
    index: pd.DatetimeIndex, episodes: pd.DataFrame | None, test_frac: float = 0.25
) -> tuple[BoolArray, str]:
    """Out-of-sample grid rows: the spans of the test episodes, or else the last ``test_frac``."""
    n = len(index)
    if episodes is not None and (episodes["split"] == "test").any():
        test = episodes[episodes["split"] == "test"]
        pos = episode_positions(index, test)
        return span_mask(n, pos, test["episode_id"].to_numpy()), "test episodes"
    mask = np.zeros(n, dtype=bool)
    mask[int(round(n * (1.0 - test_frac))) :] = True
    return mask, f"last {test_frac:.0%} of the grid"


def training_rows(held_out: BoolArray, horizon: int, history: int) -> BoolArray:
    """Rows a model may fit on when ``held_out`` must stay unseen (purged both sides)."""
    return ~held_out & ~near(held_out, before=horizon, after=history)


def episode_forecasts(
    series: pd.Series,
    episodes: pd.DataFrame,
    make: Callable[[], Forecaster],
    test: BoolArray,
    n_folds: int = 3,
    test_model: Forecaster | None = None,
    progress: Callable[[str], None] | None = None,
    exog: pd.DataFrame | None = None,
) -> tuple[pd.DataFrame, dict[str, Any]]:
    """Forecasts for every episode step: columns ``episode_id``, ``step``, ``fc_q25_k1`` …

    ``make`` builds an unfitted forecaster (its quantiles must include 0.25, 0.5, 0.75);
    ``test`` marks the out-of-sample grid rows; ``test_model`` (already fitted on the
    training period) serves the test episodes instead of a new fit. Missing inputs
    are filled from earlier values and counted in the report. ``exog``: the rain frame,
    when the forecaster reads rain.
    """
    s, step_s = ft.uniform_series(series)
    n = len(s)
    pos = episode_positions(pd.DatetimeIndex(s.index), episodes)
    if np.isnan(s.to_numpy()[pos]).any():
        raise DataError(
            f"{int(np.isnan(s.to_numpy()[pos]).sum())} episode steps have no valid intake on the grid; "
            "episodes must lie on valid grid steps (re-run ingest)"
        )
    proto = make()
    H = proto.horizon
    cols = fc_columns(STATE_QUANTILES, H)
    out = np.full((len(episodes), len(cols)), np.nan)
    report: dict[str, Any] = {"folds": [], "imputed_row_leads": 0}

    def run(model: Forecaster, rows_ep: npt.NDArray[np.bool_], label: str) -> None:
        sel = np.flatnonzero(rows_ep)
        if sel.size == 0:
            return
        at = np.zeros(n, dtype=bool)
        at[pos[sel]] = True
        _, q, n_imp = model.predict_array(s, at, impute=True, exog=exog)
        pick = [model.quantiles.index(t) for t in STATE_QUANTILES]
        grid_sorted = np.flatnonzero(at)
        # predict_array returns rows in grid order; map them back to the episode rows.
        lookup = np.searchsorted(grid_sorted, pos[sel])
        block = q[lookup][:, :, pick]  # (rows, H, 3)
        out[sel] = block.transpose(0, 2, 1).reshape(sel.size, -1)
        report["imputed_row_leads"] += int(n_imp)
        report["folds"].append({"label": label, "episode_rows": int(sel.size), **model.fit_report})
        if progress is not None:
            progress(label)

    history = ft.history_steps(step_s, proto.n_lags)  # rain windows are at most 24 h too
    is_test = (episodes["split"] == "test").to_numpy()
    if is_test.any():
        model = (
            test_model
            if test_model is not None
            else make().fit(s, training_rows(test, H, history), exog=exog)
        )
        run(model, is_test, "test episodes")

    train_eps = episodes[~is_test]
    if len(train_eps):
        starts = train_eps.groupby("episode_id")["timestamp"].min().sort_values()
        sizes = train_eps.groupby("episode_id").size().reindex(starts.index).to_numpy()
        cum = np.cumsum(sizes) / sizes.sum()
        fold_of = np.minimum((np.concatenate([[0.0], cum[:-1]]) * n_folds).astype(int), n_folds - 1)
        ep_fold = dict(zip(starts.index, fold_of, strict=True))
        row_fold = episodes["episode_id"].map(ep_fold).to_numpy()
        for b in range(n_folds):
            rows_ep = (~is_test) & (row_fold == b)
            if not rows_ep.any():
                continue
            block = span_mask(n, pos[rows_ep], episodes.loc[rows_ep, "episode_id"].to_numpy())
            held = block | test
            model = make().fit(s, training_rows(held, H, history), exog=exog)
            run(model, rows_ep, f"train fold {b + 1}/{n_folds}")

    frame = pd.DataFrame(out, columns=cols)
    frame.insert(0, "step", episodes["step"].to_numpy())
    frame.insert(0, "episode_id", episodes["episode_id"].to_numpy())
    report.update(
        {"rows": int(len(frame)), "horizon": H, "n_folds": n_folds, "missing_after": int(np.isnan(out).sum())}
    )
    return frame, report
