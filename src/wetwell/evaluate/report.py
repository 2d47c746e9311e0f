"""The evaluation report: ``evaluation.json`` and one self-contained HTML page.

The JSON is shaped ``{"scenarios": {NAME: {"emulator": FIGURES, "plant": FIGURES}}}``
(``history`` has the plant side only), plus the optimum's discretisation error, the
paper's table and the training quartiles. The HTML embeds its figures (PNG, base64), so
it can be mailed or archived as one file.
"""

from __future__ import annotations

import base64
import html
import io
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from wetwell.config import Station  # noqa: E402
from wetwell.emulator.checks import FITNESS_THRESHOLDS, unfit_message  # noqa: E402
from wetwell.evaluate.kpis import (  # noqa: E402
    FIGURES,
    MONEY_FIGURES,
    EpisodeResult,
    figures,
    money_figures,
    quartiles,
    saving_captured,
)
from wetwell.evaluate.scenarios import TestEpisode  # noqa: E402

#: DIGEST §7: the paper's test set (90 days), its emulator. Alarms as q25/q50/q75 where given.
PAPER_TABLE: dict[str, dict[str, Any]] = {
    "rules": {"alarms": "1671", "energy_mwh": 379.8, "vs_rules_pct": None, "level": "6.05 ± 0.39"},
    "ppo_none": {
        "alarms": "6.47 / 7.05 / 7.54",
        "energy_mwh": 464.0,
        "vs_rules_pct": -22.19,
        "level": "6.06 ± 0.35",
    },
    "ppo_probabilistic": {
        "alarms": "4.36 / 4.55 / 4.68",
        "energy_mwh": 369.7,
        "vs_rules_pct": 2.66,
        "level": "6.36 ± 0.21",
    },
    "ppo_perfect": {"alarms": "4 / 4 / 4", "energy_mwh": 342.3, "vs_rules_pct": 9.95, "level": "6.58 ± 0.15"},
}

FIGURE_LABELS = {
    "alarm_records": "alarm records",
    "alarm_events": "alarm events",
    "unavoidable_alarms": "unavoidable",
    "dry_records": "dry-running records",
    "dry_events": "dry-running events",
    "overflow_records": "overflow records",
    "overflow_m3": "spilled m³",
    "energy_mwh": "energy MWh",
    "kwh_per_m3": "kWh/m³",
    "stored_change_m3": "water left m³",
    "energy_corrected_mwh": "energy corrected MWh",
    "level_mean_m": "level mean",
    "level_std_m": "level std",
    "starts_per_day": "starts/day",
    "fallback_steps": "steps under fallback",
    "takeovers_per_day": "takeovers/day",
    "saving_captured": "saving captured",
    "saving_captured_corrected": "saving captured (corrected)",
}

SCENARIO_LABELS = {
    "history": "recorded history (today's rules as they ran)",
    "rules": "rule controller",
    "ppo_none": "PPO, no forecasts",
    "ppo_probabilistic": "PPO, probabilistic forecasts",
    "ppo_perfect": "PPO, perfect forecasts",
    "ppo_none_raw": "PPO, no forecasts — raw policy, no supervisor",
    "ppo_probabilistic_raw": "PPO, probabilistic forecasts — raw policy, no supervisor",
    "ppo_perfect_raw": "PPO, perfect forecasts — raw policy, no supervisor",
    "mpc_probabilistic": "MPC, probabilistic forecasts",
    "mpc_perfect": "MPC, perfect forecasts",
    "optimum": "perfect-information optimum",
    "optimum_cost": "perfect-information optimum, minimising cost",
    "constrained_optimum": "constrained optimum (motor limits kept)",
    "constrained_optimum_cost": "constrained optimum (motor limits kept), minimising cost",
}

