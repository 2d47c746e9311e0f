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

**Under the supervisor** (how it is deployed) the plan's ceiling is the supervisor's high-level
guard, not the alarm level: the guard hands the pumps to the rules at ``guard_m`` (0.2 m below
the alarm by default) and keeps them there until the level has fallen ``guard_release_m``,
so a plan that rides the top of the band just under the alarm — where the head is highest and
the energy per m³ lowest — would be taken over again and again. :func:`supervised_margin_m`
gives the planning margin that puts the ceiling one grid step below the guard.

**Motor limits.** On a station whose pumps have limits (starts per hour and day, minimum run
and rest; :func:`~wetwell.control.constrained.hold_steps` > 1) the plan is the constrained
optimum's DP (:class:`~wetwell.control.constrained.ConstrainedOptimum`): the combination of
running pumps and how long it has been held are in the state, so no plan changes a combination
before it has been held ``hold_steps`` steps. The controller tracks that state itself: the
combination is read from the pumps the observation shows drawing power (``obs.power_kw``), the
time held from its own history of observations (free at the start of an episode, and again
when the pumps online change: a pump going offline frees the combination), and the move is the
cheapest allowed one (:meth:`~wetwell.control.constrained.ConstrainedOptimum.step_costs`).
Without limits the planner is the unconstrained DP, move for move as before.

**Tariff.** Where the observation carries prices (``obs.price_per_kwh``: now and the next steps
as known), each step's energy is weighted by its price, as the optimum's ``cost`` objective
does (:meth:`~wetwell.control.optimum.PerfectInformationOptimum.price_weights`); past the last
price given the last is held, and the water left at the plan's end is priced at the plan's
last step's price. Without prices the objective is energy. The observation is the one way
prices reach it: the service fills them as published, and a replay of records passes them to
the closed loop (``price_fn`` of :func:`wetwell.station.simulate.run_closed_loop`; the
evaluation's :func:`wetwell.evaluate.scenarios.episode_prices`).

**Clean-out.** On a station with ``cleanout:`` MPC runs the clean-out itself (``does_cleanout``
True, so the supervisor leaves it in charge) on the constrained DP (with a hold of one step where
the station has no motor limits): it keeps the rules' own reckoning of when one is due and done
(:class:`~wetwell.control.cleanout.CleanoutClock`, from the levels and times it observes). Once
one is due it chooses when to begin the pump-down (:meth:`ModelPredictiveController.begin_pumpdown`):
it waits while a later start, whose plan span of prices the observation shows, is cheaper and
comes no later than the *latest start* — the window's close (``CleanoutClock.steps_left``, the
schedule's own window) less the longer of the plan's span and the pump-down with every pump
online at full against the forecast's upper quantile (:meth:`pumpdown_steps`), less
``hold_steps`` (the longest the motor limits can hold a change back). Seeing no cheaper start
(a flat price in the window, or prices only as far as the plan) it begins when the clean-out
falls due, as before. From the start it plans on the constrained optimum's clean-out DP
(:meth:`~wetwell.control.constrained.ConstrainedOptimum.backward_cleanout`) over the current step
and the horizon, with one block that must reach ``cleanout.level_m`` by a deadline: the end of
the horizon seen when it began, or the window's close if sooner (a fixed time, so the receding
horizon cannot put the pump-down off step after step), and, missed, the end of the horizon
then. A block closed without it costs as an alarm record. The plan counts the level as reached
one grid step inside the tolerance (the closed loop, a hair off the plan, still reaches it).
With ``cleanout=False`` (or ``constrained=False``) MPC does not plan clean-outs and the
supervisor runs them.

``docs/mpc.md`` compares them on the evaluation's test days. The DP needs no warm start: its
cost is fixed by the grid (levels × actions × horizon, × combinations × hold steps under motor
limits), and the outflow/power tables per pattern of pumps online are computed once and reused
at every step.
"""

from __future__ import annotations

import time
from typing import Literal

import numpy as np
import numpy.typing as npt

from wetwell.alarm import cleaned
from wetwell.config import Station
from wetwell.control.base import Observation, PumpCommand
from wetwell.control.cleanout import CleanoutClock, CleanoutSchedule, window_steps
from wetwell.control.constrained import CleanoutPlan, ConstrainedOptimum, hold_steps
from wetwell.control.optimum import PerfectInformationOptimum, StepModel, assign_online
from wetwell.control.safety import SafetyLimits

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]
Uncertainty = Literal["median", "upper", "scenarios"]
UNCERTAINTIES: tuple[Uncertainty, ...] = ("median", "upper", "scenarios")


def supervised_margin_m(station: Station, limits: SafetyLimits, level_step_m: float = 0.05) -> float:
    """The planning margin [m] below the alarm level that keeps plans one grid step under the
    supervisor's high-level guard (``limits.guard_m``)."""
    return float(station.levels.alarm_m - limits.guard_m(station) + level_step_m)


