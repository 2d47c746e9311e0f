"""Issue 23, step 1: the forecast inputs the probabilistic agent trains on against those it is tested on.

    python experiments/repro23/diagnose.py --data /tmp/repro23/data --forecast /tmp/repro23/forecast \
        --emulator /tmp/repro23/emulator --out experiments/repro23/results/diagnosis.json

Per split (the out-of-fold training-episode forecasts; the test-episode forecasts):

* calibration: the share of actual intakes below q25 / q50 / q75, by lead;
* scale: MAE of q50, mean width q75 − q25, persistence MAE, mean intake [m³/h];
* alignment: lead 1's q50 against the intake of the issue step and of the next step;
* imputed row-leads: (episode row, lead) pairs whose features had a gap the forecaster filled;
* the observation normaliser's view: the running mean/std of the training rows (what
  ``RunningMeanStd`` converges to), the test rows' z-scores under it, the share beyond the
  clip (±5), and how much of the 61 intake-like inputs' variance one direction holds;
* capacity: the emulator's outflow with every online pump at full power against the intake
  on the test steps (a surge the pumps cannot meet is an unavoidable alarm).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from wetwell.control.ppo.network import NetLayout
from wetwell.emulator.episodes import load_bank
from wetwell.emulator.model import load_emulator
from wetwell.forecast import features as ft
from wetwell.forecast import io
from wetwell.forecast.episodes import STATE_QUANTILES, episode_positions, fc_columns
from wetwell.forecast.forecaster import load_forecaster
from wetwell.observation import ObsLayout, ObsSource

OBS_CLIP = 5.0


def split_figures(
    w: np.ndarray, pos: np.ndarray, fc: np.ndarray, horizon: int, imputed: np.ndarray
) -> dict[str, Any]:
    """Calibration, scale and alignment of one split's forecasts (rows × 3·H, q25 block first)."""
    k = np.arange(1, horizon + 1)
    tgt = pos[:, None] + k[None, :]
    y = np.where(tgt < w.size, w[np.minimum(tgt, w.size - 1)], np.nan)  # NaN past the grid or in gaps
    q25, q50, q75 = (fc[:, i * horizon : (i + 1) * horizon] for i in range(3))
    ok = np.isfinite(y)
    now = w[pos][:, None]

    def share(below: np.ndarray) -> list[float]:
        return [float(np.mean(below[ok[:, j], j])) for j in range(horizon)]

    def mean_by_lead(v: np.ndarray) -> list[float]:
        return [float(np.mean(v[ok[:, j], j])) for j in range(horizon)]

    cov25, cov50, cov75 = share(y < q25), share(y < q50), share(y < q75)
    mae = mean_by_lead(np.abs(y - q50))
    pers = mean_by_lead(np.abs(y - now))
    width = [float(np.mean(q75[:, j] - q25[:, j])) for j in range(horizon)]
    a1 = np.isfinite(w[pos])
    return {
        "rows": int(pos.size),
        "intake_mean_m3h": float(np.nanmean(w[pos])),
        "intake_std_m3h": float(np.nanstd(w[pos])),
        "below_q25": cov25,
        "below_q50": cov50,
        "below_q75": cov75,
        "inside_q25_q75_mean": float(np.mean(np.array(cov75) - np.array(cov25))),
        "q50_mae_m3h": mae,
        "persistence_mae_m3h": pers,
        "width_q25_q75_m3h": width,
        "lead1_q50_mae_vs_issue_step_m3h": float(np.mean(np.abs(q50[a1, 0] - w[pos][a1]))),
        "lead1_q50_mae_vs_next_step_m3h": mae[0],
        "imputed_row_lead_share": float(imputed.mean()),
        "imputed_rows_any_lead_share": float(imputed.any(axis=1).mean()),
        "imputed_share_by_lead": [float(v) for v in imputed.mean(axis=0)],
    }


def imputed_mask(w: np.ndarray, t0: int, pos: np.ndarray, data_forecast: Path, horizon: int) -> np.ndarray:
    """(rows, H): True where the forecaster's features for that row and lead had a gap."""
    f = load_forecaster(data_forecast, "gbt")
    out = np.zeros((pos.size, horizon), dtype=bool)
    for a, k in enumerate(f.leads[:horizon]):
        x = f.design(w, t0, pos, k, None)
        out[:, a] = ~np.isfinite(x).all(axis=1)
    return out


