"""Issue 23, step 2: every policy of the ablation sweep on the emulator and on the physics; table and curves.

    python experiments/repro23/evaluate_runs.py --sweep out/repro23-sweep \
        --table experiments/repro23/results/ablation.md --figure docs/ppo_ablation.png

Each finished job's final policy runs as ``wetwell evaluate`` runs an agent — under the
``SafetySupervisor`` with the built-in tag map's limits, on the 13 test episodes, full length,
from their recorded levels — on the learned emulator and on the virtual station's physics
(``wetwell.evaluate.scenarios.run_episode``, ``wetwell.evaluate.kpis.figures``); today's rules
run once on both for the reference. A job's figures are cached in its folder
(``physics_eval.json``). The table gives, per setting, the median and [q25, q75] across seeds;
the figure the deterministic evaluations during training (``curves.csv``), one line per seed.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from wetwell.alarm import above_alarm
from wetwell.config import Station
from wetwell.control.ppo.policy import PolicyController, load_policy
from wetwell.control.rules import RuleController
from wetwell.emulator.model import Emulator, load_emulator
from wetwell.emulator.plant import EmulatorPlant
from wetwell.evaluate.evaluate import deployed_limits
from wetwell.evaluate.kpis import figures
from wetwell.evaluate.scenarios import Supervised, TestEpisode, load_test_episodes, run_episode
from wetwell.observation import ObsLayout
from wetwell.station.plant import VirtualStation
from wetwell.sweep.inputs import forecast_input_layout

KEEP = ("alarm_records", "alarm_events", "energy_mwh", "level_mean_m", "level_std_m", "starts_per_day")
COLS = (*KEEP, "episodes_with_alarm")
CACHE = "physics_eval.json"
SIDES = ("emulator", "physics")


def run_both(
    station: Station, emulator: Emulator, episodes: list[TestEpisode], make: Any, variant: str | None
) -> dict[str, dict[str, Any]]:
    out = {}
    for side in SIDES:
        rs = []
        for ep in episodes:
            plant = EmulatorPlant(emulator) if side == "emulator" else VirtualStation(station)
            rs.append(run_episode(plant, make(), ep, variant, estimates_spill=side == "physics"))
        f = figures(station, rs)
        out[side] = {k: f[k] for k in KEEP} | {
            "takeovers_per_day": f["takeovers_per_day"],
            # the paper's count (its episodes end at the first alarm): test episodes with one
            "episodes_with_alarm": int(sum(bool(above_alarm(r.level_m, station.levels).any()) for r in rs)),
            "episodes": len(rs),
        }
    return out


def setting_of(job: dict[str, Any]) -> str:
    """A short name of a job's setting (its axes but the seed)."""
    cfg, ppo = job["config"], job["config"]["ppo"]
    parts = [cfg["forecasts"]]
    inputs = cfg["env_options"].get("forecast_inputs")
    if inputs:
        parts.append(f"inputs {inputs}")
    to_end = cfg["env_options"].get("terminate_on_alarm") is False
    if to_end:
        parts.append("trained to the episode's end")
    lr = ppo["learning_rate"] != 1.5e-4 or ppo["lr_final_frac"] != 0.1
    c2 = ppo["reward"]["c2"] != 0.4
    start = ppo["reward"]["start_cost"] != 0
    if lr and c2 and start:
        parts.append("all three")
    else:
        parts += [
            s
            for s, on in (
                ("+ step size", lr),
                ("+ c2 = 4", c2),
                ("+ start price", start),
            )
            if on
        ]
    if len(parts) == 1 + bool(inputs) + to_end:
        parts.append("Appendix B")
    return ", ".join(parts)