def price_steps_wanted(station: Station, horizon_steps: int) -> int:
    """Prices ahead [steps] an observation should carry for MPC on ``station``: its plan's
    ``horizon_steps`` and, where it plans a clean-out in a window, the window's steps
    (:func:`~wetwell.control.cleanout.window_steps`), so that from the window's opening it sees
    every start it may choose (:meth:`ModelPredictiveController.begin_pumpdown`). With fewer it
    sees only the starts whose prices it is shown (with the plan's alone, none but now)."""
    return int(horizon_steps) + window_steps(station)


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
        The DP's grids and planning margin, as for the optimum; coarser than the optimum's by
        default (5 cm, power in steps of 0.1): on a day of the default station with perfect
        forecasts that costs 0.8 % energy against the optimum's grid and plans 3.2× faster
        (docs/mpc.md).
    replan_every_steps
        Plan again after this many steps (or at once when the pumps online change); in between
        the last plan's cost-to-go tables choose the move from the observed level.
    start_cost_kwh
        Price [kWh] of starting a stopped pump, charged on the move being taken (0: none); not
        weighted by the tariff (it stands for motor wear, not energy).
    hold
        Steps a combination of running pumps must be held before it changes; ``None`` reads the
        motor limits of ``limits_station`` (:func:`~wetwell.control.constrained.hold_steps`).
    limits_station
        The station whose motor limits apply (``None``: the model's); the evaluation and the
        service pass the station file's, which an emulator's own copy may lack.
    constrained
        Plan with the constrained DP; ``None``: when ``hold`` > 1 or MPC plans a clean-out
        (``True`` with a hold of 1 is the unconstrained plan by another route).
    cleanout
        Plan the station's clean-out (module docstring); ``False`` leaves it to the supervisor.
    """

    def __init__(
        self,
        model: StepModel,
        horizon_steps: int | None = None,
        uncertainty: Uncertainty = "scenarios",
        terminal_kwh_per_m3: float | None = None,
        level_step_m: float = 0.05,
        power_levels: npt.ArrayLike = tuple(np.round(np.arange(0.30, 1.0001, 0.10), 2)),
        alarm_margin_m: float | None = None,
        replan_every_steps: int = 1,
        start_cost_kwh: float = 0.0,
        hold: int | None = None,
        limits_station: Station | None = None,
        constrained: bool | None = None,
        cleanout: bool = True,
    ) -> None:
        if uncertainty not in UNCERTAINTIES:
            raise ValueError(f"uncertainty must be one of {UNCERTAINTIES}, got {uncertainty!r}")
        if horizon_steps is not None and horizon_steps < 1:
            raise ValueError(f"horizon_steps must be at least 1, got {horizon_steps}")
        if replan_every_steps < 1:
            raise ValueError(f"replan_every_steps must be at least 1, got {replan_every_steps}")
        self.replan_every_steps = int(replan_every_steps)
        if start_cost_kwh < 0 or not np.isfinite(start_cost_kwh):
            raise ValueError(f"start_cost_kwh must be finite and ≥ 0, got {start_cost_kwh}")
        self.start_cost_kwh = float(start_cost_kwh)
        self.model = model
        self.station = model.station
        self.horizon_steps = horizon_steps
        self.uncertainty: Uncertainty = uncertainty
        self.hold = hold_steps(limits_station or self.station) if hold is None else int(hold)
        if self.hold < 1:
            raise ValueError(f"hold must be at least 1 step, got {self.hold}")
        st_file = limits_station or self.station
        plans_cleanout = cleanout and st_file.cleanout is not None
        # a clean-out is planned on the constrained DP (its clean-out state); without limits a
        # hold of one step, the unconstrained plan by another route
        self.constrained = self.hold > 1 or plans_cleanout if constrained is None else bool(constrained)
        grids = {"level_step_m": level_step_m, "power_levels": power_levels, "alarm_margin_m": alarm_margin_m}
        self.dp: PerfectInformationOptimum = (
            ConstrainedOptimum(model, hold=self.hold, **grids)
            if self.constrained
            else PerfectInformationOptimum(model, **grids)  # type: ignore[arg-type]
        )
        if terminal_kwh_per_m3 is None:
            terminal_kwh_per_m3 = self.least_specific_energy_kwh_m3()
        if terminal_kwh_per_m3 < 0 or not np.isfinite(terminal_kwh_per_m3):
            raise ValueError(f"terminal_kwh_per_m3 must be finite and ≥ 0, got {terminal_kwh_per_m3}")
        self.terminal_kwh_per_m3 = float(terminal_kwh_per_m3)
        self._terminal = self.terminal_value_kwh()
        self.solve_s: list[float] = []  # wall time of each plan [s]
        self.solve_cpu_s: list[float] = []  # CPU time of each plan [s]
        # per scenario: cost-to-go after each planned move, (n, L), or (n, C, D, L) when constrained
        self._plan: list[FloatArray] = []
        self._plan_age = 0
        self._plan_online: BoolArray | None = None
        self._plan_weight = np.ones(1)  # price weight of each planned step (step 0: now)
        # pump state under motor limits: the combination last seen running, steps seen in it
        self._seen_combo = -1
        self._seen_steps = 0
        self._seen_online: BoolArray | None = None
        # the clean-out: the station file's (not an emulator's copy), planned by the constrained DP only
        self._cleanout_station = st_file if plans_cleanout and self.constrained else None
        if self._cleanout_station is not None:
            assert isinstance(self.dp, ConstrainedOptimum) and st_file.cleanout is not None
            c = st_file.cleanout
            self.dp.planned_cleanout = c.model_copy(
                update={"tolerance_m": c.tolerance_m - self.dp.level_step_m}
            )
        self._clock: CleanoutClock | None = None
        self._deadline = -1  # the step by which the level must reach the clean-out level
        self._pumping_down = False  # the pump-down of the clean-out due has begun
        self._k = 0  # steps since reset
        self._cleanout_plans: list[CleanoutPlan] = []

    @property
    def does_cleanout(self) -> bool:
        """It plans the station's clean-out itself (module docstring): a supervisor leaves it be."""
        return self._cleanout_station is not None

    def least_specific_energy_kwh_m3(self, online: BoolArray | None = None) -> float:
        """Least energy per m³ pumped [kWh/m³] over the actions at the top of the band."""
        st = self.station
        top = st.levels.alarm_m - self.dp.alarm_margin_m
        avail = np.ones(st.n_pumps, dtype=bool) if online is None else np.asarray(online, dtype=bool)
        frac, feasible = assign_online(self.dp.spec, st.is_vfd, avail, st.pump_types)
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
        self.solve_s, self.solve_cpu_s = [], []
        self._plan = []
        self._seen_combo, self._seen_steps, self._seen_online = -1, 0, None
        self._clock = CleanoutClock(self._cleanout_station) if self._cleanout_station is not None else None
        self._deadline, self._k, self._cleanout_plans = -1, 0, []
        self._pumping_down = False

    def plan_prices(self, obs: Observation, n: int) -> FloatArray | None:
        """(n,) price [currency/kWh] of each planned step (step 0: now) from ``obs.price_per_kwh``,
        the last one held past its end; None without prices."""
        given = obs.price_per_kwh
        if given is None:
            return None
        p = np.asarray(given, dtype=float).reshape(-1)
        if p.size == 0 or not np.isfinite(p).all() or (p < 0).any():
            raise ValueError(f"price_per_kwh must be finite prices ≥ 0, got {p!r}")
        return p[:n] if p.size >= n else np.concatenate([p, np.full(n - p.size, p[-1])])

    @staticmethod
    def step_weights(prices: FloatArray | None, n: int) -> FloatArray:
        """(n,) weight of each planned step's energy: its price over the highest price of steps
        1 … n − 1 — the normalisation the optimum's ``backward`` applies to the plan — so step 0,
        weighted outside the plan, is on the same scale (it may exceed 1)."""
        if prices is None:
            return np.ones(n)
        ahead = PerfectInformationOptimum.price_weights(prices[1:], n - 1) if n > 1 else np.ones(0)
        top = float(prices[1:].max()) if n > 1 else 0.0
        now = prices[0] / top if top > 0 else (1.0 if prices[0] > 0 or n == 1 else 0.0)
        return np.concatenate([[now], ahead])

    def pump_state(self, obs: Observation) -> tuple[int, int]:
        """The constrained DP's state now: (combination running, steps held − 1, capped at hold − 1).

        The combination is that of the pumps drawing power; the time held counts the
        observations in a row that showed it. Nothing is known before the first observation of
        an episode, and a change of the pumps online frees the combination: both start free.
        """
        assert isinstance(self.dp, ConstrainedOptimum)
        combo = self.dp.combination_of(np.asarray(obs.power_kw, dtype=float) > 0.0)
        online = np.asarray(obs.online, dtype=bool)
        if self._seen_online is None or not np.array_equal(online, self._seen_online):
            self._seen_steps = self.hold
        elif combo == self._seen_combo:
            self._seen_steps += 1
        else:
            self._seen_steps = 1
        self._seen_combo, self._seen_online = combo, online.copy()
        return combo, min(self._seen_steps, self.hold) - 1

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
        """Plan (every ``replan_every_steps`` steps, or when the pumps online change), then take
        the move that minimises this step's cost plus the plan's cost-to-go, from the observed level.

        Between plans the stored cost-to-go tables act as a feedback policy, as the optimum's do.
        """
        t0, c0 = time.perf_counter(), time.process_time()
        k, self._k = self._k, self._k + 1
        if self._clock is not None and self._clock.update(obs):
            if self._pumping_down or self.begin_pumpdown(obs):
                self._pumping_down = True
                return self._cleanout_move(obs, k, t0, c0)
        else:
            self._pumping_down = False
        self._deadline = -1
        online = np.asarray(obs.online, dtype=bool)
        stale = (
            not self._plan
            or self._plan_age >= self.replan_every_steps
            or self._plan_age >= self._plan[0].shape[0]
            or self._plan_online is None
            or not np.array_equal(online, self._plan_online)
        )
        if stale:
            scenarios = self.intake_scenarios(obs)
            n = scenarios.shape[1]
            avail = np.broadcast_to(online, (n - 1, online.size))
            prices = self.plan_prices(obs, n)
            self._plan_weight = self.step_weights(prices, n)
            ahead = prices[1:] if prices is not None and n > 1 else None
            # the water left is pumped later, at about the price of the plan's last step
            terminal = self._terminal * (self._plan_weight[-1] if n > 1 else 1.0)
            solve = self.dp.backward_states if isinstance(self.dp, ConstrainedOptimum) else self.dp.backward
            # per scenario, the cost-to-go after each move of the plan (row 0: after the first)
            self._plan = [solve(row[1:], avail, terminal, ahead) for row in scenarios]
            self._plan_age, self._plan_online = 0, online.copy()
            self.solve_s.append(time.perf_counter() - t0)
            self.solve_cpu_s.append(time.process_time() - c0)
        # the move is weighted at the price the plan gave its step (1 without prices)
        weight = float(self._plan_weight[min(self._plan_age, self._plan_weight.size - 1)])
        total: FloatArray | None = None
        frac: FloatArray | None = None
        state = self.pump_state(obs) if isinstance(self.dp, ConstrainedOptimum) else None
        for value in self._plan:
            if isinstance(self.dp, ConstrainedOptimum):
                assert state is not None
                frac, cost, _ = self.dp.step_costs(
                    value[self._plan_age], state, obs.level_m, obs.inflow_m3h, online, weight
                )
            else:
                frac, cost = self.dp.action_costs(
                    value[self._plan_age], obs.level_m, obs.inflow_m3h, online, weight
                )
            total = cost if total is None else total + cost
        assert total is not None and frac is not None
        if self.start_cost_kwh > 0:
            # a start must earn its price: charged on the move being taken (pumps now stopped that
            # it runs), not inside the plan, whose state has no pump on/off
            stopped = np.asarray(obs.power_kw, dtype=float) <= 0.0
            starts = ((frac > 0.0) & stopped[None, :]).sum(axis=1)
            total = total + len(self._plan) * self.start_cost_kwh * starts
        self._plan_age += 1
        return PumpCommand(power_frac=frac[int(np.argmin(total))].copy())

    def _cleanout_move(self, obs: Observation, k: int, t0: float, c0: float) -> PumpCommand:
        """The move while a clean-out is due: a fresh plan on the clean-out DP over this step and
        the horizon, one block ending at the deadline (module docstring)."""
        assert isinstance(self.dp, ConstrainedOptimum)
        online = np.asarray(obs.online, dtype=bool)
        scenarios = self.intake_scenarios(obs)  # (S, n): now, then the leads
        n = scenarios.shape[1]
        if self._deadline < k:  # begun now, or the last deadline passed: the horizon's end, or
            # the window's close if sooner
            assert self._clock is not None
            left = self._clock.steps_left(obs)
            self._deadline = k + (n - 1 if left is None or left < 0 else min(n - 1, left))
        ends = np.zeros(n, dtype=bool)
        ends[min(self._deadline - k, n - 1)] = True
        schedule = CleanoutSchedule(np.ones(n, dtype=bool), ends, every_blocks=1, start_state=1)
        avail = np.broadcast_to(online, (n, online.size))
        prices = self.plan_prices(obs, n)
        weight = self.dp.price_weights(prices, n)
        terminal = self._terminal * weight[-1]
        self._cleanout_plans = [
            self.dp.backward_cleanout(row, avail, schedule, terminal, prices) for row in scenarios
        ]
        self._plan = []  # the plain plan is stale once the clean-out is done
        self.solve_s.append(time.perf_counter() - t0)
        self.solve_cpu_s.append(time.process_time() - c0)
        combo, held = self.pump_state(obs)
        total: FloatArray | None = None
        frac: FloatArray | None = None
        for plan in self._cleanout_plans:
            frac, cost, _ = self.dp.cleanout_step_costs(
                plan, 0, (1, combo, held), obs.level_m, obs.inflow_m3h, online, float(weight[0])
            )
            total = cost if total is None else total + cost
        assert total is not None and frac is not None
        if self.start_cost_kwh > 0:
            stopped = np.asarray(obs.power_kw, dtype=float) <= 0.0
            total = total + len(self._cleanout_plans) * self.start_cost_kwh * (
                (frac > 0.0) & stopped[None, :]
            ).sum(axis=1)
        return PumpCommand(power_frac=frac[int(np.argmin(total))].copy())

    def pumpdown_steps(self, obs: Observation, max_steps: int) -> int | None:
        """Steps [control steps] every online pump at its fullest needs to bring the level from
        ``obs.level_m`` to the clean-out level (as the plan counts it reached), against the
        forecast's highest row (the upper quantile; the last lead held past its end, the observed
        intake without a forecast); None if not within ``max_steps``. On the plan's own model."""
        assert isinstance(self.dp, ConstrainedOptimum) and self.dp.planned_cleanout is not None
        online = np.asarray(obs.online, dtype=bool)
        fc = obs.forecast_m3h
        upper = (
            np.atleast_2d(np.asarray(fc, dtype=float))[-1] if fc is not None else np.full(1, obs.inflow_m3h)
        )
        level = float(obs.level_m)
        for j in range(max_steps):
            q_in = obs.inflow_m3h if j == 0 else float(upper[min(j - 1, upper.size - 1)])
            _, q, _, nxt, feasible = self.dp.action_outcomes(level, q_in, online)
            level = float(nxt[int(np.argmax(np.where(feasible, q, -np.inf)))])
            if cleaned(level, self.dp.planned_cleanout):
                return j + 1
        return None

    def begin_pumpdown(self, obs: Observation) -> bool:
        """While a clean-out is due: begin the pump-down now (True) or wait for a cheaper start (False).

        The pump-down runs on the clean-out DP over the plan's ``n`` steps, so a start at step
        ``s`` from now prices it over the observed prices ``s … s + n − 1``. It waits while a later
        start whose prices are all observed is cheaper (on their mean) and no later than the
        *latest start*: the window's close (:meth:`CleanoutClock.steps_left`) less the longer of
        the plan's span and :meth:`pumpdown_steps` (every pump online at full against the
        forecast's upper quantile), less ``hold`` steps — the longest the motor limits can hold back
        a change of the running pumps (``hold_steps`` of the station file). It begins at once
        without a window or a time, without prices, past the latest start, when the level cannot
        be reached by the window's close, or when no observed later start is cheaper (so under a
        flat price in the window it begins when the clean-out falls due, as the rules do).
        """
        assert self._clock is not None
        left = self._clock.steps_left(obs)
        given = obs.price_per_kwh
        if left is None or left < 0 or given is None:
            return True
        prices = np.asarray(given, dtype=float).reshape(-1)
        n = self.intake_scenarios(obs).shape[1]
        need = self.pumpdown_steps(obs, left + 1)
        if need is None:
            return True
        latest = min(left - max(need, n - 1) - self.hold, prices.size - n)
        if latest < 1:
            return True
        csum = np.concatenate([[0.0], np.cumsum(prices[: latest + n])])
        mean = (csum[n:] - csum[:-n]) / n  # (latest + 1,) mean price of a start at 0 … latest
        return not bool(mean[1:].min() < mean[0] * (1.0 - 1e-9))
