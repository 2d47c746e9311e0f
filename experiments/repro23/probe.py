"""Issue 23: does the form of the forecast inputs slow how a [64, 64] network learns the level? (no RL)

    python experiments/repro23/probe.py --data out/repro23/data --out experiments/repro23/results/probe.json

A supervised stand-in for the policy's first job: the outflow [m³/h] that meets the recorded
intake of the next H steps and brings the level back to the set-point over them,

    q* = mean(W[t+1 … t+H]) + (h − h_set) · A / (H · Δt)

(A: the tank's area at the set-point [m²]). The same network as the policy ([64, 64] ReLU,
orthogonal initialisation with gain √2), the same optimiser and step size (Adam, 1.5e-4,
Appendix B), minibatch 250, the trainer's normalisation (train-row mean/std, clip ±5) —
on each observation form: none, probabilistic (q25/q50/q75), q50 only, delta (q − W), perfect.
After 1k … 30k gradient steps (30 per PPO iteration: 30k = 1,000 iterations), on the test
rows: the RMSE [m³/h], and the slopes the network learned against the true ones — per metre
of level (A / (H·Δt)) and per m³/h of intake added to the intake and every forecast column (1).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np
import torch

from wetwell.config import default_station_path, load_station
from wetwell.emulator.episodes import load_bank
from wetwell.observation import ObsLayout, ObsSource
from wetwell.station.tank import TankGeometry
from wetwell.sweep.inputs import forecast_input_layout

FORMS = ("none", "probabilistic", "q50", "delta", "perfect")
CHECK = (1_000, 3_000, 10_000, 30_000)


def rows_of(bank: Any, horizon: int) -> np.ndarray:
    """Rows with H recorded steps after them inside their episode."""
    return np.concatenate(
        [np.arange(a, a + n - horizon) for a, n in zip(bank.start, bank.length, strict=True)]
    )


def observe(bank: Any, layout: ObsLayout, idx: np.ndarray, level_m: np.ndarray, dq_m3h: float) -> np.ndarray:
    """Observations of rows ``idx`` at ``level_m``, with ``dq_m3h`` added to the intake and every forecast."""
    src = ObsSource(
        level_m,
        bank.online[idx].astype(float),
        bank.inflow_m3h[idx] + dq_m3h,
        bank.power_kw[idx] / np.asarray(layout.rated_kw),
        bank.forecast[idx] + dq_m3h,
    )
    return layout.fill(np.empty((idx.size, layout.obs_dim)), src)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path, required=True)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--steps", type=int, default=CHECK[-1])
    args = ap.parse_args()
    torch.set_num_threads(1)
    st = load_station(default_station_path())
    dt_s, h_set = st.step_s, st.levels.setpoint_m
    tank = TankGeometry.from_station(st)
    area_m2 = float(tank.area_m2(h_set))
    banks = {v: load_bank(args.data, st, v) for v in ("none", "probabilistic", "perfect")}
    horizon = banks["probabilistic"].horizon
    slope_level = area_m2 / (horizon * dt_s) * 3600.0  # [m³/h per m]
    doc: dict[str, Any] = {"area_m2": area_m2, "true_slope_per_m_level": slope_level, "forms": {}}
    rng = np.random.default_rng(args.seed)
    for form in FORMS:
        variant = form if form in banks else "probabilistic"
        bank = banks[variant]
        layout = (
            forecast_input_layout(st, horizon, form)
            if form in ("q50", "delta")
            else ObsLayout.standard(st, variant, horizon)
        )
        split = {sp: bank.select(sp) for sp in ("train", "test")}
        sets = {}
        for sp, b in split.items():
            idx = rows_of(b, horizon)
            idx = np.sort(
                np.random.default_rng(args.seed).choice(idx, size=min(idx.size, 60_000), replace=False)
            )
            fut = bank.inflow_m3h[idx[:, None] + np.arange(1, horizon + 1)[None, :]].mean(axis=1)
            target = fut + (bank.level_m[idx] - h_set) * slope_level

            sets[sp] = (idx, target)
        idx, y = sets["train"]
        x = observe(bank, layout, idx, bank.level_m[idx], 0.0)
        mean, std = x.mean(axis=0), np.sqrt(x.var(axis=0) + 1e-8)
        y_mean, y_std = y.mean(), y.std()

        def norm(a: np.ndarray, mean: np.ndarray = mean, std: np.ndarray = std) -> torch.Tensor:
            return torch.as_tensor(np.clip((a - mean) / std, -5.0, 5.0), dtype=torch.float32)

        torch.manual_seed(args.seed)
        net = torch.nn.Sequential(
            torch.nn.Linear(layout.obs_dim, 64),
            torch.nn.ReLU(),
            torch.nn.Linear(64, 64),
            torch.nn.ReLU(),
            torch.nn.Linear(64, 1),
        )
        for m in net:
            if isinstance(m, torch.nn.Linear):
                torch.nn.init.orthogonal_(m.weight, gain=float(np.sqrt(2.0)))
                torch.nn.init.zeros_(m.bias)
        opt = torch.optim.Adam(net.parameters(), lr=1.5e-4)
        xt, yt = norm(x), torch.as_tensor((y - y_mean) / y_std, dtype=torch.float32)
        idx_te, y_te = sets["test"]
        lv_te = bank.level_m[idx_te]
        x_te = norm(observe(bank, layout, idx_te, lv_te, 0.0))
        x_up = norm(observe(bank, layout, idx_te, lv_te + 0.1, 0.0))
        x_wet = norm(observe(bank, layout, idx_te, lv_te, 500.0))
        out = []
        for step in range(1, args.steps + 1):
            b = torch.as_tensor(rng.integers(0, xt.shape[0], 250))
            loss = torch.mean((net(xt[b])[:, 0] - yt[b]) ** 2)
            opt.zero_grad()
            loss.backward()
            opt.step()
            if step in CHECK:
                with torch.no_grad():
                    p = net(x_te)[:, 0].numpy() * y_std + y_mean
                    up = net(x_up)[:, 0].numpy() * y_std + y_mean
                    wet = net(x_wet)[:, 0].numpy() * y_std + y_mean
                out.append(
                    {
                        "steps": step,
                        "test_rmse_m3h": float(np.sqrt(np.mean((p - y_te) ** 2))),
                        "slope_per_m_level": float(np.mean(up - p) / 0.1),
                        "slope_per_m3h_intake": float(np.mean(wet - p) / 500.0),
                    }
                )
        doc["forms"][form] = {"obs_dim": layout.obs_dim, "checks": out}
        print(
            f"{form:14s} obs {layout.obs_dim:3d}: "
            + "; ".join(
                f"{c['steps']}: RMSE {c['test_rmse_m3h']:.0f}, level slope {c['slope_per_m_level']:.0f}, "
                f"intake slope {c['slope_per_m3h_intake']:.2f}"
                for c in out
            )
            + f" (true level slope {slope_level:.0f})",
            flush=True,
        )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(doc, indent=1) + "\n")


if __name__ == "__main__":
    main()
