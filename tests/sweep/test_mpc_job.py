"""MPC as a sweep job: resolved beside PPO jobs, evaluated on their test episodes, on their table and figure."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from wetwell.config import Station
from wetwell.control.rules import RuleController
from wetwell.errors import ConfigError
from wetwell.sweep.job import build_envs, controller_evaluation, read_result, rules_point, run_job
from wetwell.sweep.plots import pareto_figure
from wetwell.sweep.spec import expand, parse_sweep, stable_hash
from wetwell.sweep.tables import controller_points, pareto_points, results_table, write_tables


def _sweep(data: Path, model: Path) -> dict[str, object]:
    base = {"source": "emulator", "data": str(data), "emulator": str(model), "forecasts": "probabilistic"}
    return {
        "base": {**base, "iterations": 2},
        "grid": {"seed": [0, 1]},
        "jobs": [{}, {"controller": "mpc", "mpc": {"uncertainty": "upper", "replan_every_steps": 4}}],
    }


def test_an_mpc_job_resolves_beside_the_ppo_jobs(tmp_path: Path) -> None:
    data, model = tmp_path / "d", tmp_path / "m"
    jobs = expand(parse_sweep(_sweep(data, model)), tmp_path)
    ppo = [j for j in jobs if j.controller == "ppo"]
    mpc = [j for j in jobs if j.controller == "mpc"]
    assert len(ppo) == 2 and len(mpc) == 1  # the seed does not apply to MPC: one job, not two copies
    (m,) = mpc
    assert "ppo" not in m.config and m.config["mpc"]["replan_every_steps"] == 4
    assert m.config["mpc"]["uncertainty"] == "upper" and m.config["mpc"]["start_cost_kwh"] == 0.0
    # a PPO job's identity holds no controller key: ids of existing sweeps are unchanged
    assert all("controller" not in j.config and j.job_id == stable_hash(j.config) for j in ppo)
    with pytest.raises(ConfigError, match="controller 'mpc' on source 'toy'"):
        expand(parse_sweep({"base": {"source": "toy", "controller": "mpc"}}), tmp_path)
    with pytest.raises(ConfigError, match="uncertainty"):
        expand(
            parse_sweep({"base": {**_sweep(data, model)["base"], "mpc": {"uncertainty": "mean"}}}), tmp_path
        )  # type: ignore[dict-item]


def test_the_evaluation_runs_the_ppo_jobs_episodes(folders: tuple[Path, Path], station: Station) -> None:
    """The rules through the MPC job's evaluation give exactly the rules point the sweep reads
    from the emulator's checks, and the steps are those of the PPO jobs' evaluation environment."""
    data, model = folders
    got = controller_evaluation(lambda emulator: RuleController(), data, model, station, "none")
    ref = rules_point(data, model, station)
    assert got["energy_kwh"] == pytest.approx(ref["energy_kwh"], rel=1e-12)
    assert got["alarms"] == ref["alarms"]
    ppo_job = expand(parse_sweep(_sweep(data, model)), data.parent)[0]
    _, eval_env = build_envs(ppo_job)
    detail = eval_env.evaluate_detail(lambda obs: np.zeros((obs.shape[0], station.n_pumps)))
    assert got["steps"] == detail["steps"] and got["episodes"] == len(detail["per_episode"]["episode_id"])


def test_an_mpc_job_lands_on_the_table_and_the_figure(folders: tuple[Path, Path], tmp_path: Path) -> None:
    data, model = folders
    jobs = expand(parse_sweep(_sweep(data, model)), tmp_path)
    (job,) = [j for j in jobs if j.controller == "mpc"]
    doc = run_job(job, tmp_path / "jobs" / job.job_id)
    assert doc["status"] == "done", doc
    saved = read_result(tmp_path / "jobs" / job.job_id)
    assert (
        saved is not None
        and saved["controller"] == "mpc"
        and saved["eval"]["energy_kwh"] == doc["eval"]["energy_kwh"]
    )
    ev = doc["eval"]
    assert ev["plans"] > 0 and ev["solve_cpu_ms_p99"] < 1000.0  # the per-step budget
    rules = doc["rules"]
    assert ev["energy_kwh"] < rules["energy_kwh"] and ev["alarms"] <= rules["alarms"]
    # PPO points (hand-made) beside it: the trade-off keeps to PPO, MPC has its own rows
    ppo = [
        {
            "status": "done", "job_id": f"p{i}", "label": f"seed={i}", "axes": {"seed": i, "reward.c2": c2},
            "station": doc["station"], "source": "emulator", "forecasts": "probabilistic", "seed": i,
            "c1": 1.0, "c2": c2, "eval": {"reward": 1.0, "alarms": 3.0, "energy_kwh": ev["energy_kwh"] * 1.1},
            "tail": {}, "rules": rules, "train": {"iterations": 2, "wall_s": 1.0},
        }
        for i, c2 in enumerate((0.5, 1.0))
    ]  # fmt: skip
    table = results_table([*ppo, doc])
    assert list(table["controller"]) == ["ppo", "ppo", "mpc"]
    pts, _ = pareto_points(table, doc["station"], metric="final")
    assert len(pts) == 2  # the MPC job is not a reward setting
    (point,) = controller_points(table, doc["station"]).itertuples()
    assert point.energy_mwh == pytest.approx(ev["energy_kwh"] / 1000.0) and point.alarms == ev["alarms"]
    png, _ = pareto_figure(table, None, tmp_path / "p.png", metric="final")
    assert png.stat().st_size > 10_000
    write_tables(tmp_path, [*ppo, doc])
    md = (tmp_path / "results.md").read_text()
    assert "### MPC, station" in md and "controller=mpc" in md


STEEP = {
    "currency": "EUR",
    "timezone": "Europe/Lisbon",
    "time_of_use": {
        "default_per_kwh": 0.05,
        "periods": [
            {"days": ["mon", "tue", "wed", "thu", "fri"], "from_h": 7, "to_h": 23, "price_per_kwh": 0.25}
        ],
    },
}


def test_an_mpc_job_can_plan_on_the_tariff(folders: tuple[Path, Path], tmp_path: Path) -> None:
    data, model = folders
    base = {"source": "emulator", "data": str(data), "emulator": str(model), "forecasts": "perfect"}
    with pytest.raises(ConfigError, match="mpc.prices: true but station 'default'.*no tariff"):
        expand(parse_sweep({"base": {**base, "controller": "mpc", "mpc": {"prices": True}}}), tmp_path)
    spec = {
        "base": {**base, "controller": "mpc", "station_overrides": {"tariff": STEEP}},
        "jobs": [{"mpc": {"replan_every_steps": 4}}, {"mpc": {"replan_every_steps": 4, "prices": True}}],
    }
    energy_job, priced_job = expand(parse_sweep(spec), tmp_path)
    assert energy_job.job_id != priced_job.job_id
    got = {
        j.config["mpc"]["prices"]: run_job(j, tmp_path / j.job_id)["eval"] for j in (energy_job, priced_job)
    }
    # measured: 901.2 → 897.6 EUR (−0.4 %) for 0.8 % more energy; the plan sees only the forecast's 40 min
    assert got[False]["cost"] > 0 and got[True]["cost"] < got[False]["cost"], got
    assert (
        got[True]["energy_kwh"] > got[False]["energy_kwh"]
    )  # the shift costs energy: lower levels lift higher
    assert got[True]["alarms"] <= got[False]["alarms"] + 2
