"""The evaluation stage end to end on a small real pipeline, and on a different station."""

from __future__ import annotations

import copy
import json

import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from wetwell.cli import app
from wetwell.config import default_station_path, load_station
from wetwell.errors import ModelError
from wetwell.evaluate.kpis import FIGURES
from wetwell.evaluate.scenarios import find_policy_runs

SCENARIOS = {
    "history",
    "rules",
    "ppo_none",
    "ppo_perfect",
    "ppo_none_raw",
    "ppo_perfect_raw",
    "mpc_perfect",
    "optimum",
}


def _invoke(*args: str) -> None:
    res = CliRunner().invoke(app, list(args))
    assert res.exit_code == 0, res.output


def _station_file(path, edit=None):
    raw = yaml.safe_load(default_station_path().read_text())
    data = copy.deepcopy({k: v for k, v in raw.items() if not k.startswith("_")})
    if edit is not None:
        edit(data)
    path.write_text(yaml.safe_dump(data))
    return str(path)


@pytest.fixture(scope="module")
def pipeline(tmp_path_factory):
    """24 simulated days → ingest → emulator → two tiny PPO runs → evaluate (all through the CLI).

    The historian drops out often here, so the record splits into many episodes and the test
    share (20 % of the steps) stays small enough for a quick evaluation.
    """
    d = tmp_path_factory.mktemp("eval")
    st = _station_file(d / "station.yaml", lambda s: s["virtual"]["recorder"].update(outages_per_year=120))
    _invoke("simulate", "--station", st, "--days", "24", "--seed", "3", "--out", str(d / "history.parquet"))
    _invoke("ingest", str(d / "history.parquet"), "--station", st, "--out", str(d / "data"))
    _invoke(
        "emulator",
        "fit",
        "--station",
        st,
        "--data",
        str(d / "data"),
        "--out",
        str(d / "emulator"),
        "--no-drift",
    )
    for variant in ("none", "perfect"):
        _invoke(
            "train",
            "--data",
            str(d / "data"),
            "--emulator",
            str(d / "emulator"),
            "--forecasts",
            variant,
            "--out",
            str(d / "runs" / variant),
            "--iterations",
            "4",
            "--set",
            "eval_every=2",
            "--no-progress",
        )
    _invoke(
        "evaluate",
        "--data",
        str(d / "data"),
        "--emulator",
        str(d / "emulator"),
        "--runs",
        str(d / "runs"),
        "--out",
        str(d / "report"),
        "--mpc-replan-every",
        "6",  # the suite's time; the demo plans every step
    )
    return d, json.loads((d / "report" / "evaluation.json").read_text())


def test_report_shape(pipeline):
    d, doc = pipeline
    assert set(doc["scenarios"]) == SCENARIOS
    assert set(doc["scenarios"]["history"]) == {"plant"}
    for name in SCENARIOS - {"history"}:
        assert set(doc["scenarios"][name]) == {"emulator", "plant"}
        for side in ("emulator", "plant"):
            extra = {"solve_cpu_ms_p50", "solve_cpu_ms_p99", "plans"} if name.startswith("mpc_") else set()
            if side == "emulator":
                extra.add("outside_envelope_share")
            assert set(doc["scenarios"][name][side]) == set(FIGURES) | extra
    html = (d / "report" / "index.html").read_text()
    assert html.count("data:image/png;base64,") >= 3 and "Model versus plant" in html
    assert doc["training_quartiles"]["ppo_none"]["evaluations"] >= 1


