"""The optimum a real station could follow: the perfect-information DP under the motor limits.

:class:`ConstrainedOptimum` extends :class:`~wetwell.control.optimum.PerfectInformationOptimum`
(same level grid, actions, alarm-first stage cost, outflow limit and price weighting) with the
pumps' state in the DP state: ``(combination, d, level)`` where the *combination* is how many
pumps of each type run (the action without its set-point) and ``d`` the steps it has been held,
capped at ``hold_steps``. The set-point may change every step; the combination may change only
once it has been held ``hold_steps`` steps (or when it has become infeasible, a pump having
gone offline).

Why this honours every pump's limits: :func:`~wetwell.control.optimum.assign_online` runs the
first ``k`` online pumps of each type, so a pump starts or stops only when the combination
changes, and those changes are ``hold_steps`` apart. Each run and each rest therefore lasts at
least ``hold_steps × step_s``, and a pump's starts are at least ``2 × hold_steps`` steps apart,
so :func:`hold_steps` takes the largest of

* ``min_run_s / step_s`` and ``min_rest_s / step_s``,
* ``3600 / (2 · max_starts_per_hour · step_s)`` and ``86400 / (2 · max_starts_per_day · step_s)``,

rounded up, over the pumps. It is a sufficient condition, not a necessary one (a pump of
another type could change in between), so the constrained optimum is an upper bound on the
true limit-respecting optimum and a schedule the limits admit; the unconstrained optimum stays
the looser lower bound. A pump going offline can break the guarantee (the first ``k`` shift);
the evaluation runs every controller under the supervisor, which enforces the limits anyway.

Without limits (``hold_steps`` = 1) the recursion is the unconstrained one (tested).

Clean-outs (``cleanout:``): :meth:`ConstrainedOptimum.backward_cleanout` adds the state of a
:class:`~wetwell.control.cleanout.CleanoutSchedule` — reached in the current block, or how many
blocks in a row have passed without — so the plan reaches ``cleanout.level_m`` in every window
(or, without one, in every half of ``every_h``); only the states the schedule can be in at a step
are solved and held (outside a daily window, one). :meth:`ConstrainedOptimum.backward_states`
is the recursion without it (MPC plans on it). The unconstrained optimum keeps neither the
limits nor the clean-out: the looser bound.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import pandas as pd

from wetwell.alarm import cleaned
from wetwell.config import Station
from wetwell.control.base import Observation, PumpCommand
from wetwell.control.cleanout import CleanoutSchedule
from wetwell.control.optimum import PerfectInformationOptimum, StepModel

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]


def hold_steps(station: Station) -> int:
    """Steps a combination of running pumps must be held before it changes (module docstring)."""
    dt = station.step_s
    need = 1
    for p in station.pumps:
        lim = p.limits
        need = max(need, math.ceil(lim.min_run_s / dt - 1e-9), math.ceil(lim.min_rest_s / dt - 1e-9))
        if lim.max_starts_per_hour:
            need = max(need, math.ceil(3600.0 / (2 * lim.max_starts_per_hour * dt) - 1e-9))
        if lim.max_starts_per_day:
            need = max(need, math.ceil(86400.0 / (2 * lim.max_starts_per_day * dt) - 1e-9))
    return need


def combinations(spec: FloatArray) -> tuple[npt.NDArray[np.int64], int]:
    """Per action (A,), the index of its combination of running pumps (the spec without ``p``), and their count."""
    key = np.delete(spec, 1, axis=1)
    _, combo = np.unique(key, axis=0, return_inverse=True)
    combo = np.asarray(combo).reshape(-1)
    return combo.astype(np.int64), int(combo.max()) + 1


def running_key(spec: FloatArray, running: BoolArray, is_vfd: BoolArray, types: npt.ArrayLike) -> FloatArray:
    """The combination key (a row of the spec without ``p``) of a set of running pumps (n_pumps,).

    Rows ``(k, p, fixed)``: VFD pumps running, and whether a fixed-speed one runs; rows with
    per-type counts (:func:`~wetwell.control.optimum.action_set`): VFD pumps running,
    fixed-speed pumps running, then the pumps running of each type.
    """
    r = np.asarray(running, dtype=bool)
    k_vfd = float(np.count_nonzero(r & is_vfd))
    n_fix = float(np.count_nonzero(r & ~is_vfd))
    if spec.shape[1] == 3:
        return np.array([k_vfd, min(n_fix, 1.0)])
    t_of = np.asarray(types, dtype=int)
    counts = [float(np.count_nonzero(r & (t_of == t))) for t in range(spec.shape[1] - 3)]
    return np.array([k_vfd, n_fix, *counts])


@dataclass(frozen=True)
class CleanoutPlan:
    """The constrained optimum's cost-to-go under a clean-out schedule: per record t = 0 … N, the
    schedule's states reachable there, ``states[t]``, and their tables ``tables[t]``
    (len(states[t]), C, D, L) [kWh] — only the reachable ones are held (outside a daily window
    there is one), so the memory stays near the plain constrained optimum's."""

    schedule: CleanoutSchedule
    states: list[tuple[int, ...]]
    tables: list[FloatArray]

    def rows(self, t: int, state: int) -> FloatArray:
        """The cost-to-go (C, D, L) at record ``t`` in clean-out state ``state``."""
        return self.tables[t][self.states[t].index(int(state))]


