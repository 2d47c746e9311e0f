"""The trade-off figure: alarm records against energy, one point per reward setting.

Reference markers come from the evaluation report (``REPORT_DIR/evaluation.json``, shaped
``{"scenarios": {NAME: {"emulator": FIGURES, "plant": FIGURES}}}`` with ``alarm_records`` and
``energy_mwh`` in FIGURES): ``rules`` and ``optimum`` (the perfect-information optimum). Without
a report, the rules point is the one the sweep's own jobs measured on the emulator
(``rules_*`` columns); the optimum is then not drawn. The sweep's MPC jobs (``controller: mpc``)
are drawn as points of their own beside the trade-off line, labelled by their setting.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from wetwell.errors import DataError
from wetwell.sweep.tables import as_table, controller_points, pareto_points


def load_reference(
    reference: str | Path | dict[str, Any] | None, side: str = "emulator"
) -> dict[str, dict[str, float]]:
    """``{"rules": {"alarms", "energy_mwh"}, "optimum": {...}}`` from an evaluation.json (or its dict)."""
    if reference is None:
        return {}
    if isinstance(reference, dict):
        doc = reference
    else:
        p = Path(reference)
        try:
            doc = json.loads(p.read_text())
        except (OSError, ValueError) as err:
            raise DataError(
                f"{p}: cannot read the evaluation report ({err}); give REPORT_DIR/evaluation.json"
            ) from None
    scenarios = doc.get("scenarios")
    if not isinstance(scenarios, dict):
        raise DataError(
            f"{reference}: no 'scenarios' mapping; expected the evaluation report's evaluation.json"
        )
    out = {}
    for name in ("rules", "optimum"):
        figs = (scenarios.get(name) or {}).get(side)
        if figs and "alarm_records" in figs and "energy_mwh" in figs:
            out[name] = {"alarms": float(figs["alarm_records"]), "energy_mwh": float(figs["energy_mwh"])}
    return out


def pareto_figure(
    results_table: pd.DataFrame | list[dict[str, Any]] | str | Path,
    reference: str | Path | dict[str, Any] | None,
    out_png: str | Path,
    station: str | None = None,
    metric: str = "tail",
) -> tuple[Path, list[str]]:
    """Draw alarm records vs energy [MWh] for ``station`` (the first in the table if None).

    Points: medians across seeds (of each run's late-training median, ``metric="tail"``, or
    its final evaluation, ``"final"``; see :func:`~wetwell.sweep.tables.pareto_points`), bars q25–q75 on both axes, labelled (c1, c2); the line joins
    them by increasing weight on energy; the paper's two settings are ringed. Returns the PNG
    path and the monotonicity issues of :func:`~wetwell.sweep.tables.pareto_points` (printed on
    the figure too when there are any).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    table = as_table(results_table)
    name = station if station is not None else str(table["station"].iloc[0])
    pts, issues = pareto_points(table, name, metric)
    mpc = controller_points(table, name)
    if pts.empty and mpc.empty:
        raise DataError(f"no finished jobs of station {name!r} in the results table; nothing to plot")
    refs = load_reference(reference)
    sub = table[table["station"] == name]
    if "rules" not in refs and sub["rules_alarms"].notna().any():
        refs["rules"] = {
            "alarms": float(sub["rules_alarms"].iloc[0]),
            "energy_mwh": float(sub["rules_energy_mwh"].iloc[0]),
        }

    fig, ax = plt.subplots(figsize=(7.5, 5.2))
    x, y = pts["energy_mwh_q50"].to_numpy(), pts["alarms_q50"].to_numpy()
    xerr = np.vstack([x - pts["energy_mwh_q25"], pts["energy_mwh_q75"] - x])
    yerr = np.vstack([y - pts["alarms_q25"], pts["alarms_q75"] - y])
    ax.plot(x, y, "-", color="0.6", lw=0.8, zorder=1)
    sc = ax.scatter(x, y, c=pts["energy_weight"], cmap="viridis", s=36, zorder=3)
    ax.errorbar(x, y, xerr=xerr, yerr=yerr, fmt="none", ecolor="0.5", lw=0.7, zorder=2)
    for row in pts.itertuples():
        ax.annotate(
            f"({row.c1:g}, {row.c2:g})",
            (row.energy_mwh_q50, row.alarms_q50),
            textcoords="offset points",
            xytext=(5, 4),
            fontsize=7,
        )
        if row.paper:
            ax.scatter(
                [row.energy_mwh_q50],
                [row.alarms_q50],
                s=140,
                facecolors="none",
                edgecolors="tab:red",
                lw=1.2,
                zorder=4,
            )
    styles = {
        "rules": ("s", "tab:orange", "today's rules"),
        "optimum": ("*", "tab:green", "perfect-information optimum"),
    }
    for key, (marker, color, label) in styles.items():
        if key in refs:
            ax.scatter(
                [refs[key]["energy_mwh"]],
                [refs[key]["alarms"]],
                marker=marker,
                s=110,
                color=color,
                label=label,
                zorder=5,
                edgecolors="k",
                lw=0.5,
            )
    ax.scatter(
        [], [], s=140, facecolors="none", edgecolors="tab:red", label="paper's settings (1, 0.5), (0.5, 1)"
    )
    ax.set_yscale("symlog", linthresh=10)
    ax.set_xlabel("energy over the test episodes [MWh]")
    ax.set_ylabel("alarm records (level > alarm) [count]")
    what = "late-training median" if metric == "tail" else "final policy"
    ax.set_title(f"Reward trade-off, station {name} ({what}): median across seeds, bars q25–q75", fontsize=10)
    for i, row in enumerate(mpc.itertuples()):
        ax.scatter(
            [row.energy_mwh],
            [row.alarms],
            marker="D",
            s=60,
            color="tab:purple",
            edgecolors="k",
            lw=0.5,
            zorder=5,
            label="MPC (sweep jobs)" if i == 0 else None,
        )
        ax.annotate(
            f"MPC {row.setting}",
            (row.energy_mwh, row.alarms),
            textcoords="offset points",
            xytext=(5, -9),
            fontsize=7,
            color="tab:purple",
        )
    if not pts.empty:
        fig.colorbar(sc, ax=ax, label="weight on energy c2/(c1+c2)")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8, loc="best")
    if issues:
        ax.text(
            0.99,
            0.01,
            f"not monotone at {len(issues)} point(s): see the table",
            transform=ax.transAxes,
            fontsize=7,
            ha="right",
            va="bottom",
            color="tab:red",
        )
    fig.tight_layout()
    out = Path(out_png)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return out, issues
