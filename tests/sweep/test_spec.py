"""The sweep file: expansion into jobs, stable ids, path resolution, clear errors."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from wetwell.config import default_station_path
from wetwell.errors import ConfigError
from wetwell.sweep.spec import expand, flatten, load_sweep, parse_sweep, stable_hash

REPO = Path(__file__).resolve().parents[2]


def _spec(**parts: object) -> dict[str, object]:
    return {"name": "t", "base": {"source": "toy", "iterations": 3}, **parts}


def test_grid_times_list_and_dict_values_set_a_section(tmp_path: Path) -> None:
    spec = parse_sweep(
        _spec(
            grid={"seed": [0, 1, 2], "reward": [{"c1": 1.0, "c2": 0.5}, {"c1": 0.5, "c2": 1.0}]},
            jobs=[{}, {"gamma": 0.9}],
        )
    )
    jobs = expand(spec, tmp_path)
    assert len(jobs) == 3 * 2 * 2
    assert len({j.job_id for j in jobs}) == 12
    pairs = {(j.ppo.seed, j.ppo.reward.c1, j.ppo.reward.c2, j.ppo.gamma) for j in jobs}
    assert (2, 0.5, 1.0, 0.9) in pairs and (0, 1.0, 0.5, 0.99) in pairs
    # the base is not in the axes; the varied keys are, flattened
    assert jobs[0].axes == {"seed": 0, "reward.c1": 1.0, "reward.c2": 0.5}
    assert jobs[0].ppo.iterations == 3 and jobs[0].ppo.reward.r_minus == -600.0  # defaults resolved


def test_ids_are_stable_and_follow_the_resolved_config(tmp_path: Path) -> None:
    a = expand(parse_sweep(_spec(grid={"seed": [0, 1]})), tmp_path)
    b = expand(parse_sweep(_spec(grid={"seed": [1, 0]}, name="other")), tmp_path)
    assert {j.job_id for j in a} == {j.job_id for j in b}  # order and sweep name do not matter
    # writing a default explicitly is the same job; changing a value is another
    same = expand(parse_sweep(_spec(base={"source": "toy", "iterations": 3, "reward.c2": 0.4})), tmp_path)
    base = expand(parse_sweep(_spec()), tmp_path)
    other = expand(parse_sweep(_spec(base={"source": "toy", "iterations": 4})), tmp_path)
    assert same[0].job_id == base[0].job_id != other[0].job_id
    assert base[0].job_id == stable_hash(base[0].config)


def test_station_file_content_is_part_of_the_identity(tmp_path: Path) -> None:
    text = default_station_path().read_text()
    (tmp_path / "a.yaml").write_text(text)
    (tmp_path / "b.yaml").write_text(text.replace("plan_area_m2: 600", "plan_area_m2: 650"))
    jobs = expand(parse_sweep(_spec(grid={"station": ["a.yaml", "b.yaml"]})), tmp_path)
    assert jobs[0].job_id != jobs[1].job_id
    assert jobs[1].station.tank.plan_area_m2 == 650
    assert jobs[0].config["station"]["path"] == str(tmp_path / "a.yaml")
    # overrides make a synthetic fleet from one file
    fleet = expand(
        parse_sweep(_spec(jobs=[{"station_overrides": {"name": "s2", "tank.plan_area_m2": 500}}])), tmp_path
    )
    assert fleet[0].station.name == "s2" and fleet[0].station.tank.plan_area_m2 == 500


def test_pipeline_jobs_of_one_station_share_a_preparation(tmp_path: Path) -> None:
    spec = parse_sweep(
        {
            "base": {"source": "pipeline", "pipeline.days": 20},
            "grid": {"seed": [0, 1], "forecasts": ["none", "perfect"]},
        }
    )
    jobs = expand(spec, tmp_path)
    assert len({j.prepare_id for j in jobs}) == 1 and jobs[0].prepare_id is not None
    other = expand(parse_sweep({"base": {"source": "pipeline", "pipeline.days": 21}}), tmp_path)
    assert other[0].prepare_id != jobs[0].prepare_id


def test_errors_name_the_key_and_the_fix(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="learnign_rate.*unknown key"):
        expand(parse_sweep(_spec(grid={"learnign_rate": [1e-3]})), tmp_path)
    with pytest.raises(ConfigError, match="grid.seed is an empty list"):
        parse_sweep(_spec(grid={"seed": []}))
    with pytest.raises(ConfigError, match="same configuration"):
        expand(parse_sweep(_spec(grid={"seed": [0, 0]})), tmp_path)
    with pytest.raises(ConfigError, match="no data folder"):
        expand(parse_sweep({"base": {"source": "emulator", "emulator": "m"}}), tmp_path)
    with pytest.raises(ConfigError, match="station file .*nope.yaml not found"):
        expand(parse_sweep(_spec(base={"station": "nope.yaml"})), tmp_path)
    with pytest.raises(ConfigError, match="retries"):
        parse_sweep(_spec(retries=-1))


def test_flatten() -> None:
    assert flatten({"reward": {"c1": 1, "c2": 2}, "seed": 0, "env_options": {"a": 1}}) == {
        "reward.c1": 1,
        "reward.c2": 2,
        "seed": 0,
        "env_options": {"a": 1},
    }


@pytest.mark.parametrize("path", sorted((REPO / "stations" / "sweeps").glob("*.yaml")), ids=lambda p: p.name)
def test_example_sweep_files_expand(path: Path) -> None:
    spec, root = load_sweep(path)
    jobs = expand(spec, root, str(path))
    assert jobs
    doc = yaml.safe_load(path.read_text())
    assert doc.get("name")