def test_agents_run_supervised_with_the_tag_maps_limits(pipeline):
    """The headline agents run under the supervisor (takeovers counted); the raw rows without it."""
    _, doc = pipeline
    assert doc["safety"]["tags"].endswith("default.tags.yaml")
    assert doc["safety"]["limits"]["guard_level_m"] is None  # below the station's alarm level:
    assert doc["safety"]["limits"]["guard_below_alarm_m"] == pytest.approx(0.2)  # 7.0 m here
    steps = doc["test_steps"] - doc["test_episodes"]
    for variant in ("none", "perfect"):
        for side in ("emulator", "plant"):
            sup, raw = doc["scenarios"][f"ppo_{variant}"][side], doc["scenarios"][f"ppo_{variant}_raw"][side]
            assert 0 <= sup["fallback_steps"] <= steps and sup["takeovers_per_day"] >= 0
            assert raw["fallback_steps"] is None and raw["takeovers_per_day"] is None
            # The low-level guard keeps a deployed agent out of dry running on the physics.
            if side == "plant":
                assert sup["dry_records"] == 0, variant


def test_mpc_runs_deployed_beside_ppo(pipeline):
    """MPC plans on the emulator under the same supervisor, with its plan times reported."""
    _, doc = pipeline
    assert doc["mpc"]["uncertainty"] == "upper" and doc["mpc"]["replan_every_steps"] == 6
    assert doc["mpc"]["start_cost_kwh"] == 0.0  # the tiny runs keep the paper's reward: no start price
    # no episode forecasts in this folder: the probabilistic MPC is left out, and the report says why
    assert doc["mpc"]["variants"] == ["perfect"] and "forecast fit" in doc["mpc"]["skipped"]
    steps = doc["test_steps"] - doc["test_episodes"]
    sc = doc["scenarios"]
    for variant in ("perfect",):
        for side in ("emulator", "plant"):
            f = sc[f"mpc_{variant}"][side]
            assert 0 <= f["fallback_steps"] <= steps
            assert f["plans"] >= steps / 6 and 0 < f["solve_cpu_ms_p50"] <= f["solve_cpu_ms_p99"] < 1000.0
            # planning ahead on the intake beats holding a fixed level
            assert f["alarm_records"] <= sc["rules"][side]["alarm_records"], (variant, side)


def test_optimum_is_the_yardstick(pipeline):
    _, doc = pipeline
    sc = doc["scenarios"]
    for side in ("emulator", "plant"):
        best = sc["optimum"][side]
        disc = doc["optimum_discretisation_mwh"][side]
        assert sc["rules"][side]["saving_captured"] == pytest.approx(0.0)
        assert best["saving_captured"] == pytest.approx(1.0)
        for name in SCENARIOS - {"history", "optimum"}:
            other = sc[name][side]
            assert best["alarm_records"] - best["unavoidable_alarms"] <= other["alarm_records"], (name, side)
            if other["alarm_records"] <= best["alarm_records"]:
                assert other["energy_mwh"] >= best["energy_mwh"] - disc, (name, side)


def test_rules_on_the_physics_track_the_record(pipeline):
    """Same controller, same intake, same plant physics: the closed loop reproduces the history."""
    _, doc = pipeline
    hist, rules = doc["scenarios"]["history"]["plant"], doc["scenarios"]["rules"]["plant"]
    assert rules["energy_mwh"] == pytest.approx(hist["energy_mwh"], rel=0.05)
    assert rules["level_mean_m"] == pytest.approx(hist["level_mean_m"], abs=0.1)


def test_run_folders_are_checked(pipeline, tmp_path):
    d, _ = pipeline
    with pytest.raises(ModelError, match="no trained policy"):
        find_policy_runs([tmp_path])
    with pytest.raises(ModelError, match="a second 'none' policy"):
        find_policy_runs([d / "runs" / "none", d / "runs" / "none"])


def _small(data):
    data["name"] = "small"
    data["pumps"] = [data["pumps"][0], data["pumps"][1], data["pumps"][4]]  # two VFD + the fixed-speed pump
    data["control"] = {"step_s": 900, "physics_substeps": 3}
    data["tank"] = {"plan_area_m2": 2500}
    data["virtual"]["intake"]["dry_weather_mean_m3h"] = 3500
    data["virtual"]["intake"]["storm_peak_mean_m3h"] = 3000
    data["scada"]["gap_tolerance_s"] = 3600


