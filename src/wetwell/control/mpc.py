"""Model-predictive control: the optimum's dynamic programme on a receding horizon.

At every control step the controller plans the set-points of the next ``horizon_steps``
steps on a :class:`~wetwell.control.optimum.StepModel` (the learned emulator or the virtual
station's physics) against the intake forecast it observes, applies the first move and plans
again at the next step from the level it then observes. It is the perfect-information
optimum's DP (:class:`~wetwell.control.optimum.PerfectInformationOptimum`: levels on a grid,
alarm records first, then energy) with two changes that a controller needs:

* **The intake is a forecast.** Step 0 of the plan uses the intake observed now (as every
  controller's observation does); steps 1 … H use the forecast leads 1 … H. Past the last
  lead the last forecast value is held. Without a forecast the observed intake is held
  (persistence).
* **The horizon ends.** Water left in the tank at the end of the plan must still be pumped:
  the plan's terminal value prices the volume above the bottom level at
  ``terminal_kwh_per_m3``. Its default is the least energy per m³ the model reaches at the
  top of the band (the alarm level less the planning margin), the cheapest any controller can
  move that water later; a dearer price would make the plan drain the tank early, a price of
  zero would let it end every plan full.

Uncertainty (``uncertainty``), for an observation with several forecast rows (q25, q50, q75):

* ``"median"`` — certainty-equivalent: plan on the middle row.
* ``"upper"`` — plan on the last (highest) row: a quantile-based guard of the alarm level, as
  a chance constraint at that quantile would be.
* ``"scenarios"`` — one plan per row with a shared first move: the first move minimises the
  mean over the rows of stage cost plus that row's cost-to-go (a two-stage stochastic
  programme in which later moves may adapt to the scenario).

``docs/mpc.md`` compares them on the evaluation's test days. The DP needs no warm start: its
cost is fixed by the grid (levels × actions × horizon), and the outflow/power tables per
pattern of pumps online are computed once and reused at every step.
"""

from __future__ import annotations

import time
from typing import Literal

import numpy as np
import numpy.typing as npt

from wetwell.config import Station
from wetwell.control.base import Observation, PumpCommand
from wetwell.control.optimum import PerfectInformationOptimum, StepModel, assign_online

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]
Uncertainty = Literal["median", "upper", "scenarios"]
UNCERTAINTIES: tuple[Uncertainty, ...] = ("median", "upper", "scenarios")


