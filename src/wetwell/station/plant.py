"""The virtual station: first-principles physics behind the :class:`wetwell.plant.Plant` interface.

One control step (``station.step_s``) is integrated in ``control.physics_substeps`` explicit
steps. In each: the drives turn the command into speeds (a power set-point is met at the
head of the previous substep, then refined once — the drive's power loop), the operating
point of the parallel pumps on the rising main gives flows and power, and the tank's mass
balance gives the new level. Below ``levels.bottom_m`` the dry-run protection trips the
pumps; above ``levels.alarm_m`` the bypass opens; above ``levels.overflow_m`` water spills.

Pump wear (a fall of hydraulic efficiency) can be set per pump to emulate months of
operation; the learned controllers never see it directly.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import numpy.typing as npt

from wetwell.config import Station
from wetwell.control.base import PumpCommand
from wetwell.plant import PlantStep
from wetwell.station.drives import DriveSet, frequency_hz, speed_from_frequency, speed_from_power
from wetwell.station.hydraulics import PumpSet, electrical_power_kw, operating_point
from wetwell.station.tank import TankGeometry, bypass_m3h, mass_balance

FloatArray = npt.NDArray[np.float64]


class VirtualStation:
    """A wet well with pumps on one rising main, advanced one control step at a time.

    Parameters
    ----------
    station : the validated station file.
    wear_frac : optional per-pump relative loss of hydraulic efficiency [-] (0 = new pump).
    """

    def __init__(self, station: Station, wear_frac: npt.ArrayLike | None = None) -> None:
        self.station = station
        self._pumps_new = PumpSet.from_station(station)
        self.drives = DriveSet.from_station(station)
        self.tank = TankGeometry.from_station(station)
        self._v_max_m3 = float(self.tank.volume(station.levels.overflow_m))
        self._dt_s = station.physics_dt_s
        self._v_bottom_m3 = float(self.tank.volume(station.levels.bottom_m))
        self.pumps = self._pumps_new
        self.set_wear(np.zeros(station.n_pumps) if wear_frac is None else wear_frac)
        self.volume_m3 = float(self.tank.volume(station.virtual.initial_level_m or station.levels.setpoint_m))
        self.speed_ratio = np.zeros(station.n_pumps)
        self.head_m = self._static_head(self.level_m)

    # ------------------------------------------------------------------ state
    @property
    def level_m(self) -> float:
        return float(self.tank.level(self.volume_m3))

    def set_wear(self, wear_frac: npt.ArrayLike) -> None:
        """Scale each pump's best efficiency by ``1 − wear_frac`` [-]."""
        w = np.broadcast_to(np.asarray(wear_frac, dtype=float), (self.station.n_pumps,))
        if np.any((w < 0) | (w >= 1)):
            raise ValueError(f"wear_frac must lie in [0, 1), got {w.tolist()}")
        self.pumps = dataclasses.replace(
            self._pumps_new, bep_efficiency=self._pumps_new.bep_efficiency * (1.0 - w)
        )

    def _static_head(self, level_m: float) -> float:
        return self.station.rising_main.discharge_elevation_m - level_m

    def reset(self, level_m: float, online: npt.NDArray[np.bool_]) -> PlantStep:
        """Start at ``level_m`` [m] with all pumps stopped."""
        self.volume_m3 = float(self.tank.volume(level_m))
        self.speed_ratio = np.zeros(self.station.n_pumps)
        self.head_m = self._static_head(level_m)
        zeros = np.zeros(self.station.n_pumps)
        return PlantStep(
            level_m=self.level_m, outflow_m3h=0.0, power_kw=zeros, freq_hz=zeros.copy(), energy_kwh=0.0
        )

    # ------------------------------------------------------------------ dynamics
    def _speeds(self, command: PumpCommand, online: npt.NDArray[np.bool_], head_m: float) -> FloatArray:
        if command.freq_hz is not None:
            return speed_from_frequency(command.freq_hz, online, self.drives)
        assert command.power_frac is not None
        return speed_from_power(command.power_frac, online, head_m, self.drives, self.pumps)

    def step(self, command: PumpCommand, inflow_m3h: float, online: npt.NDArray[np.bool_]) -> PlantStep:
        """Advance one control step under ``command`` with mean intake ``inflow_m3h`` [m³/h]."""
        levels = self.station.levels
        n_sub = self.station.control.physics_substeps
        energy_kwh = out_m3 = bypass_total_m3 = spill_total_m3 = 0.0
        power_kw = np.zeros(self.station.n_pumps)
        speed = self.speed_ratio
        for _ in range(n_sub):
            level = self.level_m
            speed = self._speeds(command, online, self.head_m)
            if command.power_frac is not None:
                # The drive's power loop: meet the set-point at the head these speeds produce.
                head, _ = operating_point(speed, level, self.pumps, self.head_m)
                speed = self._speeds(command, online, float(head))
            if level <= levels.bottom_m:
                speed = np.zeros_like(speed)  # dry-run protection trips every pump
            head, flows = operating_point(speed, level, self.pumps, self.head_m)
            self.head_m = float(head)
            power_kw = electrical_power_kw(flows, head, speed, self.pumps)
            outflow_m3h = float(flows.sum()) * 3600.0
            # Never pump below the floor of the well within a substep.
            available_m3h = max(self.volume_m3 - self._v_bottom_m3, 0.0) * 3600.0 / self._dt_s
            outflow_m3h = min(outflow_m3h, available_m3h + inflow_m3h)
            bypass = float(bypass_m3h(inflow_m3h, level, levels.alarm_m, self.station.bypass.share))
            v_new, spill = mass_balance(
                self.volume_m3, inflow_m3h, outflow_m3h, bypass, self._dt_s, self._v_max_m3
            )
            self.volume_m3 = float(v_new)
            energy_kwh += float(power_kw.sum()) * self._dt_s / 3600.0
            out_m3 += outflow_m3h * self._dt_s / 3600.0
            bypass_total_m3 += bypass * self._dt_s / 3600.0
            spill_total_m3 += float(spill)
        self.speed_ratio = speed
        return PlantStep(
            level_m=self.level_m,
            outflow_m3h=out_m3 * 3600.0 / self.station.step_s,
            power_kw=power_kw,
            freq_hz=frequency_hz(speed, self.drives),
            energy_kwh=energy_kwh,
            bypass_m3=bypass_total_m3,
            overflow_m3=spill_total_m3,
        )


