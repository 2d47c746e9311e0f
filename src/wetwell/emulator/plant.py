"""The learned emulator as a plant (``EmulatorPlant``) and as a batched step model (``EmulatorStepModel``).

``EmulatorPlant`` puts the emulator behind the :class:`wetwell.plant.Plant` interface.

Any controller — today's rules (frequency set-points) or a learned policy (power
set-points) — runs on the emulator with the same ``run_closed_loop`` call as on the
virtual station. Frequencies become power through the learned frequency→power model;
power set-points are realised with the drives' semantics (``wetwell.emulator.power``).
``EmulatorStepModel`` is the :class:`wetwell.control.optimum.StepModel` the optimum and MPC
plan on: outflow, power and next level for many (level, action) pairs at once.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from wetwell.control.base import PumpCommand
from wetwell.emulator.model import Emulator
from wetwell.emulator.power import speed_for_power
from wetwell.plant import PlantStep


class EmulatorPlant:
    """One emulated wet well, advanced a control step at a time.

    ``PlantStep.freq_hz`` is the realised frequency for frequency commands and, for power
    set-points, the speed at which the power model draws that power. The emulator does not
    estimate spilled volume: the level is held at ``levels.overflow_m`` and ``overflow_m3``
    is 0; ``bypass_m3`` is the station's bypass share of the intake while above the alarm.
    """

    def __init__(self, emulator: Emulator) -> None:
        self.emulator = emulator
        self.station = emulator.station
        self.level_m = self.station.levels.setpoint_m

    def reset(self, level_m: float, online: npt.NDArray[np.bool_]) -> PlantStep:
        self.level_m = float(level_m)
        zeros = np.zeros(self.station.n_pumps)
        return PlantStep(
            level_m=self.level_m, outflow_m3h=0.0, power_kw=zeros, freq_hz=zeros.copy(), energy_kwh=0.0
        )

    def step(self, command: PumpCommand, inflow_m3h: float, online: npt.NDArray[np.bool_]) -> PlantStep:
        st, model = self.station, self.emulator.power
        h = np.array([self.level_m])
        on = np.asarray(online, dtype=bool)[None, :]
        if command.freq_hz is not None:
            power_kw = model.from_frequency(np.asarray(command.freq_hz, dtype=float)[None, :], on, h)
            speed = np.where(
                power_kw > 0, np.asarray(command.freq_hz)[None, :] / model.drives.rated_freq_hz, 0.0
            )
            speed = np.where(power_kw > 0, np.clip(speed, model.min_speed, model.max_speed), 0.0)
        else:
            assert command.power_frac is not None
            power_kw = model.from_setpoint(np.asarray(command.power_frac, dtype=float)[None, :], on, h)
            speed = speed_for_power(model, power_kw, h)
        q_out, h_next = self.emulator.advance(power_kw, h, np.array([inflow_m3h]))
        above = self.level_m > st.levels.alarm_m
        bypass_m3 = inflow_m3h * st.bypass.share * st.step_s / 3600.0 if above else 0.0
        self.level_m = float(h_next[0])
        return PlantStep(
            level_m=self.level_m,
            outflow_m3h=float(q_out[0]),
            power_kw=power_kw[0],
            freq_hz=speed[0] * model.drives.rated_freq_hz,
            energy_kwh=float(power_kw.sum()) * st.step_s / 3600.0,
            bypass_m3=float(bypass_m3),
        )


FloatArray = npt.NDArray[np.float64]


class EmulatorStepModel:
    """The learned emulator on many (level, action) pairs at once, for the optimum's DP."""

    def __init__(self, emulator: Emulator) -> None:
        self.emulator = emulator
        self.station = emulator.station

    def outflow_power(
        self, level_m: FloatArray, power_frac: FloatArray, online: npt.NDArray[np.bool_]
    ) -> tuple[FloatArray, FloatArray]:
        n_l, n_a = level_m.size, power_frac.shape[0]
        h = np.repeat(np.asarray(level_m, dtype=float), n_a)
        frac = np.tile(power_frac, (n_l, 1))
        p_kw = self.emulator.power.from_setpoint(frac, np.broadcast_to(online, frac.shape), h)
        q = self.emulator.outflow_m3h(p_kw, h)
        return q.reshape(n_l, n_a), p_kw.sum(axis=1).reshape(n_l, n_a)

    def next_level(self, level_m: FloatArray, inflow_m3h: float, outflow_m3h: FloatArray) -> FloatArray:
        return self.emulator.next_level_m(level_m, inflow_m3h, outflow_m3h)
