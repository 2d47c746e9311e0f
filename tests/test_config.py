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