def test_same_commands_on_a_three_pump_station_with_15_minute_steps(tmp_path):
    s = _station_file(tmp_path / "small.yaml", _small)
    st = load_station(s)
    assert st.n_pumps == 3 and st.step_s == 900
    _invoke("simulate", "--station", s, "--days", "60", "--seed", "1", "--out", str(tmp_path / "h.parquet"))
    _invoke(
        "ingest",
        str(tmp_path / "h.parquet"),
        "--station",
        s,
        "--out",
        str(tmp_path / "data"),
        "--min-steps",
        "100",
    )
    _invoke(
        "emulator",
        "fit",
        "--station",
        s,
        "--data",
        str(tmp_path / "data"),
        "--out",
        str(tmp_path / "em"),
        "--no-drift",
    )
    _invoke(
        "train",
        "--data",
        str(tmp_path / "data"),
        "--emulator",
        str(tmp_path / "em"),
        "--forecasts",
        "perfect",
        "--out",
        str(tmp_path / "run"),
        "--iterations",
        "3",
        "--set",
        "eval_every=3",
        "--no-progress",
    )
    _invoke(
        "evaluate",
        "--data",
        str(tmp_path / "data"),
        "--emulator",
        str(tmp_path / "em"),
        "--runs",
        str(tmp_path / "run"),
        "--out",
        str(tmp_path / "rep"),
        "--mpc-replan-every",
        "2",
    )
    doc = json.loads((tmp_path / "rep" / "evaluation.json").read_text())
    assert doc["station"] == "small"
    assert np.isfinite(doc["scenarios"]["ppo_perfect"]["plant"]["energy_mwh"])
    # MPC on three pumps of two kinds at 15-min steps, under the supervisor, on both sides
    for side in ("emulator", "plant"):
        mpc = doc["scenarios"]["mpc_perfect"][side]
        assert np.isfinite(mpc["energy_mwh"]) and mpc["plans"] > 0
        assert (
            mpc["dry_records"] == 0
            and mpc["alarm_records"] <= doc["scenarios"]["rules"][side]["alarm_records"]
        )


def test_an_unfit_emulator_and_runs_outside_its_envelope_carry_a_banner(pipeline, tmp_path):
    """The report says where its figures stand outside the data: JSON warnings and an HTML banner."""
    from wetwell.evaluate.report import write_report
    from wetwell.evaluate.scenarios import history_result, load_test_episodes

    d, doc = pipeline
    for name in SCENARIOS - {"history"}:
        share = doc["scenarios"][name]["emulator"]["outside_envelope_share"]
        assert 0.0 <= share <= 1.0, name
    st = load_station(default_station_path())
    episodes = load_test_episodes(d / "data", st, [])[:1]
    results = {
        "history": {"plant": [history_result(episodes[0], st)]},
        "rules": {"emulator": [history_result(episodes[0], st)]},
    }
    n = episodes[0].level_m.size - 1
    unfit = {
        "fit": False,
        "checks": [{"check": "energy_gap_frac", "value": 0.31, "threshold": 0.05, "ok": False}],
    }
    out = write_report(
        tmp_path / "rep",
        st,
        episodes,
        results,
        {},
        {"emulator": 0.0, "plant": 0.0},
        outside_envelope={"rules": [(0.5, n)]},
        emulator_fitness=unfit,
    )
    assert len(out["warnings"]) == 2
    assert "not fit" in out["warnings"][0] and "50% of its emulator steps" in out["warnings"][1]
    page = (tmp_path / "rep" / "index.html").read_text()
    assert 'class="warnings"' in page and "Read with care" in page
    fine = write_report(
        tmp_path / "ok",
        st,
        episodes,
        results,
        {},
        {"emulator": 0.0, "plant": 0.0},
        outside_envelope={"rules": [(0.01, n)]},
        emulator_fitness={"fit": True},
    )
    assert fine["warnings"] == [] and 'class="warnings"' not in (tmp_path / "ok" / "index.html").read_text()
