"""The perfect-information optimum: the least energy that keeps the level in the band.

Given the actual intake of an episode, dynamic programming over the tank level finds the
pump schedule that first minimises alarm records (level above ``levels.alarm_m`` or below
``levels.band_low_m``) and then energy — the physical limit every controller is measured
against. It is solved on a *model* of the station (the learned emulator or the virtual
station's physics, both through :class:`StepModel`), so a controller and the optimum are
compared on the same model.

Method
------
* Levels on a uniform grid of ``level_step_m`` from ``levels.bottom_m`` to
  ``levels.overflow_m``; the value function between grid points is linearly interpolated.
* Actions: ``k`` variable-speed pumps sharing one power set-point ``p`` (``k`` = 0 … the
  VFD pumps online, ``p`` on a grid of ``power_levels``), with the fixed-speed pump on or
  off. On a station of several pump types (sizes, ``station.pump_types``) the action is the
  number of pumps of each type, so the optimum chooses which sizes run; the VFD pumps share
  one power fraction. Equal sharing is optimal for identical pumps with convex power curves;
  across sizes it is a restriction.
* ``outflow_max_m3h`` (what the downstream plant accepts): a step above it costs as an alarm
  record does.
* ``price_per_kwh`` (optional, per step): the stage cost is energy × price / the episode's
  highest price, so the value stays in kWh at the dearest price and alarms still come first
  (the ``cost`` objective); without it, energy (the paper's).
* Stage cost: energy [kWh] plus ``alarm_cost_kwh`` for an end-of-step level outside the
  band; ``alarm_cost_kwh`` exceeds any episode's energy, so alarms are minimised first.
  An episode that starts above the alarm level keeps its unavoidable alarm records.
* The result is a policy (value tables per step), applied in closed loop by
  :class:`OptimumController` through the same controller protocol as every other
  controller: at each step it picks the action that minimises stage cost plus the
  interpolated value of the next level, from the level it actually observes.

Discretisation error: estimated by solving again with every other power level and
comparing the cost-to-go at the initial level (``OptimumPlan.discretisation_kwh``); tests
check the plan against brute-force enumeration on short episodes.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from typing import Protocol

import numpy as np
import numpy.typing as npt

from wetwell.alarm import above_alarm, dry_running
from wetwell.config import Station
from wetwell.control.base import Observation, PumpCommand

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]


class StepModel(Protocol):
    """A station model evaluated on many (level, action) pairs at once."""

    station: Station

    def outflow_power(
        self, level_m: FloatArray, power_frac: FloatArray, online: BoolArray
    ) -> tuple[FloatArray, FloatArray]:
        """Outflow [m³/h] and total electrical power [kW] for every level × action.

        ``level_m`` (L,), ``power_frac`` (A, n_pumps) → two arrays of shape (L, A).
        """
        ...

    def next_level(self, level_m: FloatArray, inflow_m3h: float, outflow_m3h: FloatArray) -> FloatArray:
        """End-of-step level [m], (L, A), for levels (L, 1) or (L, A) and outflows (L, A)."""
        ...


def _typed(station: Station) -> bool:
    """True when the station needs per-type counts: VFD pumps of several types, or several fixed-speed pumps."""
    types, vfd = station.pump_types, station.is_vfd
    return len(set(types[vfd].tolist())) > 1 or int((~vfd).sum()) > 1


def action_set(station: Station, power_levels: npt.ArrayLike) -> tuple[FloatArray, npt.NDArray[np.int64]]:
    """Candidate actions (A, m) and, per action, the VFD pumps it needs.

    A station with one VFD type and at most one fixed-speed pump (the paper's): rows
    ``(k, p, fixed)`` — ``k`` VFD pumps at set-point ``p``, the fixed-speed pump on or off.
    A station of several pump types (sizes): rows ``(k, p, n_fixed, k_0, …, k_{T-1})`` — how
    many pumps of each type (``station.pump_types``) run, the VFD pumps at the shared set-point
    ``p``; so the optimum chooses the combination of sizes, not the first ``k`` pumps. The
    concrete pumps of each type are chosen per step by :func:`assign_online`.
    """
    levels = np.asarray(power_levels, dtype=float)
    vfd = station.is_vfd
    if not _typed(station):
        n_vfd = int(vfd.sum())
        has_fixed = bool((~vfd).any())
        rows: list[tuple[int, float, bool]] = [(0, 0.0, False)]
        for fixed in (False, True) if has_fixed else (False,):
            for k in range(0, n_vfd + 1):
                if k == 0:
                    if fixed:
                        rows.append((0, 0.0, True))
                    continue
                rows.extend((k, float(p), fixed) for p in levels)
        k_arr = np.array([r[0] for r in rows])
        p_arr = np.array([r[1] for r in rows])
        f_arr = np.array([r[2] for r in rows])
        return np.column_stack([k_arr, p_arr, f_arr]).astype(float), k_arr
    types = station.pump_types
    n_types = int(types.max()) + 1
    type_vfd = [bool(vfd[types == t][0]) for t in range(n_types)]
    counts = [range(int((types == t).sum()) + 1) for t in range(n_types)]
    out: list[list[float]] = []
    for combo in itertools.product(*counts):
        k_vfd = sum(c for c, v in zip(combo, type_vfd, strict=True) if v)
        n_fix = sum(c for c, v in zip(combo, type_vfd, strict=True) if not v)
        for p in levels if k_vfd else (0.0,):
            out.append([k_vfd, float(p), n_fix, *combo])
    spec = np.array(out, dtype=float)
    return spec, spec[:, 0].astype(np.int64)


def assign_online(
    spec: FloatArray, is_vfd: BoolArray, online: BoolArray, types: npt.ArrayLike | None = None
) -> tuple[FloatArray, BoolArray]:
    """Concrete set-points (A, n_pumps) for action specs given the pumps online, and which actions
    are feasible (enough pumps of each kind online).

    Rows ``(k, p, fixed)``: the first ``k`` VFD pumps online at ``p``, the first fixed-speed
    pump online if ``fixed``. Rows with per-type counts (:func:`action_set` of a station of
    several types) need ``types`` (``station.pump_types``): the first ``k_t`` online pumps of
    each type; without ``types`` they are read as ``(k, p, n_fixed)`` only.
    """
    n_actions, n_pumps = spec.shape[0], is_vfd.size
    out = np.zeros((n_actions, n_pumps))
    if spec.shape[1] > 3 and types is not None:
        t_of = np.asarray(types, dtype=int)
        feasible = np.ones(n_actions, dtype=bool)
        for t in range(spec.shape[1] - 3):
            members = np.flatnonzero((t_of == t) & online)
            k = spec[:, 3 + t].astype(int)
            feasible &= k <= members.size
            for j, idx in enumerate(members):
                out[:, idx] = np.where(k > j, spec[:, 1] if is_vfd[idx] else 1.0, 0.0)
        return out, feasible
    vfd_online = np.flatnonzero(is_vfd & online)
    fixed_online = np.flatnonzero(~is_vfd & online)
    k = spec[:, 0].astype(int)
    feasible = k <= vfd_online.size
    for j, idx in enumerate(vfd_online):
        out[:, idx] = np.where(k > j, spec[:, 1], 0.0)
    uses_fixed = spec[:, 2] > 0
    if fixed_online.size:
        out[:, fixed_online[0]] = np.where(uses_fixed, 1.0, 0.0)
    else:
        feasible &= ~uses_fixed
    return out, feasible


@dataclass(frozen=True)
class OptimumPlan:
    """Value tables of one episode: ``value_kwh[t, i]`` = optimal cost-to-go from grid level i at step t."""

    levels_m: FloatArray
    value_kwh: FloatArray  # (N + 1, L)
    step_s: float
    alarm_cost_kwh: float
    discretisation_kwh: float


class PerfectInformationOptimum:
    """Dynamic programming over the level for one episode's actual intake."""

    def __init__(
        self,
        model: StepModel,
        level_step_m: float = 0.02,
        power_levels: npt.ArrayLike = tuple(np.round(np.arange(0.30, 1.0001, 0.05), 2)),
        alarm_cost_kwh: float | None = None,
        alarm_margin_m: float | None = None,
    ) -> None:
        st = model.station
        self.model = model
        self.station = st
        lv = st.levels
        self.level_step_m = level_step_m
        self.power_levels = tuple(float(p) for p in np.asarray(power_levels, dtype=float))
        # Plan one grid step inside the band, so the closed loop (continuous levels, a plant
        # a hair different from the model) does not graze the alarm level the plan rides on.
        self.alarm_margin_m = level_step_m if alarm_margin_m is None else alarm_margin_m
        n = int(round((lv.overflow_m - lv.bottom_m) / level_step_m)) + 1
        self.levels_m = np.linspace(lv.bottom_m, lv.overflow_m, n)
        self.spec, _ = action_set(st, power_levels)
        # An alarm record costs more than a year of running every pump flat out, so alarms come
        # first and a cost-to-go splits exactly into (alarm records, energy).
        self.alarm_cost_kwh = alarm_cost_kwh if alarm_cost_kwh is not None else 8760.0 * st.installed_power_kw
        self._tables: dict[bytes, tuple[FloatArray, FloatArray, FloatArray, BoolArray]] = {}

    def _table(self, online: BoolArray) -> tuple[FloatArray, FloatArray, FloatArray, BoolArray]:
        """(set-points, outflow, energy, feasible) of every level × action for a pattern of online pumps."""
        key = np.asarray(online, dtype=bool).tobytes()
        if key not in self._tables:
            frac, feasible = assign_online(
                self.spec, self.station.is_vfd, np.asarray(online, dtype=bool), self.station.pump_types
            )
            q, p = self.model.outflow_power(self.levels_m, frac, np.asarray(online, dtype=bool))
            energy = p * self.station.step_s / 3600.0
            self._tables[key] = (frac, q, energy, feasible)
        return self._tables[key]

    def _over_max(self, q: FloatArray) -> FloatArray:
        """1 where the outflow [m³/h] exceeds what the downstream plant accepts (``outflow_max_m3h``)."""
        q_max = self.station.outflow_max_m3h
        if q_max is None:
            return np.zeros_like(q)
        return (q > q_max).astype(float)

    @staticmethod
    def price_weights(price_per_kwh: npt.ArrayLike | None, n: int) -> FloatArray:
        """(n,) weight of each step's energy: price / the highest price (1 without prices)."""
        if price_per_kwh is None:
            return np.ones(n)
        p = np.asarray(price_per_kwh, dtype=float)
        if p.shape != (n,) or not np.isfinite(p).all() or (p < 0).any():
            raise ValueError(f"price_per_kwh must be {n} finite prices ≥ 0, got shape {p.shape}")
        top = float(p.max())
        return p / top if top > 0 else np.zeros(n)

    def episode_inputs(
        self, inflow_m3h: npt.ArrayLike, online: npt.ArrayLike, price_per_kwh: npt.ArrayLike | None
    ) -> tuple[FloatArray, BoolArray, FloatArray]:
        """An episode's intake [m³/h] (N,), online pumps (N, n_pumps) and energy weights (N,)
        (:meth:`price_weights`), as the recursions read them."""
        q_in = np.asarray(inflow_m3h, dtype=float)
        return q_in, np.asarray(online, dtype=bool), self.price_weights(price_per_kwh, q_in.size)

    def interp_value(self, level_m: FloatArray, value_kwh: FloatArray) -> FloatArray:
        """``np.interp(level_m, self.levels_m, value_kwh)`` on the uniform grid, by index arithmetic
        (no search: the DP's inner loop spends most of its time here)."""
        lv = self.levels_m
        x = np.clip((level_m - lv[0]) * (1.0 / (lv[1] - lv[0])), 0.0, lv.size - 1.0)
        i = np.minimum(x.astype(np.intp), lv.size - 2)
        w = x - i
        lo = value_kwh[i]
        return lo + w * (value_kwh[i + 1] - lo)

    def interp_rows(self, level_m: FloatArray, value_rows: FloatArray) -> FloatArray:
        """Each column's level interpolated on its own value row: ``level_m`` (L, A), ``value_rows``
        (A, n_levels) → (L, A) — in the constrained DP the next state differs by action."""
        lv = self.levels_m
        x = np.clip((level_m - lv[0]) * (1.0 / (lv[1] - lv[0])), 0.0, lv.size - 1.0)
        i = np.minimum(x.astype(np.intp), lv.size - 2)
        w = x - i
        a = np.arange(level_m.shape[-1])[None, :]
        lo = value_rows[a, i]
        return lo + w * (value_rows[a, i + 1] - lo)

    def stage_cost(
        self, energy_kwh: FloatArray, outflow_m3h: FloatArray, next_level_m: FloatArray, price_weight: float
    ) -> FloatArray:
        """The cost of one step [kWh at the dearest price], elementwise over any shape ((L, A) in the
        recursions, (A,) when acting): the weighted energy plus ``alarm_cost_kwh`` for an end-of-step
        level outside the band and for an outflow above ``outflow_max_m3h``.

        The one definition the unconstrained DP, the constrained DP and acting on either share.
        """
        penalties = self._out_of_band(next_level_m) + self._over_max(outflow_m3h)
        return price_weight * energy_kwh + self.alarm_cost_kwh * penalties

    def _out_of_band(self, level: FloatArray) -> FloatArray:
        # wetwell.alarm's alarm (with the discretisation margin) and dry running.
        lv = self.station.levels
        return (above_alarm(level, lv, self.alarm_margin_m) | dry_running(level, lv)).astype(float)

    def backward(
        self,
        inflow_m3h: npt.ArrayLike,
        online: npt.ArrayLike,
        terminal_kwh: npt.ArrayLike | None = None,
        price_per_kwh: npt.ArrayLike | None = None,
    ) -> FloatArray:
        """Cost-to-go tables (N + 1, L) [kWh] for an intake series (N,) and online pumps (N, n_pumps).

        ``terminal_kwh`` (L,) is the value of ending at each grid level (0 when not given): the
        receding-horizon controller (:mod:`wetwell.control.mpc`) prices the water left in the tank
        there. ``price_per_kwh`` (N,): the cost objective (module docstring).
        """
        q_in, avail, weight = self.episode_inputs(inflow_m3h, online, price_per_kwh)
        n = q_in.size
        value = np.zeros((n + 1, self.levels_m.size))
        if terminal_kwh is not None:
            value[n] = np.asarray(terminal_kwh, dtype=float)
        lv = self.levels_m
        for t in range(n - 1, -1, -1):
            _, q, energy, feasible = self._table(avail[t])
            nxt = self.model.next_level(lv[:, None], float(q_in[t]), q)  # broadcasts to (L, A)
            cost = self.stage_cost(energy, q, nxt, float(weight[t])) + self.interp_value(nxt, value[t + 1])
            cost[:, ~feasible] = np.inf
            value[t] = cost.min(axis=1)
        return value

    def solve(
        self,
        inflow_m3h: npt.ArrayLike,
        online: npt.ArrayLike,
        initial_level_m: float | None = None,
        price_per_kwh: npt.ArrayLike | None = None,
    ) -> OptimumPlan:
        """Backward recursion over the episode; ``online`` is (N, n_pumps).

        The discretisation error is estimated Richardson-style: the same problem with every
        other power level, compared at ``initial_level_m`` (the set-point if not given). A
        convergence study (docs/evaluation.md) shows the action grid dominates the error at a
        2 cm level step: halving the level step moves the optimum by < 0.1 %.
        """
        q_in = np.asarray(inflow_m3h, dtype=float)
        avail = np.asarray(online, dtype=bool)
        value = self.backward(q_in, avail, price_per_kwh=price_per_kwh)
        coarse = PerfectInformationOptimum(
            self.model, self.level_step_m, self.power_levels[::2], self.alarm_cost_kwh, self.alarm_margin_m
        )
        v_coarse = coarse.backward(q_in, avail, price_per_kwh=price_per_kwh)
        l0 = self.station.levels.setpoint_m if initial_level_m is None else initial_level_m
        _, e_fine = self.split_cost(float(np.interp(l0, self.levels_m, value[0])))
        _, e_coarse = self.split_cost(float(np.interp(l0, coarse.levels_m, v_coarse[0])))
        return OptimumPlan(
            levels_m=self.levels_m,
            value_kwh=value,
            step_s=self.station.step_s,
            alarm_cost_kwh=self.alarm_cost_kwh,
            discretisation_kwh=abs(e_coarse - e_fine),
        )

    def split_cost(self, value_kwh: float) -> tuple[int, float]:
        """A cost-to-go as (alarm records, energy [kWh]); the alarm cost exceeds any episode's energy."""
        n = int(np.floor(value_kwh / self.alarm_cost_kwh))
        return n, value_kwh - n * self.alarm_cost_kwh

    def best_action(
        self,
        plan: OptimumPlan,
        t: int,
        level_m: float,
        inflow_m3h: float,
        online: BoolArray,
        price_weight: float = 1.0,
    ) -> FloatArray:
        """The set-points minimising stage cost + value of the next level, from ``level_m``
        (:meth:`action_costs`)."""
        frac, cost = self.action_costs(plan.value_kwh[t + 1], level_m, inflow_m3h, online, price_weight)
        return frac[int(np.argmin(cost))]

    def action_outcomes(
        self, level_m: float, inflow_m3h: float, online: BoolArray
    ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, BoolArray]:
        """Every action from ``level_m``: set-points (A, n_pumps), outflow [m³/h], energy [kWh],
        end-of-step level [m] (A,) and whether it is feasible (A,).

        Outflow and energy at ``level_m`` are interpolated between the two grid rows of the
        table around it, so acting costs no model evaluation.
        """
        frac, q_tab, e_tab, feasible = self._table(online)
        lv = self.levels_m
        i = int(np.clip(np.searchsorted(lv, level_m) - 1, 0, lv.size - 2))
        w = float(np.clip((level_m - lv[i]) / (lv[i + 1] - lv[i]), 0.0, 1.0))
        q = (1 - w) * q_tab[i] + w * q_tab[i + 1]
        energy = (1 - w) * e_tab[i] + w * e_tab[i + 1]
        nxt = self.model.next_level(np.full((1, q.size), level_m), inflow_m3h, q[None, :])[0]
        return frac, q, energy, nxt, feasible

    def action_costs(
        self,
        value_next_kwh: FloatArray,
        level_m: float,
        inflow_m3h: float,
        online: BoolArray,
        price_weight: float = 1.0,
    ) -> tuple[FloatArray, FloatArray]:
        """Every action's set-points (A, n_pumps) and its stage cost + value of the next level (A,).

        ``value_next_kwh`` (L,) is the cost-to-go on the level grid after this step (or (A, L),
        one row per action); infeasible actions cost ``inf``; ``price_weight`` weighs the energy
        (:meth:`price_weights`).
        """
        frac, q, energy, nxt, feasible = self.action_outcomes(level_m, inflow_m3h, online)
        v = np.asarray(value_next_kwh)
        after = self.interp_value(nxt, v) if v.ndim == 1 else self.interp_rows(nxt[None, :], v)[0]
        cost = self.stage_cost(energy, q, nxt, price_weight) + after
        cost[~feasible] = np.inf
        return frac, cost


class OptimumController:
    """The optimum as a controller: one-step lookahead on the DP value tables, closed loop.

    It is given the episode's actual intake and pump availability up front (perfect
    information), and the step prices when it minimises cost, and solves at :meth:`reset`; :meth:`act` then works from the observed level,
    so the same plan can be run on the model it was solved on or on another plant.
    """

    def __init__(
        self,
        optimum: PerfectInformationOptimum,
        inflow_m3h: npt.ArrayLike,
        online: npt.ArrayLike,
        initial_level_m: float | None = None,
        price_per_kwh: npt.ArrayLike | None = None,
    ) -> None:
        self.optimum = optimum
        self.initial_level_m = initial_level_m
        self.inflow_m3h = np.asarray(inflow_m3h, dtype=float)
        self.online = np.asarray(online, dtype=bool)
        self.price_per_kwh = None if price_per_kwh is None else np.asarray(price_per_kwh, dtype=float)
        self._weight = optimum.price_weights(self.price_per_kwh, self.inflow_m3h.size)
        self.plan: OptimumPlan | None = None

    def reset(self, station: Station) -> None:
        if self.plan is None:
            self.plan = self.optimum.solve(
                self.inflow_m3h, self.online, self.initial_level_m, self.price_per_kwh
            )

    def act(self, obs: Observation) -> PumpCommand:
        assert self.plan is not None, "reset() solves the plan first"
        t = min(obs.step, self.inflow_m3h.size - 1)
        frac = self.optimum.best_action(
            self.plan,
            t,
            obs.level_m,
            float(self.inflow_m3h[t]),
            np.asarray(obs.online, dtype=bool),
            float(self._weight[t]),
        )
        return PumpCommand(power_frac=frac)
