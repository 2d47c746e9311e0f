"""What the PPO trainer needs from an environment: the batched-environment contract.

The learned emulator (``wetwell.emulator.env``) implements these; so does the toy tank of
``wetwell.control.ppo.toy``, which is an executable example of the contract.

Training environment — :class:`BatchedEnv`
==========================================

``n_envs`` independent slots stepped together; numpy in, numpy out, no Python loop per slot.

============================ ============================== ====================================
call                         shapes / dtype                 meaning
============================ ============================== ====================================
``reset(rng)``               → obs (n_envs, obs_dim) f32    start every slot; the env keeps
                                                            ``rng`` and draws ALL later
                                                            randomness (episode choice, initial
                                                            level) from it
``step(action)``             action (n_envs, act_dim) f32   power set-point per pump in [0, 1]
 → ``obs``                   (n_envs, obs_dim) f32          next observation; for a slot whose
                                                            episode just ended, the first obs of
                                                            its new episode (auto-reset)
 → ``reward``                (n_envs,) f64                  raw reward in the paper's units,
                                                            the env's ``Reward`` (DIGEST §6);
                                                            the trainer divides by reward_scale
 → ``terminated``            (n_envs,) bool                 a real end: alarm (level outside
                                                            the band) — no bootstrap
 → ``truncated``             (n_envs,) bool                 the episode's data ran out — the
                                                            trainer bootstraps from final_obs
 → ``info["final_obs"]``     (n_envs, obs_dim) f32          the obs reached by this step BEFORE
                                                            any auto-reset (rows of finished
                                                            slots matter; others may equal obs)
 → ``info["energy_kwh"]``    (n_envs,) f64, optional        pump energy of the step, logged
``get_state()``              → picklable object             everything ``step`` depends on,
                                                            including the rng state
``set_state(state)``         —                              restore it exactly (resume)
============================ ============================== ====================================

Attributes: ``n_envs``, ``obs_dim``, ``act_dim`` (= station.n_pumps), ``obs_names`` (a name per
observation column, the layout a saved policy is checked against) and ``station``; optionally
``reward`` (a :class:`wetwell.reward.Reward`: training saves it beside the policy).

Evaluation environment — :class:`EvalEnv`
=========================================

``evaluate(policy)`` runs the deterministic ``policy`` (obs (n, obs_dim) → action (n, act_dim))
over the fixed set of test episodes, from their recorded initial levels, and returns
:class:`EvalStats`. It must not depend on earlier calls (same policy → same numbers), so
evaluation never disturbs the training stream or a resumed run.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np
import numpy.typing as npt

from wetwell.config import Station

ObsArray = npt.NDArray[np.float32]
PolicyFn = Callable[[npt.NDArray[np.floating]], npt.NDArray[np.floating]]


@runtime_checkable
class BatchedEnv(Protocol):
    """``n_envs`` training slots with auto-reset (see the module docstring for the contract)."""

    n_envs: int
    obs_dim: int
    act_dim: int
    obs_names: tuple[str, ...]
    station: Station

    def reset(self, rng: np.random.Generator) -> ObsArray: ...

    def step(
        self, action: npt.NDArray[np.floating]
    ) -> tuple[
        ObsArray, npt.NDArray[np.float64], npt.NDArray[np.bool_], npt.NDArray[np.bool_], dict[str, Any]
    ]: ...

    def get_state(self) -> Any: ...

    def set_state(self, state: Any) -> None: ...


@dataclass(frozen=True)
class EvalStats:
    """One deterministic pass over the test episodes.

    ``reward``: mean raw reward per step [paper units]; ``alarms``: alarm records (steps with the
    level outside the band), summed over episodes [count]; ``energy_kwh``: pump energy summed
    over episodes [kWh]; ``steps``: steps simulated [count].
    """

    reward: float
    alarms: float
    energy_kwh: float
    steps: int


@runtime_checkable
class EvalEnv(Protocol):
    """Deterministic evaluation on the test episodes."""

    obs_dim: int
    act_dim: int
    obs_names: tuple[str, ...]

    def evaluate(self, policy: PolicyFn) -> EvalStats: ...
