"""The service's stuck check is the ingest's rule: the intake at its cap, a meter at its limit, a dead RTU."""

from __future__ import annotations

import numpy as np

from wetwell.config import Station
from wetwell.service.tags import TagMap
from wetwell.service.validate import RawReading, ReadingValidator

STEP_S = 120.0


def _stream(
    station: Station, tagmap: TagMap, inflow: np.ndarray, level: np.ndarray, outflow: np.ndarray
) -> list:
    """Feed level, inflow and outflow one step apart; returns the inflow readings."""
    v = ReadingValidator(tagmap, speedup=1.0, station=station)
    out = []
    for k in range(inflow.size):
        t = k * STEP_S
        raw = {
            "level_m": RawReading(float(level[k]), t),
            "inflow_m3h": RawReading(float(inflow[k]), t),
            "outflow_m3h": RawReading(float(outflow[k]), t),
        }
        out.append(v.validate(raw, t + 1.0)["inflow_m3h"])
    return out


def _alive(n: int) -> tuple[np.ndarray, np.ndarray]:
    k = np.arange(n)
    return 6.0 + 0.3 * np.sin(k / 7.0), 9000.0 + 800.0 * np.cos(k / 5.0)


def test_the_intake_at_the_inlet_cap_is_not_stuck(station: Station, tagmap: TagMap) -> None:
    """Issue 22's storm: the meter sat at the 14,400 m³/h the inlet works pass; the check called it stuck."""
    n = 40
    cap = station.virtual.intake.max_m3h
    inflow = np.concatenate([9000 + 50 * np.random.default_rng(0).standard_normal(10), np.full(n - 10, cap)])
    level, outflow = _alive(n)
    got = _stream(station, tagmap, inflow, level, outflow)
    assert all(r.valid and r.reason == "" for r in got)


def test_a_meter_at_an_undeclared_limit_stays_valid_and_a_dead_rtu_is_stuck(
    station: Station, tagmap: TagMap
) -> None:
    stuck_after = tagmap.reads["inflow_m3h"].stuck_after_s
    assert stuck_after is not None
    n = 40
    first_flagged = 10 + int(np.ceil(stuck_after / STEP_S))
    inflow = np.concatenate(
        [9000 + 50 * np.random.default_rng(1).standard_normal(10), np.full(n - 10, 12_000.0)]
    )
    level, outflow = _alive(n)
    got = _stream(station, tagmap, inflow, level, outflow)
    assert all(r.valid for r in got)
    assert [k for k, r in enumerate(got) if r.reason.startswith("meter_at_limit")][0] == first_flagged
    # The whole RTU frozen: level and outflow stop too, so the intake is a dead reading.
    level[10:], outflow[10:] = level[10], outflow[10]
    got = _stream(station, tagmap, inflow, level, outflow)
    bad = [k for k, r in enumerate(got) if not r.valid]
    assert bad and bad[0] == first_flagged and got[-1].reason.startswith("stuck:")
    assert got[-1].value == got[first_flagged - 1].value  # the last valid value is held