#: Columns of the money table: key in the money figures, header, format.
MONEY_COLUMNS: tuple[tuple[str, str], ...] = (
    ("cost", "cost"),
    ("cost_per_m3", "cost/m³"),
    ("cost_vs_rules_pct", "cost vs rules [%]"),
    ("saving_captured_constrained", "saving captured (constrained optimum)"),
    ("starts_per_pump_day_mean", "starts/pump/day"),
    ("starts_per_pump_day_max", "starts/pump/day (worst pump)"),
    ("worst_hour_starts", "worst hour's starts"),
    ("shortest_run_s", "shortest run [min]"),
    ("shortest_rest_s", "shortest rest [min]"),
    ("run_hour_spread_h", "run-hour spread [h]"),
    ("cleanouts_done", "clean-outs done"),
    ("cleanouts_missed", "clean-outs missed"),
    ("limit_violations", "limit violations"),
    ("outflow_limit_steps", "steps above the outflow limit"),
)


def has_money(station: Station) -> bool:
    """Whether the station file prices energy or limits its motors, well or outflow (docs/tariffs.md)."""
    return (
        station.tariff is not None
        or station.has_motor_limits
        or station.cleanout is not None
        or station.outflow_max_m3h is not None
    )


def money_section(
    station: Station, results: dict[str, dict[str, list[EpisodeResult]]], run_dirs: dict[str, Path]
) -> dict[str, Any]:
    """``evaluation.json → money``: :data:`~wetwell.evaluate.kpis.MONEY_FIGURES` per scenario and side.

    Beside them ``cost_vs_rules_pct`` (cost saved against the same side's rules) and
    ``saving_captured_constrained``: (rules − this) / (rules − constrained optimum), on cost
    against ``constrained_optimum_cost`` where the station has a tariff, else on energy against
    ``constrained_optimum`` (the unconstrained optimum where the station has no motor limits).
    ``agents_objective``: what each agent's reward weighed (its ``reward.json``).
    """
    from wetwell.reward import load_reward

    priced = station.tariff is not None
    on = "cost" if priced else "energy"
    ref_name = next(
        (
            n
            for n in (
                ("constrained_optimum_cost", "optimum_cost") if priced else ("constrained_optimum", "optimum")
            )
            if n in results
        ),
        None,
    )
    out: dict[str, dict[str, dict[str, Any]]] = {}
    energy: dict[str, dict[str, float]] = {}
    for name, sides in results.items():
        out[name] = {}
        for side, rs in sides.items():
            out[name][side] = money_figures(station, rs)
            energy.setdefault(name, {})[side] = float(sum(r.energy_kwh.sum() for r in rs))
    for side in ("emulator", "plant"):
        rules = out.get("rules", {}).get(side)
        for name, per_side in out.items():
            f = per_side.get(side)
            if f is None:
                continue
            f["cost_vs_rules_pct"] = (
                100.0 * (rules["cost"] - f["cost"]) / rules["cost"]
                if rules is not None and f["cost"] is not None and rules["cost"]
                else None
            )
            f["saving_captured_constrained"] = None
            if rules is None or ref_name is None or side not in out[ref_name]:
                continue
            if priced:
                costs = (f["cost"], rules["cost"], out[ref_name][side]["cost"])
                if all(c is not None for c in costs):
                    f["saving_captured_constrained"] = saving_captured(*costs)
            else:
                f["saving_captured_constrained"] = saving_captured(
                    energy[name][side], energy["rules"][side], energy[ref_name][side]
                )
    return {
        "currency": station.tariff.currency if station.tariff is not None else None,
        "tariff": station.tariff is not None,
        "motor_limits": station.has_motor_limits,
        "cleanout": station.cleanout is not None,
        "outflow_max_m3h": station.outflow_max_m3h,
        "saving_captured_on": on,
        "saving_captured_against": ref_name,
        "agents_objective": {
            f"ppo_{v}": load_reward(rd, station).weights.objective for v, rd in run_dirs.items()
        },
        "figures": list(MONEY_FIGURES),
        "scenarios": out,
    }


