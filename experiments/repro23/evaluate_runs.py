"""Issue 23, step 2: every policy of the ablation sweep on the emulator and on the physics; table and curves.

    python experiments/repro23/evaluate_runs.py --sweep out/repro23-sweep \
        --table experiments/repro23/results/ablation.md --figure docs/ppo_ablation.png --docs docs/ppo.md

Each finished job's final policy runs as ``wetwell evaluate`` runs an agent — under the
``SafetySupervisor`` with the built-in tag map's limits, on the 13 test episodes, full length,
from their recorded levels — on the learned emulator and on the virtual station's physics
(``wetwell.evaluate.scenarios.run_episode``, ``wetwell.evaluate.kpis.figures``); today's rules
run once on both for the reference. A job's figures are cached in its folder
(``physics_eval.json``). The table gives, per setting, the median and [q25, q75] across seeds;
the figure the deterministic evaluations during training (``curves.csv``), one line per seed.
``--docs`` writes the short table and the per-seed lines into ``docs/ppo.md`` between its
``<!-- ablation-table -->`` and ``<!-- ablation-seeds -->`` markers (the prose around them is
written by hand from these).

The sweep's folder lives outside git and does not outlast the machine, while the ablation
takes longer than one session: every evaluated job is also archived in git
(``--archive``, default ``experiments/repro23/results/jobs/<job id>.json``: its figures, its
evaluation curve, its ``job.json`` and ``result.json``, and a fingerprint of the data and
emulator it trained on). The table and the figure are made from the archive, so jobs of
earlier sessions stay in them; a job whose data fingerprint differs from the current data's
is left out and named. ``--restore`` writes the archived jobs' ``job.json`` and
``result.json`` back into the sweep folder, so a re-run of the sweep skips them (the job id
holds absolute paths: it matches when the data folder is at the same place).
"""

from __future__ import annotations

import argparse
import hashlib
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


ARCHIVE = Path(__file__).parent / "results" / "jobs"


def data_fingerprint(data: Path, emulator: Path) -> str:
    """SHA-256 (16 hex) of the values the agents train on: episodes, episode forecasts, emulator model."""
    h = hashlib.sha256()
    for name in ("episodes.parquet", "forecasts.parquet"):
        frame = pd.read_parquet(data / name)
        h.update(name.encode())
        h.update(pd.util.hash_pandas_object(frame, index=True).to_numpy().tobytes())
    for name in ("model.json", "outflow.lgb.txt"):
        path = emulator / name
        if path.is_file():
            h.update(path.read_bytes())
    return h.hexdigest()[:16]


def archive_job(folder: Path, doc: dict[str, Any], fingerprint: str, archive: Path) -> Path:
    """``archive/<job id>.json``: the job's figures, evaluation curve, job and result documents."""
    cv = pd.read_csv(folder / "run" / "curves.csv").dropna(subset=["eval_alarms"])
    curve = {
        c: cv[c].tolist()
        for c in ("iteration", "eval_reward", "eval_alarms", "eval_energy_kwh")
        if c in cv.columns
    }
    record = {
        **doc,
        "data_fingerprint": fingerprint,
        "curve": curve,
        "job_json": json.loads((folder / "job.json").read_text()),
        "result_json": json.loads((folder / "result.json").read_text()),
    }
    archive.mkdir(parents=True, exist_ok=True)
    path = archive / f"{doc['job_id']}.json"
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(record, indent=1) + "\n")
    tmp.replace(path)
    return path


def read_archive(archive: Path, fingerprint: str) -> tuple[list[dict[str, Any]], list[str]]:
    """The archived jobs trained on data of ``fingerprint``, one per (setting, seed); the others named."""
    docs: dict[tuple[str, int], dict[str, Any]] = {}
    left_out = []
    for path in sorted(archive.glob("*.json")) if archive.is_dir() else []:
        d = json.loads(path.read_text())
        if d.get("data_fingerprint") != fingerprint:
            left_out.append(
                f"{path.name} ({d.get('setting')}, seed {d.get('seed')}): other data {d.get('data_fingerprint')}"
            )
            continue
        key = (d["setting"], int(d["seed"]))
        if key in docs:
            left_out.append(f"{path.name}: a second job of {key} (kept {docs[key]['job_id']})")
            continue
        docs[key] = d
    return list(docs.values()), left_out


