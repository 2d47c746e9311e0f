"""Benchmark: the supervisor's clean-out, on the evaluation's code path.

    .venv/bin/python benchmarks/bench_supervised_cleanout.py [--days 3] [--start 2024-01-15] [--seed 3]
        [--tariff two-rate | day-ahead] [--price-seed 1]

On ``stations/default_motors.yaml`` (a daily clean-out to 3.5 m in the 02:00-06:00 local window,
motor limits, a two-rate tariff), ``--days`` of the virtual station's own intake from ``--start``
(UTC) as one test episode, each controller run by the evaluation's
:func:`wetwell.evaluate.scenarios.run_episode` on the physics, supervised as the evaluation and
the service deploy it (:class:`~wetwell.evaluate.scenarios.Supervised`, default
:class:`SafetyLimits`): a policy that holds the level high and never pumps down (the tests'
``HoldHigh``), with the supervisor's clean-out and with it left to the policy (``does_cleanout``
set, so the supervisor leaves it be: what the evaluation did before); MPC (perfect forecasts,
planned on the physics, the evaluation's settings) planning its own clean-out, leaving it to the
supervisor (``cleanout=False``) and with none. The rules as the reference.

``--tariff day-ahead`` prices the days by a seeded day-ahead series instead of the station's
two-rate table (:func:`wetwell.tariff.day_ahead_prices`, 15-min market time units, Lisbon,
``--price-seed``) and adds MPC planning its clean-out with the window's prices in its
observation (:func:`~wetwell.control.mpc.price_steps_wanted`: ``H`` + the window's steps ahead), so it can choose the
cheapest start (``begin_pumpdown``), beside MPC seeing only its plan's ``H`` (the timing of
before: it begins when the clean-out falls due). Each MPC row gives the local time each
clean-out reached the level and its cost (the row's cost less MPC's without a clean-out).
Figures from ``evaluate/kpis.py``. Writes ``benchmarks/results/supervised_cleanout.md``
(``supervised_cleanout_day_ahead.md`` with ``--tariff day-ahead``).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd
from common import machine_header, write_result

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the tests' policy, one definition
from tests.control.cleanout_helpers import HoldHigh  # noqa: E402
from wetwell.config import Station, default_station_path, load_station  # noqa: E402
from wetwell.control.base import Controller, Observation, PumpCommand  # noqa: E402
from wetwell.control.cleanout import cleanout_timezone  # noqa: E402
from wetwell.control.mpc import ModelPredictiveController, price_steps_wanted, supervised_margin_m  # noqa: E402
from wetwell.control.rules import RuleController  # noqa: E402
from wetwell.control.safety import SafetyLimits  # noqa: E402
from wetwell.evaluate.kpis import figures, money_figures  # noqa: E402
from wetwell.evaluate.scenarios import Supervised, TestEpisode, episode_prices, run_episode  # noqa: E402
from wetwell.station.intake import generate_intake  # noqa: E402
from wetwell.station.plant import PhysicsStepModel, VirtualStation  # noqa: E402
from wetwell.tariff import day_ahead_prices, write_price_series  # noqa: E402

HORIZON = 20  # the forecast's horizon [steps], as the evaluation's MPC sees it


class LeftBe:
    """``inner`` claiming its own clean-outs: the supervisor does not take over for them."""

    does_cleanout = True

    def __init__(self, inner: Controller) -> None:
        self.inner = inner

    def reset(self, station: Station) -> None:
        self.inner.reset(station)

    def act(self, obs: Observation) -> PumpCommand:
        return self.inner.act(obs)


def episode(st: Station, start: pd.Timestamp, days: float, seed: int) -> TestEpisode:
    n = int(round(days * 86400 / st.step_s))
    q = generate_intake(
        st.virtual.intake, start.tz_localize(None), n + 1, st.step_s, np.random.default_rng(seed)
    )["inflow_m3h"].to_numpy()
    k = np.arange(n)[:, None] + 1 + np.arange(HORIZON)[None, :]
    perfect = q[np.minimum(k, n)][:, None, :]  # (N, 1, H): the actual intake of the next H steps
    return TestEpisode(
        episode_id=0,
        inflow_m3h=q,
        online=np.ones((n + 1, st.n_pumps), dtype=bool),
        level_m=np.full(n + 1, st.levels.setpoint_m),
        power_kw=np.zeros((n + 1, st.n_pumps)),
        outflow_m3h=np.zeros(n + 1),
        timestamp=pd.date_range(start, periods=n + 1, freq=pd.Timedelta(seconds=st.step_s)),
        forecasts={"perfect": perfect},
    )


def day_ahead_station(st: Station, start: pd.Timestamp, days: float, seed: int, folder: Path) -> Station:
    """``st`` priced by a seeded day-ahead series (15-min units, Lisbon) covering the days."""
    frame = day_ahead_prices(
        (start - pd.Timedelta(days=1)).date().isoformat(),
        int(np.ceil(days)) + 3,
        900,
        np.random.default_rng(seed),
        timezone="Europe/Lisbon",
    )
    path = write_price_series(frame, folder / "prices.csv")
    tariff = {
        "currency": "EUR",
        "timezone": "Europe/Lisbon",
        "series": {"file": str(path), "column": "price_eur_per_mwh", "unit": "per_mwh"},
    }
    return Station.model_validate(st.model_dump() | {"tariff": tariff})


def reached_local(st: Station, level_m: np.ndarray, start: pd.Timestamp) -> list[str]:
    """Local time (the window's zone) of the first end-of-step level at the clean-out level in
    each local day, HH:MM."""
    c = st.cleanout
    assert c is not None
    ends = (start + pd.to_timedelta((np.arange(level_m.size) + 1) * st.step_s, unit="s")).tz_convert(
        cleanout_timezone(st)
    )
    out: dict[object, str] = {}
    for t, lv in zip(ends, level_m, strict=True):
        if lv <= c.level_m + c.tolerance_m and t.date() not in out:
            out[t.date()] = t.strftime("%H:%M")
    return list(out.values())


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--days", type=float, default=3.0)
    ap.add_argument("--start", default="2024-01-15")
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--tariff", choices=["two-rate", "day-ahead"], default="two-rate")
    ap.add_argument("--price-seed", type=int, default=1)
    args = ap.parse_args()
    st = load_station(default_station_path().parent / "default_motors.yaml")
    start = pd.Timestamp(args.start, tz="UTC")
    tmp = tempfile.TemporaryDirectory()
    if args.tariff == "day-ahead":
        st = day_ahead_station(st, start, args.days, args.price_seed, Path(tmp.name))
    ep = episode(st, start, args.days, args.seed)
    prices = episode_prices(st, ep, HORIZON)
    window_prices = episode_prices(st, ep, price_steps_wanted(st, HORIZON))
    lim = SafetyLimits()

    def mpc(cleanout: bool = True) -> Controller:
        return ModelPredictiveController(
            PhysicsStepModel(st),
            alarm_margin_m=supervised_margin_m(st, lim),
            limits_station=st,
            cleanout=cleanout,
        )

    scenarios: dict[str, tuple[object, str | None]] = {
        "rules": (lambda: RuleController(), None),
        "hold-high policy, supervised": (lambda: Supervised(HoldHigh(), lim), None),
        "hold-high policy, supervised, clean-out left to it": (
            lambda: Supervised(LeftBe(HoldHigh()), lim),
            None,
        ),
        "MPC perfect, supervised, plans its clean-out": (lambda: Supervised(mpc(), lim), "perfect"),
        **(
            {
                "MPC perfect, supervised, plans its clean-out, the window's prices in view": (
                    lambda: Supervised(mpc(), lim),
                    "perfect",
                )
            }
            if args.tariff == "day-ahead"
            else {}
        ),
        "MPC perfect, supervised, the supervisor's clean-out": (
            lambda: Supervised(mpc(False), lim),
            "perfect",
        ),
        "MPC perfect, supervised, no clean-out": (lambda: Supervised(LeftBe(mpc(False)), lim), "perfect"),
    }
    rows = []
    for name, (make, variant) in scenarios.items():
        t0, c0 = time.perf_counter(), time.process_time()
        ctl = make()  # type: ignore[operator]
        seen = window_prices if "window's prices" in name else prices
        res = run_episode(VirtualStation(st), ctl, ep, variant, prices=seen)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        f, m = figures(st, [res]), money_figures(st, [res])
        share = None if res.fallback is None else float(res.fallback.mean())
        reached = reached_local(st, res.level_m[1:], start)
        rows.append((name, f, m, share, wall, cpu, reached))
        print(
            name,
            f"{f['energy_mwh']:.3f} MWh, {m['cost']:.1f} EUR, clean-outs {m['cleanouts_done']}/"
            f"{m['cleanouts_missed']} at {reached}, {wall:.0f} s wall, {cpu:.1f} s CPU",
            flush=True,
        )
    cmd = (
        f"python benchmarks/bench_supervised_cleanout.py --days {args.days:g} --start {args.start} "
        f"--seed {args.seed}"
        + (f" --tariff day-ahead --price-seed {args.price_seed}" if args.tariff == "day-ahead" else "")
    )
    priced = (
        f"a seeded day-ahead series (`day_ahead_prices`, 15-min units, Europe/Lisbon, seed {args.price_seed}; "
        "known as published at 13:00 local)"
        if args.tariff == "day-ahead"
        else "the station's two-rate tariff"
    )
    lines = [
        machine_header("The supervisor's clean-out on the evaluation's path", cmd, "numpy"),
        f"\nStation `default_motors` (daily clean-out to {st.cleanout.level_m if st.cleanout else '-'} m in "
        f"the local window {list(st.cleanout.window_h or ()) if st.cleanout else '-'}), {args.days:g} days of "
        f"generated intake from {args.start} (seed {args.seed}) as one episode, priced by {priced}, the "
        "physics, `evaluate.scenarios.run_episode` under `Supervised` (default `SafetyLimits`). The "
        f"observations carry {HORIZON} prices ahead (the forecast's horizon, as the evaluation gives them), "
        f"{price_steps_wanted(st, HORIZON)} in the row with the window's prices in view. Clean-out cost: the "
        "row's cost less that of MPC with no clean-out.\n",
        "| scenario | alarm records | energy [MWh] | energy corr. [MWh] | cost [EUR] | clean-out cost [EUR] | "
        "limit violations | clean-outs done / missed | level reached (local) | fallback share | wall [s] | CPU [s] |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    base = next(m["cost"] for name, _, m, *_ in rows if name.endswith("no clean-out"))
    for name, f, m, share, wall, cpu, reached in rows:
        extra = (
            f"{m['cost'] - base:.1f}" if name.startswith("MPC") and not name.endswith("no clean-out") else "-"
        )
        lines.append(
            f"| {name} | {f['alarm_records']} | {f['energy_mwh']:.3f} | {f['energy_corrected_mwh']:.3f} | "
            f"{m['cost']:.1f} | {extra} | {m['limit_violations']} | {m['cleanouts_done']} / "
            f"{m['cleanouts_missed']} | {', '.join(reached) or '-'} | "
            f"{'-' if share is None else f'{100 * share:.1f} %'} | {wall:.0f} | {cpu:.1f} |"
        )
    name = "supervised_cleanout_day_ahead" if args.tariff == "day-ahead" else "supervised_cleanout"
    write_result(name, "\n".join(lines) + "\n")
    tmp.cleanup()


if __name__ == "__main__":
    main()