#: The money columns the CLI prints (the report has them all).
MONEY_BRIEF = (
    "cost",
    "cost_vs_rules_pct",
    "saving_captured_constrained",
    "starts_per_pump_day_max",
    "worst_hour_starts",
    "shortest_run_s",
    "cleanouts_done",
    "cleanouts_missed",
    "limit_violations",
    "outflow_limit_steps",
)


def money_rows(
    money: dict[str, Any], side: str, keys: Sequence[str] | None = None, labels: bool = True
) -> tuple[list[str], list[list[Any]]]:
    """The money table of one side: headers and rows, without a column that is empty for every
    scenario. ``keys``: the columns to consider (default all); ``labels``: scenarios by their
    long label (else by their key)."""
    figs = {n: s[side] for n, s in money["scenarios"].items() if side in s}
    keep = [
        (k, h)
        for k, h in MONEY_COLUMNS
        if (keys is None or k in keys) and any(f.get(k) is not None for f in figs.values())
    ]
    cur = money.get("currency")
    headers = ["scenario", *(f"{h} [{cur}]" if k == "cost" and cur else h for k, h in keep)]
    rows = []
    for name, f in figs.items():
        row: list[Any] = [SCENARIO_LABELS.get(name, name) if labels else name]
        for k, _ in keep:
            v = f.get(k)
            if v is not None and k in ("shortest_run_s", "shortest_rest_s"):
                v = float(v) / 60.0
            if v is not None and k == "cost_vs_rules_pct":
                v = f"{v:+.1f} %"
            row.append(v)
        rows.append(row)
    return headers, rows


def scenario_figures(
    station: Station, results: dict[str, dict[str, list[EpisodeResult]]]
) -> dict[str, dict[str, dict[str, Any]]]:
    """FIGURES per scenario and side, with the saving captured against the same side's rules and optimum."""
    out = {
        name: {side: figures(station, rs) for side, rs in sides.items()} for name, sides in results.items()
    }
    for side in ("emulator", "plant"):
        rules = out.get("rules", {}).get(side)
        best = out.get("optimum", {}).get(side)
        if rules is None or best is None:
            continue
        for sides in out.values():
            if side in sides:
                for key, energy in (
                    ("saving_captured", "energy_mwh"),
                    ("saving_captured_corrected", "energy_corrected_mwh"),
                ):
                    sides[side][key] = saving_captured(
                        float(sides[side][energy] or 0.0),
                        float(rules[energy] or 0.0),
                        float(best[energy] or 0.0),
                    )
    return out


def training_quartiles(run_dirs: dict[str, Path], last_frac: float = 1 / 3) -> dict[str, dict[str, Any]]:
    """Quartiles of alarms and energy over the last third of each run's evaluations (the paper: last 5,000 of 15,000)."""
    out: dict[str, dict[str, Any]] = {}
    for variant, rd in run_dirs.items():
        path = rd / "curves.csv"
        if not path.is_file():
            continue
        c = pd.read_csv(path).dropna(subset=["eval_alarms"])
        tail = c[c["iteration"] > c["iteration"].max() * (1 - last_frac)]
        out[f"ppo_{variant}"] = {
            "evaluations": int(len(tail)),
            "alarm_records": quartiles(tail["eval_alarms"]),
            "energy_mwh": quartiles(tail["eval_energy_kwh"] / 1000.0),
        }
    return out


def _png(fig: Any) -> str:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    plt.close(fig)
    return base64.b64encode(buf.getvalue()).decode()


def _save_and_embed(fig: Any, out_dir: Path, name: str) -> str:
    fig.savefig(out_dir / f"{name}.png", dpi=110, bbox_inches="tight")
    return _png(fig)