class PhysicsStepModel:
    """The virtual station's physics evaluated on many (level, action) pairs at once.

    The batched counterpart of :meth:`VirtualStation.step` for planners (the
    perfect-information optimum): one control step of one physics substep, power set-points
    met at the operating point by two rounds of the drive's power loop.
    """

    def __init__(self, station: Station, wear_frac: npt.ArrayLike | None = None) -> None:
        plant = VirtualStation(station, wear_frac)
        self.station = station
        self.pumps, self.drives, self.tank = plant.pumps, plant.drives, plant.tank
        self._v_max_m3 = float(self.tank.volume(station.levels.overflow_m))

    def outflow_power(
        self, level_m: FloatArray, power_frac: FloatArray, online: npt.NDArray[np.bool_]
    ) -> tuple[FloatArray, FloatArray]:
        """Outflow [m³/h] and electrical power [kW], both (L, A), for levels (L,) × set-points (A, P)."""
        lv = np.asarray(level_m, dtype=float)[:, None] * np.ones(power_frac.shape[0])  # (L, A)
        frac = np.broadcast_to(power_frac, (*lv.shape, power_frac.shape[1]))
        head = self.station.rising_main.discharge_elevation_m - lv
        speed = np.zeros(frac.shape)
        for _ in range(2):
            speed = speed_from_power(frac, online, head, self.drives, self.pumps)
            head, _ = operating_point(speed, lv, self.pumps)
        speed = np.where((lv > self.station.levels.bottom_m)[..., None], speed, 0.0)
        head, flows = operating_point(speed, lv, self.pumps)
        power = electrical_power_kw(flows, head[..., None], speed, self.pumps).sum(axis=-1)
        return flows.sum(axis=-1) * 3600.0, power

    def next_level(self, level_m: FloatArray, inflow_m3h: float, outflow_m3h: FloatArray) -> FloatArray:
        lv = self.station.levels
        bypass = bypass_m3h(inflow_m3h, level_m, lv.alarm_m, self.station.bypass.share)
        v, _ = mass_balance(
            self.tank.volume(level_m), inflow_m3h, outflow_m3h, bypass, self.station.step_s, self._v_max_m3
        )
        return self.tank.level(v)