def evaluate_job(
    folder: Path, station: Station, emulator: Emulator, episodes: dict[str, list[TestEpisode]], limits: Any
) -> dict[str, Any] | None:
    cache = folder / CACHE
    if cache.is_file():
        cached: dict[str, Any] = json.loads(cache.read_text())
        return cached
    result_path, job_path = folder / "result.json", folder / "job.json"
    if not result_path.is_file():
        return None
    result, job = json.loads(result_path.read_text()), json.loads(job_path.read_text())
    if result.get("status") != "done":
        return None
    variant = job["config"]["forecasts"]
    policy = load_policy(folder / "run" / "policy", station)
    inputs = job["config"]["env_options"].get("forecast_inputs")
    if inputs:
        horizon = episodes["probabilistic"][0].forecasts["probabilistic"].shape[2]
        layout = forecast_input_layout(station, horizon, inputs)
    else:
        layout = ObsLayout.for_names(station, policy.meta.obs_names)
    ctl = PolicyController(policy, layout.encode, layout.names)
    t0 = time.perf_counter()
    doc = {
        "job_id": result["job_id"],
        "seed": result["seed"],
        "setting": setting_of(job),
        "forecasts": variant,
        "raw_final_emulator": result["eval"],
        "tail": result["tail"],
        "train_wall_s": result["train"]["wall_s"],
        **run_both(station, emulator, episodes[variant], lambda: Supervised(ctl, limits), variant),
    }
    doc["eval_seconds"] = time.perf_counter() - t0
    cache.write_text(json.dumps(doc, indent=1) + "\n")
    return doc


def cell(values: list[float], fmt: str) -> str:
    v = np.asarray(values, dtype=float)
    if v.size == 1:
        return format(v[0], fmt)
    q25, q50, q75 = np.percentile(v, [25, 50, 75])
    return f"{format(q50, fmt)} [{format(q25, fmt)}–{format(q75, fmt)}]"


