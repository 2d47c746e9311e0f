"""The station file: defaults, derived values and clear errors for bad files."""

from __future__ import annotations

import copy
from pathlib import Path

import pytest
import yaml

from wetwell.config import load_station, station_from_dict
from wetwell.errors import ConfigError

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture()
def raw():
    data = yaml.safe_load((REPO / "stations" / "default.yaml").read_text())
    return {k: v for k, v in data.items() if not k.startswith("_")}


def test_default_station_is_the_papers(station):
    assert station.n_pumps == 5
    assert station.installed_power_kw == 550
    assert station.is_vfd.tolist() == [True, True, True, True, False]
    assert station.levels.alarm_m == 7.2 and station.levels.overflow_m == 8.0
    assert station.step_s == 120


@pytest.mark.parametrize(
    ("edit", "expect"),
    [
        (lambda d: d["levels"].update(setpoint_m=7.5), "setpoint_m (7.5) must be below alarm_m (7.2)"),
        (lambda d: d["tank"].update(plan_area_m2=-3), "tank.plan_area_m2 = -3"),
        (
            lambda d: d.update(tank={"level_m": [0, 5, 4, 9], "volume_m3": [0, 1, 2, 3]}),
            "level_m must be strictly increasing",
        ),
        (lambda d: d.update(colour="blue"), "colour = 'blue': unknown key"),
        (lambda d: d["pumps"][0].update(rated_power_kw=0), "pumps.0.rated_power_kw = 0"),
        (
            lambda d: d["pumps"][0].update(drive={"kind": "vfd", "min_freq_hz": 50, "max_freq_hz": 40}),
            "min_freq_hz (50.0) must be below max_freq_hz (40.0)",
        ),
        (
            lambda d: d.update(tank={"level_m": [0, 5], "volume_m3": [0, 100]}),
            "below levels.overflow_m",
        ),
    ],
)
def test_bad_station_files_name_field_value_and_rule(raw, edit, expect):
    data = copy.deepcopy(raw)
    edit(data)
    with pytest.raises(ConfigError) as err:
        station_from_dict(data, "bad.yaml")
    assert "bad.yaml" in str(err.value)
    assert expect in str(err.value)


def test_pump_curve_from_datasheet_points(raw):
    data = copy.deepcopy(raw)
    data["pumps"][0]["curve"] = {"points": [[0.0, 11.0], [0.5, 9.75], [1.0, 6.0]]}
    st = station_from_dict(data)
    h0, k = st.pumps[0].curve.coefficients
    assert h0 == pytest.approx(11.0) and k == pytest.approx(5.0)