def training_curves_figure(run_dirs: dict[str, Path]) -> Any | None:
    if not run_dirs:
        return None
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.6))
    for variant, rd in run_dirs.items():
        path = rd / "curves.csv"
        if not path.is_file():
            continue
        c = pd.read_csv(path).dropna(subset=["eval_alarms"])
        if c.empty:
            continue
        win = max(3, len(c) // 12)
        for ax, col, scale in ((axes[0], "eval_alarms", 1.0), (axes[1], "eval_energy_kwh", 1e-3)):
            s = c[col] * scale
            roll = s.rolling(win, min_periods=1)
            (line,) = ax.plot(c["iteration"], roll.median(), label=variant)
            ax.fill_between(
                c["iteration"], roll.quantile(0.25), roll.quantile(0.75), color=line.get_color(), alpha=0.25
            )
    axes[0].set(title="alarm records on the test episodes", xlabel="iteration", ylabel="records")
    axes[1].set(title="energy on the test episodes", xlabel="iteration", ylabel="MWh")
    axes[0].legend(title="forecasts")
    fig.suptitle("Training curves: rolling median with the interquartile band")
    return fig


def episode_figure(
    station: Station,
    episodes: Sequence[TestEpisode],
    results: dict[str, dict[str, list[EpisodeResult]]],
    side: str,
    max_steps: int,
) -> Any:
    """Level and cumulative energy of rules, PPO and the optimum over the longest test episode."""
    e = int(np.argmax([ep.level_m.size for ep in episodes]))
    ep = episodes[e]
    n = min(max_steps, ep.level_m.size)
    t = ep.timestamp[:n]
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(11, 5.5), sharex=True)
    for name in ("rules", "ppo_probabilistic", "ppo_perfect", "ppo_none", "mpc_probabilistic", "optimum"):
        if name not in results or side not in results[name]:
            continue
        r = results[name][side][e]
        a1.plot(t, r.level_m[:n], lw=1, label=SCENARIO_LABELS[name])
        a2.plot(t[1:], np.cumsum(r.energy_kwh[: n - 1]) / 1000.0, lw=1.2, label=SCENARIO_LABELS[name])
    lv = station.levels
    a1.axhline(lv.alarm_m, color="red", ls="--", lw=0.8)
    a1.axhline(lv.setpoint_m, color="grey", ls=":", lw=0.8)
    a1.set(ylabel="level [m]", title=f"test episode {ep.episode_id} on the {side}")
    a2.set(ylabel="cumulative energy [MWh]")
    a1.legend(fontsize=8, loc="lower left")
    return fig


def storm_figure(
    station: Station,
    episodes: Sequence[TestEpisode],
    results: dict[str, dict[str, list[EpisodeResult]]],
    side: str,
) -> Any:
    """The stormiest day of the test set: does PPO draw the tank down ahead of the surge?"""
    window = int(round(12 * 3600 / station.step_s))
    best = (0, 0, -np.inf)
    for e, ep in enumerate(episodes):
        q = ep.inflow_m3h
        if q.size <= 2 * window:
            continue
        rise = q[window:] - q[:-window]
        k = int(np.argmax(rise))
        if rise[k] > best[2]:
            best = (e, k, float(rise[k]))
    e, k, _ = best
    ep = episodes[e]
    a, b = max(0, k - window), min(ep.inflow_m3h.size, k + 2 * window)
    t = ep.timestamp[a:b]
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(11, 5.5), sharex=True)
    a1.plot(t, ep.inflow_m3h[a:b], color="k", lw=1)
    a1.set(ylabel="intake [m³/h]", title=f"storm in test episode {ep.episode_id} ({side})")
    for name in ("rules", "ppo_none", "ppo_probabilistic", "ppo_perfect", "mpc_probabilistic", "optimum"):
        if name in results and side in results[name]:
            a2.plot(t, results[name][side][e].level_m[a:b], lw=1, label=SCENARIO_LABELS[name])
    a2.axhline(station.levels.alarm_m, color="red", ls="--", lw=0.8)
    a2.set(ylabel="level [m]")
    a2.legend(fontsize=8, loc="lower left")
    return fig