def normaliser_view(
    bank_train: Any, bank_test: Any, inflow_tr: np.ndarray, inflow_te: np.ndarray
) -> dict[str, Any]:
    """What the running observation normaliser does to the 60 forecast inputs (and the intake)."""
    x_tr = np.column_stack([inflow_tr, bank_train])
    x_te = np.column_stack([inflow_te, bank_test])
    mean, std = x_tr.mean(axis=0), np.sqrt(x_tr.var(axis=0) + 1e-8)
    z_te = (x_te - mean) / std
    z_tr = (x_tr - mean) / std
    corr = np.corrcoef(z_tr, rowvar=False)
    eig = np.sort(np.linalg.eigvalsh(corr))[::-1]
    # the same inputs as differences from the current intake (the 2nd variant)
    d_tr = bank_train - inflow_tr[:, None]
    d_te = bank_test - inflow_te[:, None]
    d_std = np.sqrt(d_tr.var(axis=0) + 1e-8)
    zd_te = (d_te - d_tr.mean(axis=0)) / d_std
    corr_d = np.corrcoef(np.column_stack([z_tr[:, 0], (d_tr - d_tr.mean(axis=0)) / d_std]), rowvar=False)
    eig_d = np.sort(np.linalg.eigvalsh(corr_d))[::-1]
    return {
        "train_mean_m3h": {"inflow": float(mean[0]), "fc_mean_of_columns": float(mean[1:].mean())},
        "train_std_m3h": {"inflow": float(std[0]), "fc_mean_of_columns": float(std[1:].mean())},
        "test_z_mean": {"inflow": float(z_te[:, 0].mean()), "fc_mean_of_columns": float(z_te[:, 1:].mean())},
        "test_z_std": {
            "inflow": float(z_te[:, 0].std()),
            "fc_mean_of_columns": float(z_te[:, 1:].std(axis=0).mean()),
        },
        "test_share_beyond_clip": float(np.mean(np.abs(z_te) > OBS_CLIP)),
        "train_share_beyond_clip": float(np.mean(np.abs(z_tr) > OBS_CLIP)),
        "corr_inflow_vs_fc_min": float(corr[0, 1:].min()),
        "first_component_variance_share": float(eig[0] / eig.sum()),
        "components_for_99pct": int(np.searchsorted(np.cumsum(eig) / eig.sum(), 0.99) + 1),
        "diff_inputs": {
            "std_m3h_mean_of_columns": float(d_std.mean()),
            "test_z_std_mean_of_columns": float(zd_te.std(axis=0).mean()),
            "test_share_beyond_clip": float(np.mean(np.abs(zd_te) > OBS_CLIP)),
            "first_component_variance_share": float(eig_d[0] / eig_d.sum()),
            "components_for_99pct": int(np.searchsorted(np.cumsum(eig_d) / eig_d.sum(), 0.99) + 1),
        },
    }


def capacity_view(emulator_dir: Path, data_dir: Path) -> dict[str, Any]:
    """Test steps where every online pump at full power cannot keep up with the intake."""
    emu = load_emulator(emulator_dir)
    st = emu.station
    bank = load_bank(data_dir, st, "none").select("test")
    rows = np.concatenate([np.arange(a, a + n) for a, n in zip(bank.start, bank.length, strict=True)])
    inflow, online = bank.inflow_m3h[rows], bank.online[rows]
    out: dict[str, Any] = {"test_steps": int(rows.size)}
    for lvl in (st.levels.setpoint_m, st.levels.alarm_m):
        h = np.full(rows.size, lvl)
        p = emu.power.from_setpoint(np.ones_like(online, dtype=float), online, h)
        q = emu.outflow_m3h(p, h)
        out[f"at_{lvl:g}_m"] = {
            "capacity_min_m3h": float(q.min()),
            "capacity_median_m3h": float(np.median(q)),
            "steps_intake_above_capacity": int((inflow > q).sum()),
            "intake_max_m3h": float(inflow.max()),
        }
    rise = np.diff(inflow)
    out["intake_rise_per_step_p999_m3h"] = float(np.quantile(rise, 0.999))
    out["intake_rise_per_step_max_m3h"] = float(rise.max())
    return out


