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
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from wetwell.config import Station
from wetwell.control.base import Observation, PumpCommand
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


class ConstrainedOptimum(PerfectInformationOptimum):
    """The perfect-information DP with the pumps' combination and hold time in the state."""

    def __init__(self, model: StepModel, hold: int | None = None, **kwargs: object) -> None:
        super().__init__(model, **kwargs)  # type: ignore[arg-type]
        self.hold = hold_steps(model.station) if hold is None else int(hold)
        if self.hold < 1:
            raise ValueError(f"hold must be at least 1 step, got {self.hold}")
        self.combo, self.n_combos = combinations(self.spec)
        self._members = [np.flatnonzero(self.combo == c) for c in range(self.n_combos)]
        self._keys = np.delete(self.spec, 1, axis=1)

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
        """Cost-to-go (N + 1, C, D, L) [kWh]: step, combination, held steps − 1 (D − 1: free), level."""
        q_in = np.asarray(inflow_m3h, dtype=float)
        avail = np.asarray(online, dtype=bool)
        n, n_c, d_n, lv = q_in.size, self.n_combos, self.hold, self.levels_m
        weight = self.price_weights(price_per_kwh, n)
        value = np.zeros((n + 1, n_c, d_n, lv.size))
        if terminal_kwh is not None:
            value[n] = np.asarray(terminal_kwh, dtype=float)[None, None, :]
        for t in range(n - 1, -1, -1):
            _, q, energy, feasible = self._table(avail[t])
            nxt = self.model.next_level(lv[:, None], float(q_in[t]), q)
            stage = self.stage_cost(energy, q, nxt, float(weight[t]))
            stage[:, ~feasible] = np.inf
            vn = value[t + 1]
            # a change of combination: the next state is (the action's combination, held 1 step)
            q_change = stage + self.interp_rows(nxt, vn[self.combo, 0])
            best_change = np.stack([q_change[:, m].min(axis=1) for m in self._members], axis=1)  # (L, C)
            for c, m in enumerate(self._members):
                other = np.delete(best_change, c, axis=1).min(axis=1) if n_c > 1 else np.full(lv.size, np.inf)
                for j in range(d_n):
                    j_next = min(j + 1, d_n - 1)
                    same = (stage[:, m] + self.interp_value(nxt[:, m], vn[c, j_next])).min(axis=1)
                    if j == d_n - 1:
                        value[t, c, j] = np.minimum(same, other)
                    else:  # held too briefly to change, unless the combination is no longer possible
                        value[t, c, j] = same if feasible[m].any() else other
        return value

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
        d_n = self.hold
        same = self.combo == c
        j_next = np.where(same, min(j + 1, d_n - 1), 0)
        rows = value_next[self.combo, j_next]  # (A, L)
        frac, cost = self.action_costs(rows, level_m, inflow_m3h, online, weight)
        if j < d_n - 1 and np.isfinite(cost[same]).any():
            cost = np.where(same, cost, np.inf)
        return frac, cost, j_next


class ConstrainedOptimumController:
    """The constrained optimum in closed loop: it solves at :meth:`reset` (perfect information) and
    then, from the observed level and the combination it ran, takes the cheapest allowed move."""

    def __init__(
        self,
        optimum: ConstrainedOptimum,
        inflow_m3h: npt.ArrayLike,
        online: npt.ArrayLike,
        price_per_kwh: npt.ArrayLike | None = None,
    ) -> None:
        self.optimum = optimum
        self.inflow_m3h = np.asarray(inflow_m3h, dtype=float)
        self.online = np.asarray(online, dtype=bool)
        self.price_per_kwh = None if price_per_kwh is None else np.asarray(price_per_kwh, dtype=float)
        self.value: FloatArray | None = None
        self._state = (0, optimum.hold - 1)

    def reset(self, station: Station) -> None:
        if self.value is None:
            self.value = self.optimum.backward_states(
                self.inflow_m3h, self.online, price_per_kwh=self.price_per_kwh
            )
        self._weight = self.optimum.price_weights(self.price_per_kwh, self.inflow_m3h.size)
        self._state = (0, self.optimum.hold - 1)  # nothing known before the start: free to change

    def act(self, obs: Observation) -> PumpCommand:
        assert self.value is not None, "reset() solves first"
        t = min(obs.step, self.inflow_m3h.size - 1)
        frac, cost, j_next = self.optimum.step_costs(
            self.value[t + 1],
            self._state,
            obs.level_m,
            float(self.inflow_m3h[t]),
            np.asarray(obs.online, dtype=bool),
            float(self._weight[t]),
        )
        a = int(np.argmin(cost))
        self._state = (int(self.optimum.combo[a]), int(j_next[a]))
        return PumpCommand(power_frac=frac[a].copy())