def _fmt(v: Any, digits: int = 3) -> str:
    if v is None:
        return "–"
    if isinstance(v, float):
        if not np.isfinite(v):
            return "–"
        return f"{v:,.{digits}g}" if abs(v) < 1000 else f"{v:,.0f}"
    return f"{v:,}" if isinstance(v, int) else html.escape(str(v))


def headline_rows(figs: dict[str, dict[str, dict[str, Any]]], side: str) -> list[dict[str, Any]]:
    rules = figs.get("rules", {}).get(side)
    rows = []
    for name, sides in figs.items():
        f = sides.get(side)
        if f is None:
            continue
        rows.append(
            {
                "scenario": name,
                "alarm_records": f["alarm_records"],
                "alarm_events": f["alarm_events"],
                "dry_records": f["dry_records"],
                "energy_mwh": f["energy_mwh"],
                "energy_corrected_mwh": f["energy_corrected_mwh"],
                "saving_vs_rules_pct": saving_pct(f, rules, "energy_mwh"),
                "saving_vs_rules_corrected_pct": saving_pct(f, rules, "energy_corrected_mwh"),
                "level": f"{f['level_mean_m']:.2f} ± {f['level_std_m']:.2f}",
                "starts_per_day": f["starts_per_day"],
                "takeovers_per_day": f["takeovers_per_day"],
                "saving_captured": f["saving_captured"],
                "solve_cpu_ms_p99": f.get("solve_cpu_ms_p99"),
            }
        )
    return rows


def saving_pct(f: dict[str, Any], rules: dict[str, Any] | None, key: str) -> float | None:
    """Energy saved against the rules on the same side [%], on ``key`` (raw or corrected energy)."""
    if rules is None or not rules[key]:
        return None
    return 100.0 * (rules[key] - f[key]) / rules[key]


def _pct(v: float | None) -> str:
    return "–" if v is None else f"{v:+.1f} %"