def init_shares(data_dir: Path, emulator_dir: Path, rows: int = 20_000, seed: int = 0) -> dict[str, Any]:
    """Per observation variant: the share of a first-layer unit's input variance that comes from the
    level column and from the intake-like columns (intake + forecasts), at the trainer's
    initialisation, on normalised training observations (set-points from the record)."""
    station = load_emulator(emulator_dir).station
    out: dict[str, Any] = {}
    for variant in ("none", "probabilistic", "perfect"):
        bank = load_bank(data_dir, station, variant).select("train")
        idx = np.concatenate([np.arange(a, a + n) for a, n in zip(bank.start, bank.length, strict=True)])
        idx = np.random.default_rng(seed).choice(idx, size=min(rows, idx.size), replace=False)
        layout = ObsLayout.standard(station, variant, bank.horizon)
        src = ObsSource(
            bank.level_m[idx],
            bank.online[idx].astype(float),
            bank.inflow_m3h[idx],
            bank.power_kw[idx] / np.asarray(layout.rated_kw),
            bank.forecast[idx],
        )
        x = layout.fill(np.empty((idx.size, layout.obs_dim)), src)
        z = np.clip((x - x.mean(axis=0)) / np.sqrt(x.var(axis=0) + 1e-8), -OBS_CLIP, OBS_CLIP)
        net = NetLayout(layout.obs_dim, station.n_pumps, (64, 64))
        w0 = net.policy_weights(net.init(np.random.default_rng(seed), np.float64))["pi_w0"]
        sl = layout.slices
        intake = np.zeros(layout.obs_dim, dtype=bool)
        intake[sl["inflow"]] = True
        if "forecast" in sl:
            intake[sl["forecast"]] = True
        level = np.zeros(layout.obs_dim, dtype=bool)
        level[sl["level"]] = True
        total = (z @ w0).var(axis=0)
        out[variant] = {
            "obs_dim": layout.obs_dim,
            "intake_like_columns": int(intake.sum()),
            "level_share_of_unit_input_variance": float(
                np.mean((z[:, level] @ w0[level]).var(axis=0) / total)
            ),
            "intake_share_of_unit_input_variance": float(
                np.mean((z[:, intake] @ w0[intake]).var(axis=0) / total)
            ),
        }
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path, required=True)
    ap.add_argument("--forecast", type=Path, required=True)
    ap.add_argument("--emulator", type=Path, required=True)
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args()

    raw, _ = io.load_grid_inflow(args.data)
    s, _ = ft.uniform_series(raw)
    w = s.to_numpy(dtype=float)
    t0 = int(s.index[0].value)
    eps = io.load_episodes(args.data)
    assert eps is not None
    fcf = pd.read_parquet(args.data / io.FORECASTS)
    horizon = sum(1 for c in fcf.columns if str(c).startswith("fc_q50_"))
    cols = fc_columns(STATE_QUANTILES, horizon)
    merged = eps[["episode_id", "step", "timestamp", "split", "inflow_m3h"]].merge(
        fcf[["episode_id", "step", *cols]], on=["episode_id", "step"], how="left"
    )
    pos = episode_positions(pd.DatetimeIndex(s.index), merged)
    fc = merged[cols].to_numpy(dtype=float)
    doc: dict[str, Any] = {"data": str(args.data), "horizon": horizon, "splits": {}}
    masks = {sp: (merged["split"] == sp).to_numpy() for sp in ("train", "test")}
    # the out-of-fold blocks as episode_forecasts cuts them (consecutive in time, by rows)
    train_eps = merged[masks["train"]]
    starts = train_eps.groupby("episode_id")["timestamp"].min().sort_values()
    sizes = train_eps.groupby("episode_id").size().reindex(starts.index).to_numpy()
    cum = np.cumsum(sizes) / sizes.sum()
    n_folds = int(json.loads((args.forecast / "episodes_forecasts.json").read_text())["n_folds"])
    fold_of = np.minimum((np.concatenate([[0.0], cum[:-1]]) * n_folds).astype(int), n_folds - 1)
    row_fold = merged["episode_id"].map(dict(zip(starts.index, fold_of, strict=True))).to_numpy()
    for b in range(n_folds):
        masks[f"train fold {b + 1}/{n_folds}"] = masks["train"] & (row_fold == b)
    for sp, m in masks.items():
        imp = imputed_mask(w, t0, pos[m], args.forecast, horizon)
        doc["splits"][sp] = split_figures(w, pos[m], fc[m], horizon, imp)
        ts = pd.DatetimeIndex(merged.loc[m, "timestamp"])
        doc["splits"][sp]["period"] = [str(ts.min().date()), str(ts.max().date())]
    inflow = merged["inflow_m3h"].to_numpy(dtype=float)
    doc["normaliser"] = normaliser_view(
        fc[masks["train"]], fc[masks["test"]], inflow[masks["train"]], inflow[masks["test"]]
    )
    doc["capacity"] = capacity_view(args.emulator, args.data)
    doc["init_shares"] = init_shares(args.data, args.emulator)
    rep = args.forecast / "episodes_forecasts.json"
    if rep.is_file():
        doc["episode_forecasts_report"] = {
            k: v
            for k, v in json.loads(rep.read_text()).items()
            if k in ("rows", "imputed_row_leads", "n_folds")
        }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(doc, indent=1) + "\n")
    for sp, d in doc["splits"].items():
        print(
            f"{sp} ({d['period'][0]} … {d['period'][1]}): rows {d['rows']}, intake {d['intake_mean_m3h']:.0f}±{d['intake_std_m3h']:.0f} m3/h; "
            f"below q25/q50/q75 at k=1 {d['below_q25'][0]:.3f}/{d['below_q50'][0]:.3f}/{d['below_q75'][0]:.3f}, "
            f"at k=H {d['below_q25'][-1]:.3f}/{d['below_q50'][-1]:.3f}/{d['below_q75'][-1]:.3f}; "
            f"q50 MAE k=1 {d['q50_mae_m3h'][0]:.0f} k=H {d['q50_mae_m3h'][-1]:.0f} "
            f"(persistence {d['persistence_mae_m3h'][0]:.0f}/{d['persistence_mae_m3h'][-1]:.0f}); "
            f"width k=1 {d['width_q25_q75_m3h'][0]:.0f} k=H {d['width_q25_q75_m3h'][-1]:.0f}; "
            f"lead-1 q50 vs issue step {d['lead1_q50_mae_vs_issue_step_m3h']:.0f}; "
            f"imputed row-leads {d['imputed_row_lead_share']:.3%} (rows with any {d['imputed_rows_any_lead_share']:.3%})"
        )
    print(json.dumps(doc["normaliser"], indent=1))
    print(json.dumps(doc["capacity"], indent=1))
    print(json.dumps(doc["init_shares"], indent=1))


if __name__ == "__main__":
    main()
