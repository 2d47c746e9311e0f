"""Figures like the paper's (Appendix A): calibration, sharpness, MAE/CRPS per lead, lags, fan chart.

matplotlib with the Agg backend; every function writes one PNG and returns its path.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from wetwell.forecast.forecaster import Forecaster  # noqa: E402


def _save(fig: plt.Figure, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def skill_figure(tables: dict[str, pd.DataFrame], out: Path) -> Path:
    """Four panels: calibration deviation, sharpness, MAE and CRPS per lead, every model."""
    fig, ax = plt.subplots(2, 2, figsize=(11, 7.5))
    cal, sharp, per = tables["calibration"], tables["sharpness"], tables["scores_per_lead"]
    for name, g in cal.groupby("model"):
        ax[0, 0].plot(g["nominal"], 100 * g["deviation"], marker="o", label=name)
    ax[0, 0].axhline(0, color="red", lw=1)
    ax[0, 0].axhspan(-3, 3, color="grey", alpha=0.15, label="±3 points")
    ax[0, 0].set(
        xlabel="nominal proportion",
        ylabel="empirical − nominal [points]",
        title="Calibration (mean over leads)",
    )
    for name, g in sharp.groupby("model"):
        ax[1, 0].plot(100 * g["coverage"], g["mean_width_m3h"], marker="o", label=name)
    ax[1, 0].set(xlabel="nominal coverage [%]", ylabel="mean interval width [m³/h]", title="Sharpness")
    for name, g in per.groupby("model"):
        ax[0, 1].plot(g["lead"], g["mae_m3h"], marker=".", label=name)
        if g["crps_m3h"].notna().any():
            ax[1, 1].plot(g["lead"], g["crps_m3h"], marker=".", label=name)
    ax[0, 1].set(xlabel="lead [steps]", ylabel="MAE of the median [m³/h]", title="MAE per lead")
    ax[1, 1].set(xlabel="lead [steps]", ylabel="CRPS [m³/h]", title="CRPS per lead")
    for a in ax.ravel():
        a.grid(alpha=0.3)
        a.legend(fontsize=8)
    return _save(fig, out)


def lag_figure(curve: pd.DataFrame, chosen: int, out: Path) -> Path:
    """MAE of the lead-1 LQR median against the number of lags."""
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot(curve["n_lags"], curve["mae_m3h"], marker="o")
    ax.axvline(chosen, color="grey", ls="--", label=f"chosen: {chosen}")
    ax.set(xlabel="number of lags", ylabel="MAE [m³/h]", title="Lead-1 LQR median, out of sample")
    ax.grid(alpha=0.3)
    ax.legend()
    return _save(fig, out)


def storm_issue_rows(series: pd.Series, test: np.ndarray, horizon: int) -> list[int]:
    """Three issue rows around the steepest out-of-sample rise over one horizon."""
    w = series.to_numpy(dtype=float)
    rise = np.full(w.size, -np.inf)
    rise[:-horizon] = w[horizon:] - w[:-horizon]
    rise[~test] = -np.inf
    rise[np.isnan(rise)] = -np.inf
    i = int(np.argmax(rise))
    return [max(0, i - horizon), i, min(w.size - horizon - 1, i + horizon)]


def fan_chart(
    f: Forecaster, series: pd.Series, test: np.ndarray, out: Path, exog: pd.DataFrame | None = None
) -> Path:
    """Quantile fans issued at three times through a storm, with what happened."""
    rows = storm_issue_rows(series, test, f.horizon)
    at = np.zeros(len(series), dtype=bool)
    at[rows] = True
    times, q, _ = f.predict_array(series, at, impute=True, exog=exog)
    step = pd.Timedelta(seconds=float(f.step_s or 0))
    fig, axes = plt.subplots(1, len(rows), figsize=(5 * len(rows), 4), sharey=True)
    n_pairs = len(f.quantiles) // 2
    for ax, t, qi in zip(np.atleast_1d(axes), times, q, strict=True):
        window = series[t - 60 * step : t + (f.horizon + 10) * step]
        ax.plot(window.index, window.to_numpy(), color="black", lw=1, label="intake")
        lead_t = [t + k * step for k in f.leads]
        for j in range(n_pairs):
            lo, hi = qi[:, j], qi[:, -1 - j]
            cov = round(100 * (f.quantiles[-1 - j] - f.quantiles[j]))
            ax.fill_between(lead_t, lo, hi, color="tab:blue", alpha=0.15 + 0.15 * j, lw=0, label=f"{cov} %")
        if 0.5 in f.quantiles:
            ax.plot(lead_t, qi[:, f.quantiles.index(0.5)], color="tab:blue", lw=1.5, label="median")
        ax.axvline(t, color="grey", ls=":")
        ax.set(title=f"issued {t:%Y-%m-%d %H:%M}", ylabel="intake [m³/h]")
        ax.tick_params(axis="x", labelrotation=30)
        ax.grid(alpha=0.3)
    np.atleast_1d(axes)[0].legend(fontsize=8, loc="upper left")
    return _save(fig, out)
