"""The rules' reference figures read from an evaluation report (``--report``)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from wetwell.dashboard.app import rules_reference


def test_rules_reference_per_day(tmp_path: Path) -> None:
    doc = {
        "test_days": 4.0,
        "scenarios": {
            "rules": {
                "emulator": {
                    "energy_mwh": 9.0,
                    "alarm_records": 2,
                    "starts_per_day": 70.0,
                    "kwh_per_m3": 0.05,
                },
                "plant": {"energy_mwh": 8.0, "alarm_records": 12, "starts_per_day": 65.0, "kwh_per_m3": 0.04},
            }
        },
    }
    (tmp_path / "evaluation.json").write_text(json.dumps(doc))
    ref = rules_reference(tmp_path)
    assert ref is not None
    assert ref["energy_kwh_per_day"] == pytest.approx(2000.0)  # the plant side: 8 MWh over 4 days
    assert ref["alarm_records_per_day"] == pytest.approx(3.0)
    assert ref["starts_per_day"] == 65.0 and ref["kwh_per_m3"] == 0.04
    assert "plant" in ref["source"] and "4.0 test days" in ref["source"]
    assert rules_reference(tmp_path / "missing") is None and rules_reference(None) is None
