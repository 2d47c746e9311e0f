"""The outflow limit at an hourly control step (``control.step_s: 3600``), from the plant's own log.

At an hour a step moves the level much further than at 2 or 15 min, so the cap's reckoning at
the highest level the step can reach (``control/outflow.py``) is tested where it matters most.
The station is the tunnel (two pump sizes, a flat sump) with its step and the rules' delays set
to an hour; the judge is the virtual station's integration of each step (its substeps), as in
``test_outflow_cap.py``, whose helpers run the loop.
"""

from __future__ import annotations

import numpy as np

from tests.control.test_outflow_cap import FullPower, Recorder, _run
from wetwell.config import Station, default_station_path, load_station
from wetwell.control.rules import RuleController
from wetwell.control.safety import SafetyLimits, SafetySupervisor

CAP_M3H = 20000.0  # the tunnel's 15-min test's cap: below its rules' uncapped peak outflow


def _hourly(cap: float | None) -> Station:
    raw = load_station(default_station_path().parent / "tunnel.yaml").model_dump()
    raw["control"]["step_s"] = 3600
    raw["rules"]["start_delay_s"] = 3600
    raw["rules"]["stop_delay_s"] = 3600
    raw["outflow_max_m3h"] = cap
    st = Station.model_validate(raw)
    assert st.step_s == 3600
    return st


def test_the_rules_keep_the_cap_at_an_hourly_step() -> None:
    free, _ = _run(_hourly(None), RuleController(), days=6.0)
    assert free["outflow_m3h"].max() > CAP_M3H * 1.1, "without the cap the rules exceed it: the test can fail"
    st = _hourly(CAP_M3H)
    traj, level_start = _run(st, RuleController(), days=6.0)
    out = traj["outflow_m3h"].to_numpy()
    zone = level_start < st.levels.alarm_m
    assert zone.mean() > 0.9
    assert not np.any(zone & (out > CAP_M3H + 1e-9)), (
        out[zone].max(),
        np.flatnonzero(zone & (out > CAP_M3H)),
    )
    assert np.count_nonzero(zone & (out > 0.95 * CAP_M3H)) >= 2  # the cap binds


def test_the_supervisor_cuts_a_flat_out_policy_at_an_hourly_step() -> None:
    # flat out, the pumps draw the tunnel down to its sump within an hour, so the hour's mean
    # outflow peaks near 16,000 m³/h: a lower cap than the rules' test, for the policy to break it
    cap = 12000.0
    st = _hourly(cap)
    raw, _ = _run(st, FullPower(), days=2.0)
    assert raw["outflow_m3h"].max() > cap * 1.2  # flat out, the policy breaks the limit
    rec = Recorder(SafetySupervisor(FullPower(), RuleController(), SafetyLimits()))
    traj, level_start = _run(st, rec, days=2.0)
    out = traj["outflow_m3h"].to_numpy()
    zone = level_start < st.levels.alarm_m
    assert not np.any(zone & (out > CAP_M3H + 1e-9)), (
        out[zone].max(),
        np.flatnonzero(zone & (out > CAP_M3H)),
    )
    named = [i for i, d in enumerate(rec.decisions) if any(x.startswith("outflow_max:") for x in d.limited)]
    assert len(named) >= 5 and all(zone[i] for i in named)