def table(docs: list[dict[str, Any]], rules: dict[str, Any], order: list[str]) -> str:
    rows = [
        "| setting | seeds | emulator: alarm records | emulator: episodes with an alarm | emulator: MWh "
        "| emulator: level [m] | emulator: starts/day | physics: alarm records | physics: episodes with an alarm "
        "| physics: MWh | physics vs rules | physics: starts/day "
        "| training tail (raw, emulator): alarm records q50 / MWh q50 |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    r_e, r_p = rules["emulator"], rules["physics"]
    rows.append(
        f"| rules | – | {r_e['alarm_records']} | {r_e['episodes_with_alarm']} of {r_e['episodes']} | "
        f"{r_e['energy_mwh']:.1f} | {r_e['level_mean_m']:.2f} | {r_e['starts_per_day']:.1f} | "
        f"{r_p['alarm_records']} | {r_p['episodes_with_alarm']} of {r_p['episodes']} | {r_p['energy_mwh']:.1f} | – | "
        f"{r_p['starts_per_day']:.1f} | – |"
    )
    by = {s: [d for d in docs if d["setting"] == s] for s in order}
    for s, ds in by.items():
        if not ds:
            continue
        e = {k: [d["emulator"][k] for d in ds] for k in COLS}
        p = {k: [d["physics"][k] for d in ds] for k in COLS}
        vs = [100.0 * (x / r_p["energy_mwh"] - 1.0) for x in p["energy_mwh"]]
        tail_a = [d["tail"]["alarms_q50"] for d in ds]
        tail_e = [d["tail"]["energy_kwh_q50"] / 1000.0 for d in ds]
        rows.append(
            f"| {s} | {len(ds)} | {cell(e['alarm_records'], '.0f')} | {cell(e['episodes_with_alarm'], '.1f')} | "
            f"{cell(e['energy_mwh'], '.1f')} | {cell(e['level_mean_m'], '.2f')} | {cell(e['starts_per_day'], '.1f')} | "
            f"{cell(p['alarm_records'], '.0f')} | {cell(p['episodes_with_alarm'], '.1f')} | "
            f"{cell(p['energy_mwh'], '.1f')} | {cell(vs, '+.1f')} % | "
            f"{cell(p['starts_per_day'], '.1f')} | {cell(tail_a, '.0f')} / {cell(tail_e, '.1f')} |"
        )
    return "\n".join(rows) + "\n"


PANELS = (
    (
        "the three agents, Appendix B",
        ["none, Appendix B", "probabilistic, Appendix B", "perfect, Appendix B"],
    ),
    (
        "probabilistic agent: each departure",
        [
            "probabilistic, Appendix B",
            "probabilistic, + step size",
            "probabilistic, + c2 = 4",
            "probabilistic, + start price",
            "probabilistic, all three",
        ],
    ),
    (
        "probabilistic agent: inputs, training to the end (Appendix B)",
        [
            "probabilistic, Appendix B",
            "probabilistic, inputs q50, Appendix B",
            "probabilistic, inputs delta, Appendix B",
            "probabilistic, trained to the episode's end, Appendix B",
            "none, Appendix B",
        ],
    ),
)


def curves_figure(sweep: Path, docs: list[dict[str, Any]], rules: dict[str, Any], path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, len(PANELS), figsize=(4.2 * len(PANELS), 6.4), sharex=True, sharey="row")
    colors = plt.get_cmap("tab10").colors
    for j, (title, settings) in enumerate(PANELS):
        for c, s in enumerate(settings):
            first = True
            for d in (d for d in docs if d["setting"] == s):
                cv = pd.read_csv(sweep / "jobs" / d["job_id"] / "run" / "curves.csv").dropna(
                    subset=["eval_alarms"]
                )
                kw = {"color": colors[c], "lw": 1.0, "alpha": 0.85, "label": s if first else None}
                axes[0, j].plot(cv["iteration"], cv["eval_alarms"], **kw)
                axes[1, j].plot(cv["iteration"], cv["eval_energy_kwh"] / 1000.0, **kw)
                first = False
        axes[0, j].set_title(title, fontsize=9)
        axes[0, j].legend(fontsize=7, loc="upper right")
        axes[1, j].axhline(rules["emulator"]["energy_mwh"], color="k", ls=":", lw=0.8)
        axes[0, j].axhline(rules["emulator"]["alarm_records"], color="k", ls=":", lw=0.8)
        axes[1, j].set_xlabel("iteration")
        for ax in axes[:, j]:
            ax.grid(alpha=0.3)
    axes[0, 0].set_ylabel("alarm records (test, emulator, raw)")
    axes[1, 0].set_ylabel("energy [MWh] (test, emulator, raw)")
    axes[0, 0].set_yscale("symlog", linthresh=10)
    fig.suptitle(
        "deterministic evaluations during training; dotted: today's rules; one line per seed", fontsize=9
    )
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sweep", type=Path, required=True)
    ap.add_argument("--data", type=Path, default=None, help="default: the jobs' own data folder")
    ap.add_argument("--table", type=Path, default=None)
    ap.add_argument("--figure", type=Path, default=None)
    args = ap.parse_args()
    folders = sorted(p for p in (args.sweep / "jobs").iterdir() if (p / "result.json").is_file())
    first = json.loads((folders[0] / "job.json").read_text())["config"]
    data = args.data or Path(first["data"])
    emulator = load_emulator(first["emulator"])
    station = emulator.station
    limits, _ = deployed_limits(station)
    episodes = {v: load_test_episodes(data, station, [v]) for v in ("none", "probabilistic", "perfect")}
    rules_path = args.sweep / "rules_eval.json"
    if rules_path.is_file():
        rules = json.loads(rules_path.read_text())
    else:
        rules = run_both(station, emulator, episodes["none"], RuleController, None)
        rules_path.write_text(json.dumps(rules, indent=1) + "\n")
    docs = []
    for f in folders:
        d = evaluate_job(f, station, emulator, episodes, limits)
        if d is not None:
            docs.append(d)
            print(
                f"{d['setting']} seed {d['seed']}: emulator {d['emulator']['alarm_records']} alarm records, "
                f"{d['emulator']['energy_mwh']:.1f} MWh; physics {d['physics']['alarm_records']}, "
                f"{d['physics']['energy_mwh']:.1f} MWh",
                flush=True,
            )
    order = list(dict.fromkeys(s for _, ss in PANELS for s in ss))
    order += sorted({d["setting"] for d in docs} - set(order))
    md = table(docs, rules, order)
    print(md)
    if args.table is not None:
        args.table.parent.mkdir(parents=True, exist_ok=True)
        args.table.write_text(md)
        (args.table.with_suffix(".json")).write_text(
            json.dumps({"rules": rules, "jobs": docs}, indent=1) + "\n"
        )
    if args.figure is not None:
        curves_figure(args.sweep, docs, rules, args.figure)


if __name__ == "__main__":
    main()