def restore(archive: Path, sweep: Path, fingerprint: str) -> int:
    """Write archived jobs' job.json and result.json into ``sweep/jobs/<id>/`` where missing."""
    n = 0
    for d in read_archive(archive, fingerprint)[0]:
        folder = sweep / "jobs" / d["job_id"]
        if (folder / "result.json").is_file():
            continue
        folder.mkdir(parents=True, exist_ok=True)
        (folder / "job.json").write_text(json.dumps(d["job_json"], indent=1) + "\n")
        (folder / "result.json").write_text(json.dumps(d["result_json"], indent=1) + "\n")
        n += 1
    return n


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
        "| raw final (emulator): alarm records / MWh | training tail (raw, emulator): alarm records q50 / MWh q50 |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    r_e, r_p = rules["emulator"], rules["physics"]
    rows.append(
        f"| rules | – | {r_e['alarm_records']} | {r_e['episodes_with_alarm']} of {r_e['episodes']} | "
        f"{r_e['energy_mwh']:.1f} | {r_e['level_mean_m']:.2f} | {r_e['starts_per_day']:.1f} | "
        f"{r_p['alarm_records']} | {r_p['episodes_with_alarm']} of {r_p['episodes']} | {r_p['energy_mwh']:.1f} | – | "
        f"{r_p['starts_per_day']:.1f} | – | – |"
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
        raw_a = [d["raw_final_emulator"]["alarms"] for d in ds]
        raw_e = [d["raw_final_emulator"]["energy_kwh"] / 1000.0 for d in ds]
        rows.append(
            f"| {s} | {len(ds)} | {cell(e['alarm_records'], '.0f')} | {cell(e['episodes_with_alarm'], '.1f')} | "
            f"{cell(e['energy_mwh'], '.1f')} | {cell(e['level_mean_m'], '.2f')} | {cell(e['starts_per_day'], '.1f')} | "
            f"{cell(p['alarm_records'], '.0f')} | {cell(p['episodes_with_alarm'], '.1f')} | "
            f"{cell(p['energy_mwh'], '.1f')} | {cell(vs, '+.1f')} % | "
            f"{cell(p['starts_per_day'], '.1f')} | {cell(raw_a, '.0f')} / {cell(raw_e, '.1f')} | "
            f"{cell(tail_a, '.0f')} / {cell(tail_e, '.1f')} |"
        )
    return "\n".join(rows) + "\n"


def short_table(docs: list[dict[str, Any]], rules: dict[str, Any], order: list[str]) -> str:
    """The table of ``docs/ppo.md``: raw policies on the emulator, supervised ones on the physics."""
    rows = [
        "| setting | seeds | raw (emulator): alarm records | raw: MWh | raw: level [m] "
        "| deployed (physics): alarm records | deployed: MWh | deployed: energy vs rules | deployed: starts/day |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    r_e, r_p = rules["emulator"], rules["physics"]
    rows.append(
        f"| rules | – | {r_e['alarm_records']:,} | {r_e['energy_mwh']:.1f} | {r_e['level_mean_m']:.2f} | "
        f"{r_p['alarm_records']:,} | {r_p['energy_mwh']:.1f} | – | {r_p['starts_per_day']:.1f} |"
    )
    for s in order:
        ds = sorted((d for d in docs if d["setting"] == s), key=lambda d: d["seed"])
        if not ds:
            continue
        raw = [d["raw_final_emulator"] for d in ds]
        p = {k: [d["physics"][k] for d in ds] for k in COLS}
        vs = [100.0 * (x / r_p["energy_mwh"] - 1.0) for x in p["energy_mwh"]]
        rows.append(
            f"| {s} | {','.join(str(d['seed']) for d in ds)} | {cell([r['alarms'] for r in raw], ',.0f')} | "
            f"{cell([r['energy_kwh'] / 1000.0 for r in raw], '.1f')} | {cell([r['level_mean_m'] for r in raw], '.2f')} | "
            f"{cell(p['alarm_records'], ',.0f')} | {cell(p['energy_mwh'], '.1f')} | {cell(vs, '+.1f')} % | "
            f"{cell(p['starts_per_day'], '.1f')} |"
        )
    return "\n".join(rows) + "\n"


def seed_lines(docs: list[dict[str, Any]], rules: dict[str, Any], order: list[str]) -> str:
    """One line per setting with each seed's raw alarm records and deployed energy against the rules."""
    r_p = rules["physics"]["energy_mwh"]
    lines = []
    for s in order:
        ds = sorted((d for d in docs if d["setting"] == s), key=lambda d: d["seed"])
        if not ds:
            continue
        seeds = ", ".join(str(d["seed"]) for d in ds)
        raw = ", ".join(f"{d['raw_final_emulator']['alarms']:,.0f}" for d in ds)
        vs = ", ".join(
            f"{100.0 * (d['physics']['energy_mwh'] / r_p - 1.0):+.1f} %".replace("-", "−") for d in ds
        )
        lines.append(
            f"- *{s}* (seed{'s' if len(ds) > 1 else ''} {seeds}): raw alarm records {raw}; "
            f"deployed energy against the rules {vs}."
        )
    return "\n".join(lines) + "\n"


def fill_between(path: Path, marker: str, text: str) -> None:
    """Replace what stands between ``<!-- marker -->`` and ``<!-- /marker -->`` in ``path``."""
    doc = path.read_text()
    start, end = f"<!-- {marker} -->\n", f"<!-- /{marker} -->"
    i, j = doc.find(start), doc.find(end)
    if i < 0 or j < i:
        raise SystemExit(f"{path}: no {start.strip()} … {end} pair to fill; add the two markers")
    path.write_text(doc[: i + len(start)] + text + doc[j:])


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


def curves_figure(docs: list[dict[str, Any]], rules: dict[str, Any], path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, len(PANELS), figsize=(4.2 * len(PANELS), 6.4), sharex=True, sharey="row")
    colors = plt.get_cmap("tab10").colors
    for j, (title, settings) in enumerate(PANELS):
        for c, s in enumerate(settings):
            first = True
            for d in (d for d in docs if d["setting"] == s):
                cv = pd.DataFrame(d["curve"])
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
    axes[0, 0].set_ylim(bottom=0)  # counts: no negative half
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
    ap.add_argument("--emulator", type=Path, default=None, help="default: the jobs' own emulator folder")
    ap.add_argument(
        "--docs", type=Path, default=None, help="fill the marked table and seed lines of this page"
    )
    ap.add_argument("--archive", type=Path, default=ARCHIVE, help="where evaluated jobs are kept in git")
    ap.add_argument(
        "--restore", action="store_true", help="put the archived jobs back into --sweep, then stop"
    )
    args = ap.parse_args()
    jobs_dir = args.sweep / "jobs"
    folders = (
        sorted(p for p in jobs_dir.iterdir() if (p / "result.json").is_file()) if jobs_dir.is_dir() else []
    )
    if args.data is None or args.emulator is None:
        if not folders:
            raise SystemExit(
                f"{jobs_dir}: no finished job to read the data folder from; give --data and --emulator"
            )
        first = json.loads((folders[0] / "job.json").read_text())["config"]
    data = args.data or Path(first["data"])
    emulator_dir = args.emulator or Path(first["emulator"])
    fingerprint = data_fingerprint(data, emulator_dir)
    print(f"data {data}, emulator {emulator_dir}: fingerprint {fingerprint}", flush=True)
    if args.restore:
        print(f"restored {restore(args.archive, args.sweep, fingerprint)} archived jobs into {jobs_dir}")
        return
    emulator = load_emulator(emulator_dir)
    station = emulator.station
    limits, _ = deployed_limits(station)
    episodes = {v: load_test_episodes(data, station, [v]) for v in ("none", "probabilistic", "perfect")}
    rules_path = args.sweep / "rules_eval.json"
    if rules_path.is_file():
        rules = json.loads(rules_path.read_text())
    else:
        rules = run_both(station, emulator, episodes["none"], RuleController, None)
        rules_path.write_text(json.dumps(rules, indent=1) + "\n")
    for f in folders:
        if (f / "run" / "curves.csv").is_file() and not (args.archive / f"{f.name}.json").is_file():
            d = evaluate_job(f, station, emulator, episodes, limits)
            if d is None:
                continue
            archive_job(f, d, fingerprint, args.archive)
            print(
                f"{d['setting']} seed {d['seed']}: emulator {d['emulator']['alarm_records']} alarm records, "
                f"{d['emulator']['energy_mwh']:.1f} MWh; physics {d['physics']['alarm_records']}, "
                f"{d['physics']['energy_mwh']:.1f} MWh",
                flush=True,
            )
    docs, left_out = read_archive(args.archive, fingerprint)
    for line in left_out:
        print(f"left out: {line}", flush=True)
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
        curves_figure(docs, rules, args.figure)
    if args.docs is not None:
        # the three agents under Appendix B first in the table; the probabilistic settings first in the lines
        agents = ["none, Appendix B", "probabilistic, Appendix B", "perfect, Appendix B"]
        fill_between(
            args.docs, "ablation-table", short_table(docs, rules, list(dict.fromkeys(agents + order)))
        )
        probabilistic = [s for s in order if s.startswith("probabilistic")]
        fill_between(
            args.docs, "ablation-seeds", seed_lines(docs, rules, list(dict.fromkeys(probabilistic + order)))
        )


if __name__ == "__main__":
    main()
