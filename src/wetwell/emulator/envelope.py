"""The training envelope: what the emulator's training steps covered, and which steps lie outside it.

An emulator is learned where its history went; outside that it extrapolates (the physics
kind on identified curves, the pure GBT by holding its last value). The envelope records, from
the training steps of the split, the ranges of outflow [m³/h] and level [m], each pump's
frequency range [Hz] while running, and the combinations of pumps that ran together. A step
is outside when any of those inputs is: a flow, level or speed beyond the range (speeds with
0.5 Hz of slack), or a combination never seen. ``emulator.json`` → ``outside_envelope`` gives
the test steps' share; :func:`wetwell.emulator.checks.envelope_share` gives it for any run
of the emulator (evaluation scenarios, training episodes).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Final

import numpy as np
import numpy.typing as npt
import pandas as pd

from wetwell.config import Station

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]

#: A running pump's frequency counts as inside its training range within this slack [Hz].
FREQ_SLACK_HZ: Final = 0.5
#: The inputs checked, in the order of :meth:`Envelope.masks`.
INPUTS: Final = ("outflow", "level", "speed", "combination")


@dataclass(frozen=True)
class Envelope:
    """What the training steps covered: outflow and level ranges [m³/h, m], per pump speed range [Hz], combinations."""

    outflow_m3h: tuple[float, float]
    level_m: tuple[float, float]
    freq_hz: list[tuple[float, float]]
    combinations: list[str]

    @classmethod
    def of(cls, frame: pd.DataFrame, station: Station) -> Envelope:
        """The envelope of a grid frame's steps (canonical columns)."""
        f = frame_freqs(frame, station)
        run = f > 0
        freq = [
            (float(f[run[:, i], i].min()), float(f[run[:, i], i].max())) if run[:, i].any() else (0.0, 0.0)
            for i in range(station.n_pumps)
        ]
        q = frame["outflow_m3h"].to_numpy(dtype=float)
        h = frame["level_m"].to_numpy(dtype=float)
        return cls(
            outflow_m3h=(float(np.nanmin(q)), float(np.nanmax(q))),
            level_m=(float(np.nanmin(h)), float(np.nanmax(h))),
            freq_hz=freq,
            combinations=sorted(set(combos(run))),
        )

    def masks(
        self, freq_hz: npt.ArrayLike, level_m: npt.ArrayLike, outflow_m3h: npt.ArrayLike
    ) -> dict[str, BoolArray]:
        """Per step (n,), whether each input (:data:`INPUTS`) lies outside, and ``any``.

        ``freq_hz`` (n, n_pumps) [Hz] (0 = stopped), ``level_m`` (n,) [m], ``outflow_m3h`` (n,) [m³/h].
        """
        f = np.nan_to_num(np.asarray(freq_hz, dtype=float))
        run = f > 0
        q = np.asarray(outflow_m3h, dtype=float)
        h = np.asarray(level_m, dtype=float)
        lo = np.array([a for a, _ in self.freq_hz])
        hi = np.array([b for _, b in self.freq_hz])
        out = {
            "outflow": (q < self.outflow_m3h[0]) | (q > self.outflow_m3h[1]),
            "level": (h < self.level_m[0]) | (h > self.level_m[1]),
            "speed": np.any(run & ((f < lo - FREQ_SLACK_HZ) | (f > hi + FREQ_SLACK_HZ)), axis=1),
            "combination": ~np.isin(combo_codes(run), [int(c[::-1], 2) for c in self.combinations]),
        }
        out["any"] = np.logical_or.reduce([out[k] for k in INPUTS]) if len(q) else np.zeros(0, dtype=bool)
        return out

    def outside(self, frame: pd.DataFrame, station: Station) -> dict[str, float]:
        """Share of ``frame``'s steps outside the envelope, per input and any of them [-]."""
        m = self.masks(
            frame_freqs(frame, station),
            frame["level_m"].to_numpy(dtype=float),
            frame["outflow_m3h"].to_numpy(dtype=float),
        )
        return shares(m)

    def to_json(self) -> dict[str, Any]:
        return {
            "outflow_m3h": list(self.outflow_m3h),
            "level_m": list(self.level_m),
            "freq_hz": [list(r) for r in self.freq_hz],
            "combinations": self.combinations,
        }

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> Envelope:
        return cls(
            outflow_m3h=(float(d["outflow_m3h"][0]), float(d["outflow_m3h"][1])),
            level_m=(float(d["level_m"][0]), float(d["level_m"][1])),
            freq_hz=[(float(a), float(b)) for a, b in d["freq_hz"]],
            combinations=[str(c) for c in d["combinations"]],
        )


def shares(masks: dict[str, BoolArray]) -> dict[str, float]:
    """The share [-] of steps flagged in each mask (0 for no steps), plus ``steps``."""
    n = len(masks["any"])
    out: dict[str, float] = {k: float(v.mean()) if n else 0.0 for k, v in masks.items()}
    out["steps"] = n
    return out


def frame_freqs(frame: pd.DataFrame, station: Station) -> FloatArray:
    """Each pump's frequency column (n, n_pumps) [Hz], NaN as 0 (stopped)."""
    cols = [station.pump_columns(i)[1] for i in range(station.n_pumps)]
    return np.nan_to_num(frame[cols].to_numpy(dtype=float))


def combo_codes(run: npt.NDArray[np.bool_]) -> npt.NDArray[np.int64]:
    """Each row's running pumps as an integer, pump i (from 0) as bit i: the code of :func:`combos`' string."""
    return np.asarray(run, dtype=np.int64) @ (np.int64(1) << np.arange(run.shape[-1], dtype=np.int64))


def combos(run: npt.NDArray[np.bool_]) -> list[str]:
    """Each row's running pumps as a string of 0/1 (pump order of the station file)."""
    return ["".join("1" if r else "0" for r in row) for row in run]
