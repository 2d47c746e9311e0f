"""Tables and the trade-off figure, from hand-made results with known answers."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from wetwell.sweep.plots import load_reference, pareto_figure
from wetwell.sweep.tables import (
    fleet_summary,
    pareto_points,
    results_table,
    seed_quartiles,
    sweep_tables,
    write_tables,
)


def _result(
    station: str,
    seed: int,
    c1: float,
    c2: float,
    alarms: float,
    energy_kwh: float,
    rules: dict[str, float] | None = None,
) -> dict[str, Any]:
    return {
        "status": "done", "job_id": f"{station}-{seed}-{c1}-{c2}", "label": f"seed={seed}",
        "axes": {"seed": seed, "reward.c1": c1, "reward.c2": c2}, "station": station,
        "source": "emulator", "forecasts": "probabilistic", "seed": seed, "c1": c1, "c2": c2,
        "eval": {"reward": 1.0, "alarms": alarms, "energy_kwh": energy_kwh, "steps": 100},
        "tail": {"alarms_q50": alarms, "energy_kwh_q50": energy_kwh}, "rules": rules,
        "train": {"iterations": 10, "wall_s": 1.0}, "attempts": 1,
    }  # fmt: skip


def test_seed_quartiles_match_numpy() -> None:
    alarms, energy = [4.0, 9.0, 5.0, 7.0], [300e3, 310e3, 305e3, 290e3]
    res = [_result("a", s, 1.0, 0.5, alarms[s], energy[s]) for s in range(4)]
    q = seed_quartiles(results_table(res))
    assert len(q) == 1 and q["seeds"].iloc[0] == 4
    np.testing.assert_allclose(
        q[["alarms_q25", "alarms_q50", "alarms_q75"]].to_numpy()[0], np.percentile(alarms, [25, 50, 75])
    )
    np.testing.assert_allclose(q["energy_mwh_q50"].iloc[0], np.median(energy) / 1000.0)


def test_pareto_points_order_and_monotonicity() -> None:
    # energy weight c2/(c1+c2): 1/3, 1/2, 2/3; the middle one breaks the alarm trend
    res = [
        _result("a", 0, 1.0, 0.5, 4.0, 370e3),
        _result("a", 0, 0.5, 1.0, 38.0, 316e3),
        _result("a", 0, 1.0, 1.0, 2.0, 340e3),
    ]
    pts, issues = pareto_points(results_table(res))
    assert list(zip(pts["c1"], pts["c2"], strict=True)) == [(1.0, 0.5), (1.0, 1.0), (0.5, 1.0)]
    assert list(pts["paper"]) == ["alarms", "", "energy"]
    assert len(issues) == 1 and "alarms fall 4.0 → 2.0" in issues[0]
    ok = [_result("a", 0, 1.0, 0.5, 4.0, 370e3), _result("a", 0, 0.5, 1.0, 38.0, 316e3)]
    assert pareto_points(results_table(ok))[1] == []


def test_fleet_summary_picks_least_energy_without_more_alarms() -> None:
    rules_a = {"alarms": 10.0, "energy_kwh": 400e3}
    rules_b = {"alarms": 3.0, "energy_kwh": 200e3}
    res = [
        _result("a", 0, 1.0, 0.5, 5.0, 380e3, rules_a),
        _result("a", 0, 0.5, 1.0, 12.0, 300e3, rules_a),  # less energy, but more alarms than the rules
        _result("b", 0, 1.0, 0.5, 6.0, 190e3, rules_b),  # no setting keeps alarms at the rules': fewest
        _result("b", 0, 0.5, 1.0, 9.0, 150e3, rules_b),
    ]
    fleet = fleet_summary(seed_quartiles(results_table(res)))
    a, b, total = (fleet.iloc[i] for i in range(3))
    assert a["setting"] == "reward.c1=1.0 reward.c2=0.5" and a["energy_saved_mwh"] == pytest.approx(20.0)
    assert a["alarms_avoided"] == pytest.approx(5.0)
    assert b["alarms_q50"] == 6.0 and b["alarms_avoided"] == pytest.approx(-3.0)
    assert total["energy_saved_mwh"] == pytest.approx(30.0)
    assert total["energy_saved_pct"] == pytest.approx(100 * 30.0 / 600.0)


def test_pareto_figure_and_reference(tmp_path: Path) -> None:
    res = [_result("a", s, c1, c2, 4.0 + 10 * c2 / c1 + s, 380e3 - 40e3 * c2 / c1 - s)
           for s in range(2) for c1, c2 in ((1, 0.5), (1, 0.75), (1, 1), (0.5, 1))]  # fmt: skip
    ref = {"scenarios": {
        "rules": {"emulator": {"alarm_records": 1671, "energy_mwh": 379.8}, "plant": {}},
        "optimum": {"emulator": {"alarm_records": 4, "energy_mwh": 330.0}},
        "ppo_none": {"emulator": {"alarm_records": 7}},
    }}  # fmt: skip
    (tmp_path / "evaluation.json").write_text(json.dumps(ref))
    refs = load_reference(tmp_path / "evaluation.json")
    assert refs == {
        "rules": {"alarms": 1671.0, "energy_mwh": 379.8},
        "optimum": {"alarms": 4.0, "energy_mwh": 330.0},
    }
    png, issues = pareto_figure(results_table(res), tmp_path / "evaluation.json", tmp_path / "p.png")
    assert issues == [] and png.stat().st_size > 10_000

    write_tables(tmp_path, res)
    tables = sweep_tables(tmp_path)  # from the folder's results.csv, as the report calls it
    assert set(tables) == {"jobs", "settings", "pareto", "fleet"}
    assert len(tables["jobs"]) == 8 and len(tables["settings"]) == 4 and len(tables["pareto"]) == 4
    assert "Monotone" in (tmp_path / "results.md").read_text()


def test_pareto_tail_metric_uses_late_training_medians() -> None:
    # the final policy of (1, 0.4) diverged (2542 alarms) after a good late-training median (86)
    a = _result("a", 0, 1.0, 0.4, 2542.0, 114.8e3)
    a["tail"] = {"alarms_q50": 86.0, "energy_kwh_q50": 127.6e3}
    b = _result("a", 0, 0.5, 1.0, 657.0, 114.4e3)
    table = results_table([a, b])
    tail, tail_issues = pareto_points(table)
    final, final_issues = pareto_points(table, metric="final")
    assert list(tail["alarms_q50"]) == [86.0, 657.0] and tail_issues == []
    assert list(final["alarms_q50"]) == [2542.0, 657.0] and len(final_issues) == 1
    with pytest.raises(ValueError, match="metric"):
        pareto_points(table, metric="best")
