"""The tag map: the shipped one fits the default station; mistakes are refused clearly."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from wetwell.config import Station
from wetwell.control.base import PumpCommand
from wetwell.errors import ConfigError
from wetwell.service.opcua_server import node_id
from wetwell.service.tags import TagMap, default_tagmap_path, load_tagmap, tagmap_from_dict


def _raw() -> dict[str, Any]:
    data: dict[str, Any] = yaml.safe_load(default_tagmap_path().read_text())
    return data


def test_shipped_map_matches_the_server_address_space(station: Station) -> None:
    tm = load_tagmap(default_tagmap_path(), station)
    assert tm.reads["level_m"].node == node_id("Level")
    for i in range(1, station.n_pumps + 1):
        assert tm.setpoints[f"pump{i}_power_frac"].node == node_id(f"Pump{i}.PowerSetpoint")
        assert tm.reads[f"pump{i}_freq_hz"].node == node_id(f"Pump{i}.Frequency")
    assert tm.kinds(station.n_pumps) == ["power_frac", "freq_hz"]


def test_unit_conversion_against_hand_values(station: Station) -> None:
    data = _raw()
    data["reads"]["level_m"] = {"node": "ns=2;s=X.Level", "unit": "cm"}
    data["reads"]["inflow_m3h"] = {"node": "ns=2;s=X.Q", "unit": "l/s", "scale": 2.0, "offset": 1.0}
    tm = tagmap_from_dict(data)
    assert tm.to_canonical("level_m", 612) == pytest.approx(6.12)
    # (1000 * 2 + 1) l/s × 3.6 = 7203.6 m³/h
    assert tm.to_canonical("inflow_m3h", 1000.0) == pytest.approx(7203.6)
    assert np.isnan(tm.to_canonical("level_m", "broken"))
    assert tm.to_canonical("pump1_online", True) == 1.0


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda d: d["reads"].update({"levl_m": {"node": "ns=2;s=A"}}), "unknown signal"),
        (lambda d: d["reads"]["level_m"].update({"node": "Station.Level"}), "not an OPC UA node id"),
        (lambda d: d["reads"]["level_m"].update({"unit": "furlong"}), "unknown level unit"),
        (lambda d: d["reads"]["level_m"].update({"min": 5, "max": 1}), "must be below"),
        (lambda d: d["setpoints"].update({"pump1_speed": {"node": "ns=2;s=A"}}), "unknown set-point"),
        (lambda d: d["setpoints"]["pump2_freq_hz"].update({"node": "ns=2;s=Station.Level"}), "also mapped"),
        (lambda d: d.update({"colour": "blue"}), "unknown key"),
        (lambda d: d["safety"].update({"guard_look_ahead": True}), "write rise or command"),
        (lambda d: d["safety"].update({"guard_look_ahead": "ahead"}), "'off', 'rise' or 'command'"),
    ],
)
def test_invalid_maps_are_refused(edit: Any, message: str) -> None:
    data = _raw()
    edit(data)
    with pytest.raises(ConfigError, match=message):
        tagmap_from_dict(data, "my.tags.yaml")


@pytest.mark.parametrize("word", ["off", "rise", "command"])
def test_the_look_ahead_is_read_as_written_in_yaml(tmp_path: Any, word: str) -> None:
    """An unquoted ``off`` is YAML 1.1's false: it still means the level-alone guard."""
    shipped = default_tagmap_path().read_text()
    assert "guard_look_ahead: off " in shipped  # the shipped map names the option, unquoted
    text = shipped.replace("guard_look_ahead: off ", f"guard_look_ahead: {word} ")
    path = tmp_path / "station.tags.yaml"
    path.write_text(text)
    assert load_tagmap(path).safety.guard_look_ahead == word


def test_map_must_cover_the_station(station: Station) -> None:
    data = _raw()
    del data["reads"]["pump3_online"]
    with pytest.raises(ConfigError, match="pump3_online"):
        tagmap_from_dict(data).check_against(station)
    data = _raw()
    data["reads"]["pump6_power_kw"] = {"node": "ns=2;s=P6"}
    with pytest.raises(ConfigError, match="has 5"):
        tagmap_from_dict(data).check_against(station)


def test_writes_scale_and_refuse_unmapped_kinds(station: Station) -> None:
    data = _raw()
    data["setpoints"] = {
        f"pump{i}_power_frac": {"node": f"ns=2;s=SP{i}", "scale": 100.0} for i in range(1, 6)
    }
    tm = tagmap_from_dict(data)
    plan = tm.writes(PumpCommand(power_frac=np.array([0.5, 0, 0, 0, 1])))
    assert plan[0] == ("ns=2;s=SP1", 50.0) and plan[4] == ("ns=2;s=SP5", 100.0)
    with pytest.raises(ConfigError, match="pump1_freq_hz"):
        tm.writes(PumpCommand(freq_hz=np.zeros(5)))


@settings(max_examples=200, deadline=None)
@given(
    values=st.lists(st.floats(allow_nan=True, allow_infinity=True), min_size=5, max_size=5),
    kind=st.sampled_from(["power_frac", "freq_hz"]),
)
def test_writes_only_ever_target_set_point_nodes(tagmap: TagMap, values: list[float], kind: str) -> None:
    plan = tagmap.writes(PumpCommand(**{kind: np.array(values)}))
    assert {node for node, _ in plan} <= tagmap.writable_nodes
    assert not {node for node, _ in plan} & {t.node for t in tagmap.reads.values()}