def headline_markdown(figs: dict[str, dict[str, dict[str, Any]]], side: str) -> str:
    lines = [
        "| scenario | alarm records | alarm events | dry-running records | energy [MWh] | vs rules | "
        "corrected [MWh] | vs rules, corrected | level [m] | starts/day | takeovers/day | plan CPU p99 [ms] |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in headline_rows(figs, side):
        tk = "–" if r["takeovers_per_day"] is None else f"{r['takeovers_per_day']:.1f}"
        cpu = "–" if r["solve_cpu_ms_p99"] is None else f"{r['solve_cpu_ms_p99']:.0f}"
        lines.append(
            f"| {r['scenario']} | {r['alarm_records']} | {r['alarm_events']} | {r['dry_records']} | "
            f"{r['energy_mwh']:.1f} | {_pct(r['saving_vs_rules_pct'])} | {r['energy_corrected_mwh']:.1f} | "
            f"{_pct(r['saving_vs_rules_corrected_pct'])} | {r['level']} | {r['starts_per_day']:.1f} | {tk} | {cpu} |"
        )
    return "\n".join(lines)


def _banner(warnings: Sequence[str]) -> str:
    if not warnings:
        return ""
    items = "".join(f"<li>{html.escape(w)}</li>" for w in warnings)
    return (
        '<div class="warnings" style="border:2px solid #b00;background:#fee;padding:0.5em 1em;margin:1em 0">'
        f"<strong>Read with care:</strong><ul>{items}</ul></div>"
    )


def _table(headers: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    head = "".join(f"<th>{html.escape(h)}</th>" for h in headers)
    body = "".join("<tr>" + "".join(f"<td>{_fmt(c)}</td>" for c in r) + "</tr>" for r in rows)
    return f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


def _money_section_html(money: dict[str, Any]) -> str:
    """Money and motors: cost, starts, runs and rests, clean-outs, limit violations, per side."""
    parts = []
    if money["tariff"]:
        against = money["saving_captured_against"]
        objectives = ", ".join(
            f"{SCENARIO_LABELS.get(k, k)}: {v}" for k, v in money["agents_objective"].items()
        )
        parts.append(
            f"<p>Cost at the station's tariff ({html.escape(str(money['currency']))}). The saving captured is "
            f"(rules − scenario) / (rules − {html.escape(SCENARIO_LABELS.get(against, str(against)))}) on cost. "
            f"The agents were trained on: {html.escape(objectives) if objectives else 'no agents'}.</p>"
        )
    if money["motor_limits"]:
        parts.append(
            "<p>Limit violations are replayed from each run's command log against the pumps' limits "
            "(they must be 0 for every controller but the unconstrained optima).</p>"
        )
    for side in ("emulator", "plant"):
        headers, rows = money_rows(money, side)
        parts.append(f"<h3>on the {side}</h3>" + _table(headers, rows))
    return "<h2>Money and motors</h2>" + "".join(parts)


def _sweep_section(sweep_dir: Path, doc: dict[str, Any], out: Path) -> str:
    """The trade-off of a reward sweep: Pareto figure (rules and optimum from ``doc``) and table."""
    from wetwell.sweep.plots import pareto_figure
    from wetwell.sweep.tables import sweep_tables

    png, issues = pareto_figure(sweep_dir, doc, out / "pareto.png", station=doc["station"])
    table = sweep_tables(sweep_dir)["pareto"]
    note = (
        "<p>The points are monotone in the sense the paper found: more weight on energy, less energy and more alarms.</p>"
        if not issues
        else "<p>Where the points are <b>not</b> monotone (more weight on energy should mean less energy and more alarms):</p><ul>"
        + "".join(f"<li>{html.escape(i)}</li>" for i in issues)
        + "</ul>"
    )
    img = base64.b64encode(png.read_bytes()).decode()
    return (
        f"<h2>The alarms–energy trade-off (sweep {html.escape(str(sweep_dir))})</h2>"
        f'<img src="data:image/png;base64,{img}">{note}{table.to_html(index=False, float_format=lambda v: f"{v:,.2f}")}'
    )


def write_report(
    out_dir: str | Path,
    station: Station,
    episodes: Sequence[TestEpisode],
    results: dict[str, dict[str, list[EpisodeResult]]],
    run_dirs: dict[str, Path],
    discretisation_kwh: dict[str, float],
    sweep_dir: str | Path | None = None,
    safety: dict[str, Any] | None = None,
    mpc: dict[str, Any] | None = None,
    solve_cpu_s: dict[str, dict[str, list[float]]] | None = None,
    outside_envelope: dict[str, list[tuple[float, int]]] | None = None,
    emulator_fitness: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Write ``evaluation.json``, ``index.html`` and the figures (PNG) into ``out_dir``.

    ``mpc``: the MPC scenarios' settings; ``solve_cpu_s[scenario][side]``: their plans' CPU
    times [s], reported as p50/p99 per scenario and side. ``outside_envelope[scenario]``:
    (share, steps) per episode on the emulator, reported as ``outside_envelope_share``;
    ``emulator_fitness``: ``emulator.json → fitness``. An unfit emulator, or a scenario whose
    emulator run leaves the training envelope on more steps than the fitness threshold, puts a
    banner at the top of the page and ``warnings`` in the JSON.

    With ``sweep_dir`` (a folder written by ``wetwell sweep``), the alarms–energy trade-off of
    that sweep is added: its Pareto figure with this report's rules and optimum marked, and
    its table.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    figs = scenario_figures(station, results)
    for name, per_side in (solve_cpu_s or {}).items():
        for side, times in per_side.items():
            if times and side in figs.get(name, {}):
                ms = 1000.0 * np.asarray(times)
                figs[name][side]["solve_cpu_ms_p50"] = float(np.percentile(ms, 50))
                figs[name][side]["solve_cpu_ms_p99"] = float(np.percentile(ms, 99))
                figs[name][side]["plans"] = int(ms.size)
    warnings: list[str] = []
    if emulator_fitness is not None and not emulator_fitness.get("fit", True):
        warnings.append(f"the emulator is not fit to train on: {unfit_message(emulator_fitness)}")
    limit = FITNESS_THRESHOLDS["outside_envelope_frac"]
    for name, per_episode in (outside_envelope or {}).items():
        steps = sum(n for _, n in per_episode)
        if steps and "emulator" in figs.get(name, {}):
            share = sum(a * n for a, n in per_episode) / steps
            figs[name]["emulator"]["outside_envelope_share"] = share
            if share > limit:
                warnings.append(
                    f"{SCENARIO_LABELS.get(name, name)}: {share:.0%} of its emulator steps lie outside the "
                    f"emulator's training envelope (threshold {limit:.0%}); its emulator figures stand outside the data"
                )
    doc: dict[str, Any] = {
        "station": station.name,
        "warnings": warnings,
        "test_episodes": len(episodes),
        "test_steps": int(sum(ep.level_m.size for ep in episodes)),
        "test_days": float(sum(ep.level_m.size for ep in episodes) * station.step_s / 86400.0),
        "scenarios": figs,
        "optimum_discretisation_mwh": {k: v / 1000.0 for k, v in discretisation_kwh.items()},
        "safety": safety,
        "mpc": mpc,
        "training_quartiles": training_quartiles(run_dirs),
        "paper": PAPER_TABLE,
    }
    if has_money(station):  # without a tariff or limits the report stays as it was
        doc["money"] = money_section(station, results, run_dirs)
    tmp = out / "evaluation.json.tmp"
    tmp.write_text(json.dumps(doc, indent=2, default=float) + "\n")
    tmp.replace(out / "evaluation.json")

    images = []
    curves = training_curves_figure(run_dirs)
    if curves is not None:
        images.append(("Training curves", _save_and_embed(curves, out, "training_curves")))
    images.append(
        (
            "An episode: level and cumulative energy",
            _save_and_embed(
                episode_figure(station, episodes, results, "emulator", int(3 * 86400 / station.step_s)),
                out,
                "episode",
            ),
        )
    )
    images.append(
        (
            "A storm: drawing the tank down ahead of time",
            _save_and_embed(storm_figure(station, episodes, results, "emulator"), out, "storm"),
        )
    )

    ours = {r["scenario"]: r for r in headline_rows(figs, "emulator")}
    paper_rows = []
    for name, p in PAPER_TABLE.items():
        o = ours.get(name)
        paper_rows.append(
            [
                SCENARIO_LABELS[name],
                p["alarms"],
                p["energy_mwh"],
                "–" if p["vs_rules_pct"] is None else f"{p['vs_rules_pct']:+.2f} %",
                p["level"],
                "–" if o is None else o["alarm_records"],
                "–" if o is None else o["energy_mwh"],
                "–"
                if o is None or o["saving_vs_rules_pct"] is None
                else f"{o['saving_vs_rules_pct']:+.1f} %",
                "–" if o is None else o["level"],
            ]
        )
    gap_rows = []
    for name, sides in figs.items():
        if "emulator" in sides and "plant" in sides:
            em, pl = sides["emulator"], sides["plant"]
            gap_rows.append(
                [
                    SCENARIO_LABELS[name],
                    em["energy_mwh"],
                    pl["energy_mwh"],
                    f"{100 * (pl['energy_mwh'] - em['energy_mwh']) / em['energy_mwh']:+.1f} %"
                    if em["energy_mwh"]
                    else "–",
                    em["alarm_records"],
                    pl["alarm_records"],
                    f"{em['level_mean_m']:.2f} / {pl['level_mean_m']:.2f}",
                ]
            )
    side_tables = "".join(
        f"<h3>on the {side}</h3>"
        + _table(
            ["scenario", *(FIGURE_LABELS[k] for k in FIGURES)],
            [
                [
                    SCENARIO_LABELS[n],
                    *(s[side][k] for k in FIGURES),
                ]
                for n, s in figs.items()
                if side in s
            ],
        )
        for side in ("emulator", "plant")
    )
    tq = doc["training_quartiles"]
    tq_rows = [
        [
            SCENARIO_LABELS.get(k, k),
            v["evaluations"],
            f"{v['alarm_records']['q25']:.1f} / {v['alarm_records']['q50']:.1f} / {v['alarm_records']['q75']:.1f}",
            f"{v['energy_mwh']['q25']:.2f} / {v['energy_mwh']['q50']:.2f} / {v['energy_mwh']['q75']:.2f}",
        ]
        for k, v in tq.items()
    ]
    extra = "" if sweep_dir is None else _sweep_section(Path(sweep_dir), doc, out)
    money_html = "" if "money" not in doc else _money_section_html(doc["money"])
    page = f"""<!doctype html><html><head><meta charset="utf-8"><title>wetwell evaluation — {html.escape(station.name)}</title>
<style>body{{font-family:system-ui,sans-serif;max-width:1100px;margin:2em auto;color:#222}}table{{border-collapse:collapse;margin:0.5em 0 1.5em}}
td,th{{border:1px solid #ccc;padding:3px 8px;text-align:right}}th{{background:#f2f2f2}}td:first-child{{text-align:left}}img{{max-width:100%}}</style></head><body>
<h1>Evaluation of station “{html.escape(station.name)}”</h1>
{_banner(warnings)}
<p>{len(episodes)} test episodes, {doc["test_days"]:.1f} days, full length from their recorded initial levels; every scenario
on the learned emulator and on the virtual station's physics (closed loop, same intake and pump availability).
The optimum is solved on the model it runs on; its estimated discretisation error is
{doc["optimum_discretisation_mwh"].get("emulator", 0):.3f} MWh (emulator) and {doc["optimum_discretisation_mwh"].get("plant", 0):.3f} MWh (plant).</p>
<p>The PPO agents run as they would be deployed: under the safety supervisor with the limits of
{html.escape(str((safety or {}).get("tags", "the default limits")))} and today's rules as the fallback; the rows marked
“raw policy” are the same policies without it. Energies are given raw and corrected for the water
left in the tank at each episode's end (priced at the scenario's own kWh/m³).</p>
<h2>The paper's table beside ours (emulator side)</h2>
<p>The paper's figures are over its own 90-day test set on its emulator of the Lisbon station (DIGEST §7); ours over the test
episodes here. Compare the relative columns.</p>
{_table(["scenario", "paper alarms", "paper MWh", "paper vs rules", "paper level", "our alarm records", "our MWh", "our vs rules", "our level"], paper_rows)}
<h2>All figures</h2>{side_tables}
{money_html}
<h2>Model versus plant</h2>
<p>The same controllers on the learned emulator and on the physics; the gap is what a utility would see between the model and the real station.</p>
{_table(["scenario", "MWh emulator", "MWh plant", "plant vs emulator", "alarms emulator", "alarms plant", "level emulator / plant"], gap_rows)}
<h2>Training variability</h2><p>Quartiles (q25 / q50 / q75) over the last third of each run's deterministic evaluations.</p>
{_table(["agent", "evaluations", "alarm records", "energy MWh"], tq_rows)}
{"".join(f'<h2>{html.escape(t)}</h2><img src="data:image/png;base64,{b}">' for t, b in images)}
{extra}
</body></html>"""
    tmp_html = out / "index.html.tmp"
    tmp_html.write_text(page)
    tmp_html.replace(out / "index.html")
    return doc