def test_missing_file_and_not_yaml(tmp_path):
    with pytest.raises(ConfigError, match="station file not found"):
        load_station(tmp_path / "nope.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("- just\n- a list\n")
    with pytest.raises(ConfigError, match="expected a mapping"):
        load_station(bad)


def test_different_pump_count_and_step(raw):
    data = copy.deepcopy(raw)
    data["pumps"] = data["pumps"][:3]
    data["control"] = {"step_s": 900, "physics_substeps": 6}
    st = station_from_dict(data)
    assert st.n_pumps == 3 and st.step_s == 900 and st.physics_dt_s == 150
    assert st.canonical_columns[-1] == "pump3_online"


# ---------------------------------------------------------------- refusals of issue 14


@pytest.mark.parametrize(
    ("edit", "expect"),
    [
        (
            lambda d: d["rising_main"].update(discharge_elevation_m=25.0),
            "pumps[0] (P1): shut-off head 12.0 m at 50 Hz does not exceed the static head at the alarm "
            "level (17.8 m",
        ),
        (lambda d: d["tank"].update(plan_area_m2=float("inf")), "tank.plan_area_m2 = inf"),
        (lambda d: d["levels"].update(alarm_m=float("nan")), "levels.alarm_m = nan"),
        (
            lambda d: d["rules"].update(high_level_all_on_m=8.5, high_level_off_m=7.2),
            "rules.high_level_all_on_m = 8.5 m is at or above levels.overflow_m = 8.0 m",
        ),
        (
            lambda d: d["pumps"][0].update(drive={"kind": "vfd", "min_freq_hz": 52, "max_freq_hz": 50}),
            "min_freq_hz (52.0) must be below max_freq_hz (50.0)",
        ),
        (
            lambda d: d["pumps"][1]["efficiency"].update(bep_efficiency=1.2),
            "pumps.1.efficiency.bep_efficiency = 1.2: Input should be less than or equal to 1",
        ),
        (
            lambda d: d["pumps"][2].update(motor_drive_efficiency=1.05),
            "pumps.2.motor_drive_efficiency = 1.05",
        ),
        (
            lambda d: [p.update(available=False) for p in d["pumps"]],
            "every pump is marked available: false",
        ),
        (
            lambda d: d.update(tank={"level_m": [0, 1, 2, 3, 9], "volume_m3": [0, 0, 10, 10, 30]}),
            "volume_m3 must rise strictly above the flat sump",
        ),
    ],
)
def test_station_files_refused_with_field_value_and_why(raw, edit, expect):
    data = copy.deepcopy(raw)
    edit(data)
    with pytest.raises(ConfigError) as err:
        station_from_dict(data, "bad.yaml")
    assert expect in str(err.value)


def test_inf_and_nan_in_a_yaml_file_are_refused(tmp_path):
    text = (REPO / "stations" / "default.yaml").read_text().replace("plan_area_m2: 600", "plan_area_m2: .inf")
    path = tmp_path / "inf.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=r"tank.plan_area_m2 = inf"):
        load_station(path)


def test_duplicate_yaml_keys_are_refused_naming_the_lines(tmp_path):
    text = (REPO / "stations" / "default.yaml").read_text()
    text = text.replace("  alarm_m: 7.2\n", "  alarm_m: 7.2\n  alarm_m: 7.6\n")
    path = tmp_path / "dup.yaml"
    path.write_text(text)
    with pytest.raises(
        ConfigError, match=r"key 'alarm_m' is given twice in one mapping \(line \d+ and line \d+\)"
    ):
        load_station(path)


def test_a_merged_key_may_be_overridden(station):
    # default.yaml's P5 merges the VFD pump and overrides its drive: not a duplicate.
    assert station.pumps[4].drive.kind == "fixed"


def test_flat_sump_table_is_accepted_and_its_top_known(raw):
    data = copy.deepcopy(raw)
    data["tank"] = {"level_m": [0.0, 0.8, 1.5, 9.0], "volume_m3": [0.0, 0.0, 400.0, 9000.0]}
    st = station_from_dict(data, "sump.yaml")
    assert st.tank.sump_top_m == 0.8
    from wetwell.station.tank import TankGeometry

    geom = TankGeometry.from_station(st)
    assert float(geom.volume(0.5)) == 0.0 and float(geom.volume(1.5)) == 400.0
    assert float(geom.level(400.0)) == pytest.approx(1.5)


def test_tunnel_station_is_plausible():
    st = load_station(REPO / "stations" / "tunnel.yaml")
    assert st.n_pumps == 8 and st.step_s == 900 and st.available.tolist() == [True] * 7 + [False]
    assert sorted({p.rated_power_kw for p in st.pumps}) == [185, 350]
    assert st.control.physics_substeps == 15 and st.scada.gap_tolerance_s == 2250
    # Every available pump lifts at the alarm level even at its minimum frequency ...
    from wetwell.station.hydraulics import PumpSet, operating_point

    static_m = st.rising_main.discharge_elevation_m - st.levels.alarm_m
    for p in st.pumps:
        h0, _ = p.curve.coefficients
        assert h0 * (p.drive.min_freq_hz / p.drive.rated_freq_hz) ** 2 > static_m
    # ... and the seven in service at full speed carry the largest intake at the set-point.
    pumps = PumpSet.from_station(st)
    speed = st.available.astype(float)
    _, flows_m3s = operating_point(speed, st.levels.setpoint_m, pumps)
    total_m3h = float(flows_m3s.sum()) * 3600.0
    assert total_m3h > st.virtual.intake.max_m3h


def test_extends_lays_a_file_over_another(tmp_path):
    motors = load_station(REPO / "stations" / "default_motors.yaml")
    base = load_station(REPO / "stations" / "default.yaml")
    assert motors.name == "default_motors" and motors.tank == base.tank and motors.levels == base.levels
    assert all(p.limits.max_starts_per_hour == 6 and p.limits.min_run_s == 600 for p in motors.pumps)
    assert motors.tariff is not None and motors.cleanout is not None
    assert motors.alternation.by == "run_hours" and base.alternation.by == "none"
    assert base.tariff is None and not base.has_motor_limits and motors.has_motor_limits
    (tmp_path / "a.yaml").write_text("extends: b.yaml\n")
    (tmp_path / "b.yaml").write_text("extends: a.yaml\n")
    with pytest.raises(ConfigError, match="extends itself"):
        load_station(tmp_path / "a.yaml")
    (tmp_path / "c.yaml").write_text("extends: missing.yaml\n")
    with pytest.raises(ConfigError, match=r"missing.yaml: station file not found \(extends: in"):
        load_station(tmp_path / "c.yaml")


def test_a_relative_price_file_is_taken_from_the_station_folder(tmp_path):
    (tmp_path / "s.yaml").write_text(
        f"extends: {REPO / 'stations' / 'default.yaml'}\ntariff: {{series: {{file: prices.csv}}}}\n"
    )
    st = load_station(tmp_path / "s.yaml")
    assert st.tariff is not None and st.tariff.series is not None
    assert Path(st.tariff.series.file) == tmp_path / "prices.csv"


@pytest.mark.parametrize(
    ("edit", "expect"),
    [
        (lambda d: d["pumps"][0].update(limits={"max_starts_per_hour": 0}), "max_starts_per_hour = 0"),
        (
            lambda d: d["pumps"][0].update(limits={"max_starts_per_hour": 6, "max_starts_per_day": 4}),
            "max_starts_per_day (4) is below max_starts_per_hour (6)",
        ),
        (lambda d: d.update(cleanout={"level_m": 2.8}), "cleanout.level_m = 2.8 m must lie at or above"),
        (lambda d: d.update(cleanout={"level_m": 3.5, "window_h": [3, 3]}), "window_h must be two different"),
        (lambda d: d.update(outflow_max_m3h=0), "outflow_max_m3h = 0"),
        (lambda d: d.update(alternation={"by": "age"}), "alternation.by = 'age'"),
    ],
)
def test_money_and_motor_sections_refuse_bad_values(raw, edit, expect):
    data = copy.deepcopy(raw)
    edit(data)
    with pytest.raises(ConfigError) as err:
        station_from_dict(data, "bad.yaml")
    assert expect in str(err.value)


def test_pump_types_group_identical_pumps():
    tunnel = load_station(REPO / "stations" / "tunnel.yaml")
    assert tunnel.pump_types.tolist() == [0, 0, 0, 0, 1, 1, 1, 1]
