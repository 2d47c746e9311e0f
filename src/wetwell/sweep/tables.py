"""The tables of a sweep: one row per job, quartiles across seeds, per station, the fleet.

Pure functions of the results (``result.json`` documents, or the ``results.csv`` they make),
so the evaluation report can call them on any sweep folder:

* :func:`results_table` — one row per job (``results.csv``);
* :func:`seed_quartiles` — per setting (every axis but the seed), q25/q50/q75 across seeds of
  the final evaluation's alarm records and energy (DIGEST §7 reports quartiles);
* :func:`pareto_points` — the trade-off: one point per reward setting (c1, c2), ordered by
  the weight on energy, and where it is not monotone (PPO jobs only);
* :func:`controller_points` — the MPC jobs' points beside it (``controller: mpc``: no reward
  weights, no seeds; one evaluation each);
* :func:`fleet_summary` — per station the setting a utility would deploy and what it saves;
* :func:`sweep_tables` — all of them; :func:`write_tables` — ``results.csv`` and ``results.md``.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

#: Columns of ``results.csv`` in order (units in the names).
RESULT_COLUMNS = (
    "job_id",
    "station",
    "setting",
    "source",
    "controller",
    "forecasts",
    "seed",
    "c1",
    "c2",
    "alarms",
    "alarm_events",
    "energy_mwh",
    "reward",
    "level_mean_m",
    "alarms_tail_q50",
    "energy_mwh_tail_q50",
    "rules_alarms",
    "rules_energy_mwh",
    "iterations",
    "train_wall_s",
    "attempts",
    "label",
)
#: The paper's two reward settings (c1, c2) (DIGEST §7): "alarms" and "energy".
PAPER_SETTINGS = ((1.0, 0.5), (0.5, 1.0))


def _setting(axes: dict[str, Any]) -> str:
    keys = {k: v for k, v in axes.items() if k != "seed"}
    return " ".join(f"{k}={v}" for k, v in keys.items()) or "base"


def results_table(results: list[dict[str, Any]]) -> pd.DataFrame:
    """One row per finished job (columns :data:`RESULT_COLUMNS`; energies in MWh)."""
    rows = []
    for r in results:
        ev, tail, rules = r["eval"], r.get("tail") or {}, r.get("rules") or {}
        rows.append(
            {
                "job_id": r["job_id"],
                "station": r["station"],
                "setting": _setting(r.get("axes", {})),
                "source": r["source"],
                "controller": r.get("controller", "ppo"),
                "forecasts": r["forecasts"],
                "seed": math.nan if r["seed"] is None else r["seed"],
                "c1": r["c1"],
                "c2": r["c2"],
                "alarms": ev["alarms"],
                "alarm_events": ev.get("alarm_events", math.nan),
                "energy_mwh": ev["energy_kwh"] / 1000.0,
                "reward": ev["reward"],
                "level_mean_m": ev.get("level_mean_m", math.nan),
                "alarms_tail_q50": tail.get("alarms_q50", math.nan),
                "energy_mwh_tail_q50": tail.get("energy_kwh_q50", math.nan) / 1000.0,
                "rules_alarms": rules.get("alarms", math.nan),
                "rules_energy_mwh": rules.get("energy_kwh", math.nan) / 1000.0,
                "iterations": r["train"]["iterations"],
                "train_wall_s": r["train"]["wall_s"],
                "attempts": r.get("attempts", 1),
                "label": r["label"],
            }
        )
    return pd.DataFrame(rows, columns=list(RESULT_COLUMNS))


def seed_quartiles(table: pd.DataFrame) -> pd.DataFrame:
    """Per station and setting: seeds, and q25/q50/q75 across seeds of alarms and energy [MWh]."""
    keys = ["station", "setting", "controller", "forecasts", "c1", "c2"]
    table = _with_controller(table)
    if table.empty:
        return pd.DataFrame(columns=[*keys, "seeds"])
    rows = []
    for key, g in table.groupby(keys, sort=False, dropna=False):
        row = dict(zip(keys, key, strict=True)) | {"seeds": len(g)}
        for col in ("alarms", "energy_mwh"):
            q = np.percentile(g[col].to_numpy(dtype=float), [25, 50, 75])
            row |= {f"{col}_q25": q[0], f"{col}_q50": q[1], f"{col}_q75": q[2]}
        row |= {
            "rules_alarms": g["rules_alarms"].iloc[0],
            "rules_energy_mwh": g["rules_energy_mwh"].iloc[0],
        }
        rows.append(row)
    return pd.DataFrame(rows)


def _with_controller(table: pd.DataFrame) -> pd.DataFrame:
    """The table with its ``controller`` column (a results.csv from before MPC jobs has none: PPO)."""
    return table if "controller" in table.columns else table.assign(controller="ppo")


def is_mpc(table: pd.DataFrame) -> pd.Series:
    """Rows of MPC jobs."""
    return _with_controller(table)["controller"].eq("mpc")


def controller_points(table: pd.DataFrame, station: str | None = None) -> pd.DataFrame:
    """The MPC jobs of one station (all: None): a row per setting with its alarm records and
    energy [MWh] (the median over jobs of that setting on other axes; MPC is deterministic, so
    one job gives the point), beside the reward trade-off of :func:`pareto_points`."""
    t = table[is_mpc(table)]
    if station is not None:
        t = t[t["station"] == station]
    cols = ["station", "setting", "forecasts", "jobs", "alarms", "energy_mwh"]
    if t.empty:
        return pd.DataFrame(columns=cols)
    rows = []
    for (name, setting, fc), g in t.groupby(["station", "setting", "forecasts"], sort=False):
        rows.append(
            {
                "station": name,
                "setting": setting,
                "forecasts": fc,
                "jobs": len(g),
                "alarms": float(g["alarms"].median()),
                "energy_mwh": float(g["energy_mwh"].median()),
            }
        )
    return pd.DataFrame(rows, columns=cols)


def pareto_points(
    table: pd.DataFrame, station: str | None = None, metric: str = "tail"
) -> tuple[pd.DataFrame, list[str]]:
    """The reward trade-off of one station: a row per (c1, c2), by the energy weight c2/(c1+c2).

    ``metric``: ``"tail"`` — each run counts with the median of its evaluations over the last
    third of training (the paper's reporting, DIGEST §6: the last 5,000 of 15,000 iterations),
    its final evaluation where it has none; ``"final"`` — the final policy's evaluation.
    Returns the points (medians and quartiles of those across seeds and any other axis) and
    the places where they break the paper's finding — more weight on energy gives less
    energy and more alarms — each as a sentence.
    """
    if metric not in ("tail", "final"):
        raise ValueError(f"metric must be 'tail' or 'final', got {metric!r}")
    t = table[~is_mpc(table)]  # the reward trade-off is the PPO jobs'
    t = t if station is None else t[t["station"] == station]
    if t.empty:
        return pd.DataFrame(), []
    if metric == "tail":
        t = t.assign(
            alarms=t["alarms_tail_q50"].fillna(t["alarms"]),
            energy_mwh=t["energy_mwh_tail_q50"].fillna(t["energy_mwh"]),
        )
    rows = []
    for (c1, c2), g in t.groupby(["c1", "c2"]):
        row: dict[str, Any] = {"c1": c1, "c2": c2, "energy_weight": c2 / (c1 + c2) if c1 + c2 else math.nan}
        row["runs"] = len(g)
        for col in ("alarms", "energy_mwh"):
            q = np.percentile(g[col].to_numpy(dtype=float), [25, 50, 75])
            row |= {f"{col}_q25": q[0], f"{col}_q50": q[1], f"{col}_q75": q[2]}
        row["paper"] = (
            "alarms" if (c1, c2) == PAPER_SETTINGS[0] else "energy" if (c1, c2) == PAPER_SETTINGS[1] else ""
        )
        rows.append(row)
    pts = pd.DataFrame(rows).sort_values(["energy_weight", "c1"]).reset_index(drop=True)
    issues = []
    for a, b in zip(pts.iloc[:-1].itertuples(), pts.iloc[1:].itertuples(), strict=True):
        if b.energy_weight == a.energy_weight:
            continue
        step = f"(c1, c2) = ({a.c1:g}, {a.c2:g}) → ({b.c1:g}, {b.c2:g})"
        if b.energy_mwh_q50 > a.energy_mwh_q50:
            issues.append(
                f"{step}: more weight on energy but median energy rises {a.energy_mwh_q50:.1f} → {b.energy_mwh_q50:.1f} MWh"
            )
        if b.alarms_q50 < a.alarms_q50:
            issues.append(
                f"{step}: more weight on energy but median alarms fall {a.alarms_q50:.1f} → {b.alarms_q50:.1f}"
            )
    return pts, issues


def fleet_summary(quartiles: pd.DataFrame) -> pd.DataFrame:
    """Per station the setting to deploy and its savings against today's rules, plus a total row.

    The setting: the one with the least median energy among those whose median alarm records
    do not exceed the rules' on the same emulator; if none qualifies, the one with the fewest
    alarms. Rows need the rules' figures (``pipeline``/``emulator`` jobs); stations without are
    left out. ``energy_saved_mwh`` = rules − PPO median; ``alarms_avoided`` = rules − PPO median.
    """
    cols = [
        "station",
        "setting",
        "seeds",
        "rules_energy_mwh",
        "energy_mwh_q50",
        "energy_saved_mwh",
        "energy_saved_pct",
        "rules_alarms",
        "alarms_q50",
        "alarms_avoided",
    ]
    q = quartiles.dropna(subset=["rules_energy_mwh"]) if not quartiles.empty else quartiles
    if not q.empty and "controller" in q.columns:
        q = q[q["controller"] != "mpc"]  # the PPO setting to deploy; MPC stands beside it in the tables
    if q.empty:
        return pd.DataFrame(columns=cols)
    rows = []
    for name, g in q.groupby("station", sort=True):
        ok = g[g["alarms_q50"] <= g["rules_alarms"]]
        best = ok.loc[ok["energy_mwh_q50"].idxmin()] if not ok.empty else g.loc[g["alarms_q50"].idxmin()]
        saved = best["rules_energy_mwh"] - best["energy_mwh_q50"]
        rows.append(
            {
                "station": name,
                "setting": best["setting"],
                "seeds": int(best["seeds"]),
                "rules_energy_mwh": best["rules_energy_mwh"],
                "energy_mwh_q50": best["energy_mwh_q50"],
                "energy_saved_mwh": saved,
                "energy_saved_pct": 100.0 * saved / best["rules_energy_mwh"],
                "rules_alarms": best["rules_alarms"],
                "alarms_q50": best["alarms_q50"],
                "alarms_avoided": best["rules_alarms"] - best["alarms_q50"],
            }
        )
    fleet = pd.DataFrame(rows, columns=cols)
    total = {
        c: fleet[c].sum() for c in ("rules_energy_mwh", "energy_mwh_q50", "energy_saved_mwh", "rules_alarms")
    }
    total |= {
        "alarms_q50": fleet["alarms_q50"].sum(),
        "alarms_avoided": fleet["alarms_avoided"].sum(),
        "station": f"fleet ({len(fleet)} stations)",
        "setting": "",
        "seeds": int(fleet["seeds"].min()),
        "energy_saved_pct": 100.0 * total["energy_saved_mwh"] / total["rules_energy_mwh"],
    }
    return pd.concat([fleet, pd.DataFrame([total], columns=cols)], ignore_index=True)


def sweep_tables(results: pd.DataFrame | list[dict[str, Any]] | str | Path) -> dict[str, pd.DataFrame]:
    """``jobs``, ``settings`` (quartiles across seeds), ``pareto`` (per station, concatenated)
    and ``fleet`` tables from a results table, a list of results, or a sweep folder / results.csv."""
    table = as_table(results)
    settings = seed_quartiles(table)
    pareto = []
    for name in table["station"].unique():
        pts, _ = pareto_points(table, name)
        pareto.append(pts.assign(station=name))
    return {
        "jobs": table,
        "settings": settings,
        "pareto": pd.concat(pareto, ignore_index=True) if pareto else pd.DataFrame(),
        "fleet": fleet_summary(settings),
    }


def as_table(results: pd.DataFrame | list[dict[str, Any]] | str | Path) -> pd.DataFrame:
    if isinstance(results, pd.DataFrame):
        return results
    if isinstance(results, list):
        return results_table(results)
    p = Path(results)
    return pd.read_csv(p / "results.csv" if p.is_dir() else p)


def _md(frame: pd.DataFrame, digits: int = 2) -> str:
    """A GitHub markdown table (no tabulate dependency)."""
    if frame.empty:
        return "_(none)_\n"

    def cell(v: Any) -> str:
        if isinstance(v, float | np.floating):
            return "–" if math.isnan(v) else f"{v:,.{digits}f}"
        return str(v)

    head = "| " + " | ".join(map(str, frame.columns)) + " |"
    sep = "|" + "|".join("---" for _ in frame.columns) + "|"
    body = ["| " + " | ".join(cell(v) for v in row) + " |" for row in frame.itertuples(index=False)]
    return "\n".join([head, sep, *body]) + "\n"


def write_tables(out_dir: str | Path, results: list[dict[str, Any]]) -> dict[str, Path]:
    """``DIR/results.csv`` (a row per job) and ``DIR/results.md`` (every table, failures listed)."""
    out = Path(out_dir)
    tables = sweep_tables(results_table(results))
    csv_path = out / "results.csv"
    tables["jobs"].to_csv(csv_path, index=False)
    failures_path = out / "failures.json"
    failures = json.loads(failures_path.read_text()) if failures_path.is_file() else []
    parts = [f"# Sweep results: {out.name}\n", f"{len(tables['jobs'])} jobs done, {len(failures)} failed.\n"]
    if failures:
        parts += [
            "## Failed jobs\n",
            _md(
                pd.DataFrame(
                    [
                        {
                            "job_id": f["job_id"],
                            "label": f["label"],
                            "attempts": f.get("attempts"),
                            "error": str(f.get("error", "")).splitlines()[0][:160],
                        }
                        for f in failures
                    ]
                )
            ),
        ]
    shown = [c for c in RESULT_COLUMNS if c not in ("label", "source")]
    parts += ["## Jobs\n", _md(tables["jobs"][shown])]
    settings = tables["settings"]
    for name in tables["jobs"]["station"].unique():
        parts += [f"## Station {name}: settings (quartiles across seeds)\n"]
        parts.append(_md(settings[settings["station"] == name].drop(columns="station")))
        pts, issues = pareto_points(tables["jobs"], name)
        mpc = controller_points(tables["jobs"], name)
        if not mpc.empty:
            parts += [
                f"### MPC, station {name}\n",
                "Model-predictive control on the same emulator and test episodes as the PPO jobs "
                "(no training; one deterministic evaluation per setting).\n",
                _md(mpc.drop(columns="station")),
            ]
        if len(pts) > 1:
            parts += [
                f"### Trade-off, station {name}\n",
                "Each run counts with the median of its evaluations over the last third of training "
                "(the paper's reporting); quartiles across seeds.\n",
                _md(pts),
            ]
            parts.append(
                "Monotone: more weight on energy gives less energy and more alarms at every step.\n"
                if not issues
                else "Not monotone where:\n" + "".join(f"- {s}\n" for s in issues)
            )
    if not tables["fleet"].empty:
        parts += ["## Fleet\n", _md(tables["fleet"])]
    md_path = out / "results.md"
    md_path.write_text("\n".join(parts))
    return {"csv": csv_path, "md": md_path}