class ConstrainedOptimum(PerfectInformationOptimum):
    """The perfect-information DP with the pumps' combination and hold time in the state, and,
    given a :class:`~wetwell.control.cleanout.CleanoutSchedule`, the clean-out state
    (:meth:`backward_cleanout`).

    A block of the schedule closed without a clean-out costs ``cleanout_cost_kwh`` (by default
    as much as an alarm record): alarm records and missed clean-outs come first, then energy,
    and where a pump-down cannot be had (an intake above what the pumps lift at the clean-out
    level) the plan misses it and goes on, rather than having no finite cost. The plan counts
    the clean-out level as reached ``alarm_margin_m`` inside its tolerance, as it plans the
    alarm level a grid step inside, so the closed loop, a hair off the plan, still reaches it.
    """

    def __init__(self, model: StepModel, hold: int | None = None, **kwargs: object) -> None:
        super().__init__(model, **kwargs)  # type: ignore[arg-type]
        self.hold = hold_steps(model.station) if hold is None else int(hold)
        if self.hold < 1:
            raise ValueError(f"hold must be at least 1 step, got {self.hold}")
        self.combo, self.n_combos = combinations(self.spec)
        self._keys = np.delete(self.spec, 1, axis=1)
        # the minimum over each combination's actions by one reduceat: action_set lays each
        # combination's set-points side by side, one run of actions per combination
        self._seg = np.flatnonzero(np.r_[True, self.combo[1:] != self.combo[:-1]])
        if self._seg.size != self.n_combos:
            raise ValueError("the action set must list each combination's set-points side by side")
        self._seg_combo = np.argsort(self.combo[self._seg])  # run order → combination order
        self.cleanout_cost_kwh = self.alarm_cost_kwh  # a missed clean-out weighs as an alarm record
        c = self.station.cleanout
        self.planned_cleanout = (
            None if c is None else c.model_copy(update={"tolerance_m": c.tolerance_m - self.alarm_margin_m})
        )

    def schedule(
        self, n_steps: int, start_utc: pd.Timestamp | None = None, blocks: int = 2
    ) -> CleanoutSchedule | None:
        """The station's clean-out schedule over an episode (None without ``cleanout:``);
        ``blocks`` per ``every_h`` without a window (:mod:`wetwell.control.cleanout`)."""
        if self.station.cleanout is None:
            return None
        return CleanoutSchedule.of(self.station, n_steps, start_utc, blocks)

    def combination_of(self, running: npt.ArrayLike) -> int:
        """The index of the combination a set of running pumps (n_pumps,) is in; a set no action
        makes (more pumps of a kind than its actions run) maps to the nearest by count."""
        st = self.station
        key = running_key(self.spec, np.asarray(running, dtype=bool), st.is_vfd, st.pump_types)
        a = int(np.argmin(np.abs(self._keys - key[None, :]).sum(axis=1)))
        return int(self.combo[a])

    def backward_states(
        self,
        inflow_m3h: npt.ArrayLike,
        online: npt.ArrayLike,
        terminal_kwh: npt.ArrayLike | None = None,
        price_per_kwh: npt.ArrayLike | None = None,
    ) -> FloatArray:
        """Cost-to-go (N + 1, C, D, L) [kWh]: step, combination, held steps − 1 (D − 1: free), level.

        No clean-out (MPC plans on this): :meth:`backward_cleanout` adds it."""
        q_in, avail, weight = self.episode_inputs(inflow_m3h, online, price_per_kwh)
        n = q_in.size
        value = np.zeros((n + 1, self.n_combos, self.hold, self.levels_m.size))
        if terminal_kwh is not None:
            value[n] = np.asarray(terminal_kwh, dtype=float)[None, None, :]
        self._recursion(q_in, avail, weight, [value[t : t + 1] for t in range(n + 1)], [(0,)] * (n + 1), None)
        return value

    def backward_cleanout(
        self,
        inflow_m3h: npt.ArrayLike,
        online: npt.ArrayLike,
        schedule: CleanoutSchedule,
        terminal_kwh: npt.ArrayLike | None = None,
        price_per_kwh: npt.ArrayLike | None = None,
    ) -> CleanoutPlan:
        """The cost-to-go with the clean-out state (:class:`CleanoutPlan`) for a schedule over the
        episode's N steps (:meth:`schedule`)."""
        q_in, avail, weight = self.episode_inputs(inflow_m3h, online, price_per_kwh)
        n = q_in.size
        if schedule.counts.size != n:
            raise ValueError(f"the clean-out schedule covers {schedule.counts.size} steps, the episode {n}")
        states = schedule.reachable()
        shape = (self.n_combos, self.hold, self.levels_m.size)
        tables = [np.zeros((len(s), *shape)) for s in states]
        if terminal_kwh is not None:
            tables[n][:] = np.asarray(terminal_kwh, dtype=float)
        self._recursion(q_in, avail, weight, tables, states, schedule)
        return CleanoutPlan(schedule, states, tables)

    def _combo_min(self, total: FloatArray) -> FloatArray:
        """(L, A) → (L, C): the least over each combination's actions."""
        return np.minimum.reduceat(total, self._seg, axis=1)[:, self._seg_combo]

    def _recursion(
        self,
        q_in: FloatArray,
        avail: npt.NDArray[np.bool_],
        weight: FloatArray,
        tables: list[FloatArray],
        states: list[tuple[int, ...]],
        schedule: CleanoutSchedule | None,
    ) -> None:
        """Fill ``tables[t]`` (len(states[t]), C, D, L) from t = N − 1 down to 0 (``tables[N]``
        holds the terminal value); without a schedule one state, 0, throughout."""
        lv, d_n, n_c = self.levels_m, self.hold, self.n_combos
        held_next = [min(j + 1, d_n - 1) for j in range(d_n)]  # held index after keeping the combination
        rows_l = np.arange(lv.size)
        for t in range(q_in.size - 1, -1, -1):
            _, q, energy, feasible = self._table(avail[t])
            nxt = self.model.next_level(lv[:, None], float(q_in[t]), q)
            stage = self.stage_cost(energy, q, nxt, float(weight[t]))
            stage[:, ~feasible] = np.inf
            possible = np.logical_or.reduceat(feasible, self._seg)[self._seg_combo]  # (C,) can still run
            # per next clean-out state, per held index jn after the step (0: a change), the next
            # state's value at each (level, action): the action's combination, held jn
            after: dict[int, list[FloatArray]] = {}
            nxt_states, nxt_tables = states[t + 1], tables[t + 1]

            reached = (
                cleaned(nxt, self.planned_cleanout)
                if schedule is not None and schedule.counts[t] and self.planned_cleanout is not None
                else None
            )
            for row, s in enumerate(states[t]):
                if schedule is None:
                    target, missed = 0, False
                else:
                    nxt_s, miss = schedule.step(t, s, False)
                    target, missed = int(nxt_s), bool(miss)
                base = stage + self.cleanout_cost_kwh if missed else stage
                if target not in after:
                    after[target] = self._continuations(nxt, nxt_tables[nxt_states.index(target)])
                totals = [base + v for v in after[target]]
                if reached is not None and schedule is not None:
                    target_r = int(schedule.step(t, s, True)[0])
                    if target_r != target or missed:  # reaching the level here changes what follows
                        if target_r not in after:
                            after[target_r] = self._continuations(nxt, nxt_tables[nxt_states.index(target_r)])
                        totals = [
                            np.where(reached, stage + v, tot)
                            for v, tot in zip(after[target_r], totals, strict=True)
                        ]
                mins = [self._combo_min(tot) for tot in totals]  # each (L, C)
                change = mins[0]
                if n_c > 1:  # the best change to another combination: the least over the others
                    k = np.argmin(change, axis=1)
                    first = change[rows_l, k]
                    rest = change.copy()
                    rest[rows_l, k] = np.inf
                    other = np.where(
                        np.arange(n_c)[None, :] == k[:, None], rest.min(axis=1)[:, None], first[:, None]
                    )
                else:
                    other = np.full_like(change, np.inf)
                out = tables[t][row]
                for j in range(d_n):
                    same = mins[held_next[j]]
                    if j == d_n - 1:
                        out[:, j, :] = np.minimum(same, other).T
                    else:  # held too briefly to change, unless the combination is no longer possible
                        out[:, j, :] = np.where(possible[None, :], same, other).T

    def _continuations(self, nxt: FloatArray, rows: FloatArray) -> list[FloatArray]:
        """Per held index jn = 0 … D − 1, each (level, action)'s next level (L, A) interpolated on
        the value row (C, D, L) of its combination held jn."""
        return [self.interp_rows(nxt, rows[self.combo, jn]) for jn in range(self.hold)]

    def _held_next(self, c: int, j: int) -> npt.NDArray[np.int64]:
        """Per action (A,), the held index after it from (combination ``c``, held index ``j``)."""
        return np.where(self.combo == c, min(j + 1, self.hold - 1), 0).astype(np.int64)

    def _allowed(self, cost: FloatArray, c: int, j: int) -> FloatArray:
        """``cost`` (A,) with a change of combination barred (inf) while ``c`` is held too briefly,
        unless the combination is no longer possible."""
        same = self.combo == c
        if j < self.hold - 1 and np.isfinite(cost[same]).any():
            return np.where(same, cost, np.inf)
        return cost

    def step_costs(
        self,
        value_next: FloatArray,
        state: tuple[int, int],
        level_m: float,
        inflow_m3h: float,
        online: BoolArray,
        weight: float,
    ) -> tuple[FloatArray, FloatArray, npt.NDArray[np.int64]]:
        """From ``state`` (combination, held − 1): every action's set-points, cost (inf where not
        allowed) and the held index it leads to."""
        c, j = state
        j_next = self._held_next(c, j)
        frac, cost = self.action_costs(value_next[self.combo, j_next], level_m, inflow_m3h, online, weight)
        return frac, self._allowed(cost, c, j), j_next

    def cleanout_step_costs(
        self,
        plan: CleanoutPlan,
        t: int,
        state: tuple[int, int, int],
        level_m: float,
        inflow_m3h: float,
        online: BoolArray,
        weight: float,
    ) -> tuple[FloatArray, FloatArray, npt.NDArray[np.int64]]:
        """:meth:`step_costs` at step ``t`` of a :class:`CleanoutPlan`, from ``state`` (clean-out
        state, combination, held − 1): an action whose end-of-step level reaches the clean-out
        level continues from the state it leads to."""
        s, c, j = state
        sch = plan.schedule
        j_next = self._held_next(c, j)
        target, missed = sch.step(t, s, False)
        rows = plan.rows(t + 1, int(target))[self.combo, j_next]
        frac, cost = self.action_costs(rows, level_m, inflow_m3h, online, weight)
        if bool(missed):
            cost = cost + self.cleanout_cost_kwh
        target_r = int(sch.step(t, s, True)[0])
        if sch.counts[t] and (target_r != int(target) or bool(missed)) and self.planned_cleanout is not None:
            nxt = self.action_outcomes(level_m, inflow_m3h, online)[3]
            rows_r = plan.rows(t + 1, target_r)[self.combo, j_next]
            cost_r = self.action_costs(rows_r, level_m, inflow_m3h, online, weight)[1]
            cost = np.where(cleaned(nxt, self.planned_cleanout), cost_r, cost)
        return frac, self._allowed(cost, c, j), j_next