class ModelPredictiveController:
    """Receding-horizon DP over the level on a step model, driven by the observed forecast.

    Parameters
    ----------
    model
        The model it plans on (emulator or physics), batched over (level, action).
    horizon_steps
        Plan length [control steps]; ``None`` uses the forecast's horizon (at least 1).
    uncertainty
        How several forecast rows are used (module docstring).
    terminal_kwh_per_m3
        Price [kWh/m³] of the water above ``levels.bottom_m`` at the plan's end; ``None`` is the
        model's least energy per m³ at the top of the band; ``0`` switches it off.
    level_step_m, power_levels, alarm_margin_m
        The DP's grids and planning margin, as for the optimum.
    """

    def __init__(
        self,
        model: StepModel,
        horizon_steps: int | None = None,
        uncertainty: Uncertainty = "scenarios",
        terminal_kwh_per_m3: float | None = None,
        level_step_m: float = 0.02,
        power_levels: npt.ArrayLike = tuple(np.round(np.arange(0.30, 1.0001, 0.05), 2)),
        alarm_margin_m: float | None = None,
    ) -> None:
        if uncertainty not in UNCERTAINTIES:
            raise ValueError(f"uncertainty must be one of {UNCERTAINTIES}, got {uncertainty!r}")
        if horizon_steps is not None and horizon_steps < 1:
            raise ValueError(f"horizon_steps must be at least 1, got {horizon_steps}")
        self.model = model
        self.station = model.station
        self.horizon_steps = horizon_steps
        self.uncertainty: Uncertainty = uncertainty
        self.dp = PerfectInformationOptimum(
            model, level_step_m=level_step_m, power_levels=power_levels, alarm_margin_m=alarm_margin_m
        )
        if terminal_kwh_per_m3 is None:
            terminal_kwh_per_m3 = self.least_specific_energy_kwh_m3()
        if terminal_kwh_per_m3 < 0 or not np.isfinite(terminal_kwh_per_m3):
            raise ValueError(f"terminal_kwh_per_m3 must be finite and ≥ 0, got {terminal_kwh_per_m3}")
        self.terminal_kwh_per_m3 = float(terminal_kwh_per_m3)
        self.solve_s: list[float] = []

    def least_specific_energy_kwh_m3(self, online: BoolArray | None = None) -> float:
        """Least energy per m³ pumped [kWh/m³] over the actions at the top of the band."""
        st = self.station
        top = st.levels.alarm_m - self.dp.alarm_margin_m
        avail = np.ones(st.n_pumps, dtype=bool) if online is None else np.asarray(online, dtype=bool)
        frac, feasible = assign_online(self.dp.spec, st.is_vfd, avail)
        q, p = self.model.outflow_power(np.array([top]), frac, avail)
        moving = (q[0] > 1e-6) & feasible
        if not moving.any():
            raise ValueError(f"{st.name}: no pump combination moves water at {top:.2f} m")
        return float(np.min(p[0, moving] / q[0, moving]))

    def terminal_value_kwh(self) -> FloatArray:
        """(L,) value [kWh] of ending the plan at each grid level."""
        vol = self._volume_m3(self.dp.levels_m)
        return self.terminal_kwh_per_m3 * (vol - vol[0])

    def _volume_m3(self, level_m: FloatArray) -> FloatArray:
        """Stored volume [m³] at ``level_m`` from the station file's tank (area or table)."""
        tank = self.station.tank
        if tank.plan_area_m2 is not None:
            return tank.plan_area_m2 * np.asarray(level_m, dtype=float)
        assert tank.level_m is not None and tank.volume_m3 is not None
        return np.interp(level_m, tank.level_m, tank.volume_m3)

    def reset(self, station: Station) -> None:
        self.solve_s = []

    def intake_scenarios(self, obs: Observation) -> FloatArray:
        """(S, N) intake [m³/h] of each planned scenario: now, then the forecast leads."""
        fc = obs.forecast_m3h
        if fc is None:
            rows = np.full((1, 1), obs.inflow_m3h)
        else:
            rows = np.atleast_2d(np.asarray(fc, dtype=float))
        n = self.horizon_steps if self.horizon_steps is not None else rows.shape[1] + 1
        if rows.shape[0] > 1 and self.uncertainty != "scenarios":
            rows = rows[[rows.shape[0] // 2 if self.uncertainty == "median" else -1]]
        ahead = n - 1
        if rows.shape[1] >= ahead:
            leads = rows[:, :ahead]
        else:  # past the last lead: hold it
            leads = np.concatenate([rows, np.repeat(rows[:, -1:], ahead - rows.shape[1], axis=1)], axis=1)
        now = np.full((rows.shape[0], 1), obs.inflow_m3h)
        return np.concatenate([now, leads], axis=1)

    def act(self, obs: Observation) -> PumpCommand:
        t0 = time.perf_counter()
        scenarios = self.intake_scenarios(obs)
        online = np.asarray(obs.online, dtype=bool)
        n = scenarios.shape[1]
        terminal = self.terminal_value_kwh()
        avail = np.broadcast_to(online, (max(n - 1, 1), online.size))
        total: FloatArray | None = None
        frac: FloatArray | None = None
        for row in scenarios:
            # cost-to-go after the first step, then the first step's cost from the observed level
            value_next = self.dp.backward(row[1:], avail[: n - 1], terminal)[0] if n > 1 else terminal
            frac, cost = self.dp.action_costs(value_next, obs.level_m, float(row[0]), online)
            total = cost if total is None else total + cost
        assert total is not None and frac is not None
        choice = frac[int(np.argmin(total))]
        self.solve_s.append(time.perf_counter() - t0)
        return PumpCommand(power_frac=choice.copy())