class ConstrainedOptimumController:
    """The constrained optimum in closed loop: it solves at :meth:`reset` (perfect information) and
    then, from the observed level, the combination it ran and (with a ``cleanout:``) whether the
    observed levels reached the clean-out level in the current block, takes the cheapest allowed
    move.

    ``start_utc`` (the start of step 0) places a clean-out window in local time; a station with
    ``cleanout.window_h`` needs it. ``cleanout=False`` plans without the clean-out (the plain
    constrained optimum).
    """

    def __init__(
        self,
        optimum: ConstrainedOptimum,
        inflow_m3h: npt.ArrayLike,
        online: npt.ArrayLike,
        price_per_kwh: npt.ArrayLike | None = None,
        start_utc: pd.Timestamp | None = None,
        cleanout: bool = True,
    ) -> None:
        self.optimum = optimum
        self.inflow_m3h = np.asarray(inflow_m3h, dtype=float)
        self.online = np.asarray(online, dtype=bool)
        self.price_per_kwh = None if price_per_kwh is None else np.asarray(price_per_kwh, dtype=float)
        self.schedule = optimum.schedule(self.inflow_m3h.size, start_utc) if cleanout else None
        self.value: FloatArray | None = None
        self.plan: CleanoutPlan | None = None
        self._state = (0, optimum.hold - 1)
        self._clean = 0

    def reset(self, station: Station) -> None:
        if self.schedule is not None and self.plan is None:
            self.plan = self.optimum.backward_cleanout(
                self.inflow_m3h, self.online, self.schedule, price_per_kwh=self.price_per_kwh
            )
        elif self.schedule is None and self.value is None:
            self.value = self.optimum.backward_states(
                self.inflow_m3h, self.online, price_per_kwh=self.price_per_kwh
            )
        self._weight = self.optimum.price_weights(self.price_per_kwh, self.inflow_m3h.size)
        self._state = (0, self.optimum.hold - 1)  # nothing known before the start: free to change
        self._clean = self.schedule.start_state if self.schedule is not None else 0

    def act(self, obs: Observation) -> PumpCommand:
        n = self.inflow_m3h.size
        t = min(obs.step, n - 1)
        args = (
            obs.level_m,
            float(self.inflow_m3h[t]),
            np.asarray(obs.online, dtype=bool),
            float(self._weight[t]),
        )
        if self.schedule is not None:
            assert self.plan is not None, "reset() solves first"
            c = self.optimum.station.cleanout
            if 1 <= obs.step <= n and c is not None:  # the observed level ends step obs.step − 1
                s, _ = self.schedule.step(obs.step - 1, self._clean, cleaned(obs.level_m, c))
                self._clean = int(s)
            frac, cost, j_next = self.optimum.cleanout_step_costs(
                self.plan, t, (self._clean, *self._state), *args
            )
        else:
            assert self.value is not None, "reset() solves first"
            frac, cost, j_next = self.optimum.step_costs(self.value[t + 1], self._state, *args)
        a = int(np.argmin(cost))
        self._state = (int(self.optimum.combo[a]), int(j_next[a]))
        return PumpCommand(power_frac=frac[a].copy())
