"""The sweep file: a grid or list of training + evaluation jobs, each with a stable identity.

A sweep file (YAML, examples in ``stations/sweeps/``) has four parts::

    name: tradeoff                 # a label for tables and figures
    retries: 2                     # extra attempts per job after the first (worker death or crash)
    base:                          # what every job shares: job keys and PPOConfig fields
      source: toy                  # toy | emulator | pipeline (see JobSpec)
      iterations: 300              # any PPOConfig field; dotted keys (reward.c2) allowed
    grid:                          # cartesian product; a mapping value sets a section's keys together
      seed: [0, 1, 2]
      reward: [{c1: 1.0, c2: 0.5}, {c1: 0.5, c2: 1.0}]
    jobs:                          # optional explicit list, crossed with the grid
      - {station: a.yaml, pipeline.history: a.parquet}
      - {station: b.yaml}

Every job is ``base ⊕ one grid point ⊕ one list entry`` (later wins). Keys of :class:`JobSpec`
(``source``, ``station``, ``station_overrides``, ``data``, ``emulator``, ``forecasts``,
``env_options``, ``pipeline``, ``controller``, ``mpc``) describe the environment and the
controller; every other key is a :class:`~wetwell.control.ppo.train.PPOConfig` field, validated by it.

A job with ``controller: mpc`` is model-predictive control instead of a PPO training run
(:class:`MpcJobSpec`: ``mpc.uncertainty``, ``mpc.start_cost_kwh``, ``mpc.alarm_margin_m``, …),
evaluated on the same test episodes and emulator as the PPO jobs beside it. PPO keys do not
apply to it and are left out of its identity, so crossing it with a grid of seeds or reward
weights gives one MPC job, not copies.

A job's identity is the SHA-256 of its fully resolved configuration — the PPO config with all
defaults filled in, absolute paths, the station file's own hash — so the same job in another
sweep, or in a re-run, has the same id and its finished result is found and reused.
"""

from __future__ import annotations

import hashlib
import itertools
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from wetwell.config import Station, default_station_path, station_from_dict
from wetwell.control.ppo.train import PPOConfig
from wetwell.errors import ConfigError

#: Length of a job id [hex characters of the SHA-256].
ID_CHARS = 12
#: Keys of a job that describe its environment; everything else goes to PPOConfig.
JOB_KEYS = frozenset(
    {
        "source",
        "station",
        "station_overrides",
        "data",
        "emulator",
        "forecasts",
        "env_options",
        "pipeline",
        "controller",
        "mpc",
    }
)


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class PipelineSpec(_Strict):
    """The stages a ``pipeline`` job runs before training (one run per station, shared by its jobs).

    ``history``: the station's SCADA export (CSV/Parquet); None simulates ``days`` [d] of the
    virtual station under today's rules with seed ``sim_seed``. ``ingest``, ``forecast`` and
    ``emulator`` are keyword arguments of :func:`wetwell.data.ingest.ingest`,
    :func:`wetwell.forecast.pipeline.fit_suite` and :func:`wetwell.emulator.fit.fit_emulator`.
    The forecast stage runs when a job of the station has ``forecasts: probabilistic``.
    """

    history: str | None = None
    days: float = Field(60.0, gt=0, description="simulated history when no file is given [d]")
    sim_seed: int = Field(0, ge=0)
    ingest: dict[str, Any] = Field(default_factory=dict)
    forecast: dict[str, Any] = Field(
        default_factory=lambda: {"trials": 0, "episode_folds": 2, "max_rows_gbt": 50_000}
    )
    emulator: dict[str, Any] = Field(default_factory=lambda: {"drift": False})


class MpcJobSpec(_Strict):
    """How an MPC job plans (:class:`wetwell.control.mpc.ModelPredictiveController` on the job's
    emulator, against the job's ``forecasts``; the station file's motor limits apply).

    ``uncertainty``: how the probabilistic rows are used; ``start_cost_kwh``: the price of a
    pump start [kWh]; ``alarm_margin_m``: the planning margin below the alarm level [m] (None:
    one level-grid step, the DP's default); ``replan_every_steps``; ``horizon_steps`` (None: the
    forecast's horizon); ``prices``: plan on the station's tariff (each episode's prices as known
    at each step; the station file needs a ``tariff:``), else on energy.
    """

    uncertainty: Literal["median", "upper", "scenarios"] = "upper"
    start_cost_kwh: float = Field(0.0, ge=0)
    alarm_margin_m: float | None = Field(None, ge=0)
    replan_every_steps: int = Field(1, ge=1)
    horizon_steps: int | None = Field(None, ge=1)
    prices: bool = False


class JobSpec(_Strict):
    """One training + evaluation job before resolution (paths still as written).

    ``source``: ``toy`` — the toy tank of ``wetwell.control.ppo.toy`` (tests, benchmarks);
    ``emulator`` — the learned emulator over an ingest folder ``data`` and a fitted emulator
    folder ``emulator``; ``pipeline`` — history → ingest → forecast fit → emulator fit for the
    ``station``, then as ``emulator``. ``forecasts``: the state variant (DIGEST §6).
    ``station_overrides``: dotted station-file keys replaced for this job (a synthetic fleet
    from one file). ``env_options``: :class:`wetwell.emulator.env.EnvConfig` fields.
    ``controller``: ``ppo`` (train and evaluate a policy) or ``mpc`` (evaluate model-predictive
    control with the settings ``mpc``; needs an emulator: ``source`` emulator or pipeline).
    """

    source: Literal["toy", "emulator", "pipeline"] = "toy"
    station: str | None = None
    station_overrides: dict[str, Any] = Field(default_factory=dict)
    data: str | None = None
    emulator: str | None = None
    forecasts: Literal["none", "probabilistic", "perfect"] = "probabilistic"
    env_options: dict[str, Any] = Field(default_factory=dict)
    pipeline: PipelineSpec = PipelineSpec()
    controller: Literal["ppo", "mpc"] = "ppo"
    mpc: MpcJobSpec = MpcJobSpec()


@dataclass(frozen=True)
class Job:
    """A resolved job: what runs, where its folder is, and how it is labelled in tables.

    ``config``: the fully resolved, JSON-able configuration the id hashes; ``axes``: the keys
    this job sets beyond ``base`` (grid and list), flattened to dotted names; ``ppo``: the
    validated trainer config; ``station``: the validated station (overrides applied).
    """

    job_id: str
    label: str
    config: dict[str, Any]
    axes: dict[str, Any]
    ppo: PPOConfig
    station: Station

    @property
    def source(self) -> str:
        return str(self.config["source"])

    @property
    def controller(self) -> str:
        """``ppo`` or ``mpc`` (:class:`JobSpec`)."""
        return str(self.config.get("controller", "ppo"))

    @property
    def prepare_id(self) -> str | None:
        """Identity of the shared pipeline stages of a ``pipeline`` job (None otherwise)."""
        prep = self.config.get("prepare")
        return None if prep is None else stable_hash(prep)


def _base_only() -> list[dict[str, Any]]:
    return [{}]


class SweepSpec(_Strict):
    """A parsed sweep file (see the module docstring)."""

    name: str = "sweep"
    retries: int = Field(2, ge=0, le=10, description="extra attempts after the first")
    base: dict[str, Any] = Field(default_factory=dict)
    grid: dict[str, list[Any]] = Field(default_factory=dict)
    jobs: list[dict[str, Any]] = Field(default_factory=_base_only)


def stable_hash(obj: Any) -> str:
    """SHA-256 (first :data:`ID_CHARS` hex digits) of ``obj`` as canonical JSON."""
    text = json.dumps(obj, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:ID_CHARS]


def flatten(d: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """``{"reward": {"c1": 1}}`` → ``{"reward.c1": 1}`` (dotted keys pass through)."""
    out: dict[str, Any] = {}
    for key, value in d.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict) and value and key not in ("station_overrides", "env_options"):
            out.update(flatten(value, name + "."))
        else:
            out[name] = value
    return out


def _nest(flat: dict[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in flat.items():
        node = out
        *heads, last = key.split(".")
        for h in heads:
            node = node.setdefault(h, {})
        node[last] = value
    return out


def load_sweep(path: str | Path) -> tuple[SweepSpec, Path]:
    """Read and validate a sweep file; returns the spec and the folder relative paths start from."""
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"{p}: sweep file not found; examples are in stations/sweeps/")
    try:
        data = yaml.safe_load(p.read_text()) or {}
    except yaml.YAMLError as err:
        raise ConfigError(f"{p}: not valid YAML: {err}") from None
    if not isinstance(data, dict):
        raise ConfigError(
            f"{p}: expected a mapping (name, retries, base, grid, jobs), got {type(data).__name__}"
        )
    return parse_sweep(data, str(p)), p.resolve().parent


def parse_sweep(data: dict[str, Any], source: str = "<sweep>") -> SweepSpec:
    """Validate a sweep given as a mapping; ``source`` names it in errors."""
    try:
        spec = SweepSpec.model_validate(data)
    except ValidationError as err:
        lines = [f"{source}: invalid sweep ({err.error_count()} problem(s))"]
        for e in err.errors():
            loc = ".".join(str(x) for x in e["loc"]) or "(top level)"
            lines.append(f"  - {loc} = {e.get('input')!r}: {e['msg']}")
        raise ConfigError("\n".join(lines)) from None
    for key, values in spec.grid.items():
        if not values:
            raise ConfigError(
                f"{source}: grid.{key} is an empty list; give at least one value or drop the key"
            )
    if not spec.jobs:
        raise ConfigError(
            f"{source}: jobs is an empty list; drop it or give at least one entry ({{}} = base only)"
        )
    return spec


def _resolve_path(value: str, root: Path, what: str, source: str) -> Path:
    """A path as written in the sweep: absolute, relative to the sweep file, or a packaged station."""
    p = Path(value).expanduser()
    if p.is_absolute():
        return p
    if (root / p).exists():
        return (root / p).resolve()
    packaged = default_station_path().parent / p
    if what == "station" and packaged.exists():
        return packaged.resolve()
    return (root / p).resolve()  # may not exist yet (an output); checked where it is read


def _file_sha(path: Path, what: str, source: str) -> str:
    if not path.is_file():
        raise ConfigError(f"{source}: {what} {path} not found; paths are relative to the sweep file")
    return hashlib.sha256(path.read_bytes()).hexdigest()


def load_station_with(path: Path, overrides: dict[str, Any], source: str) -> Station:
    data = yaml.safe_load(path.read_text())
    data = {k: v for k, v in data.items() if not str(k).startswith("_")}
    for dotted, value in overrides.items():
        node = data
        *heads, last = dotted.split(".")
        for h in heads:
            if not isinstance(node.get(h), dict):
                raise ConfigError(
                    f"{source}: station_overrides key {dotted!r}: {h!r} is not a section of {path}"
                )
            node = node[h]
        node[last] = value
    return station_from_dict(data, f"{path} with station_overrides {overrides}" if overrides else str(path))


def _axis_label(axes: dict[str, Any]) -> str:
    def short(v: Any) -> str:
        if isinstance(v, str) and ("/" in v or v.endswith((".yaml", ".yml"))):
            return Path(v).stem
        return json.dumps(v) if isinstance(v, dict | list) else str(v)

    return " ".join(f"{k}={short(v)}" for k, v in axes.items()) or "base"


def expand(spec: SweepSpec, root: str | Path, source: str = "<sweep>") -> list[Job]:
    """All jobs of ``spec``, in grid order; paths relative to ``root``. Duplicates are an error."""
    root = Path(root)
    base = flatten(spec.base)
    grid_keys = list(spec.grid)
    points = [dict(zip(grid_keys, combo, strict=True)) for combo in itertools.product(*spec.grid.values())]
    jobs: list[Job] = []
    seen: dict[str, str] = {}
    for point in points:
        for entry in spec.jobs:
            varied = {**flatten(point), **flatten(entry)}
            job = resolve_job({**base, **varied}, varied, root, source)
            if job.job_id in seen and job.controller == "mpc":
                continue  # the same MPC job again, crossed with PPO keys that do not apply to it
            if job.job_id in seen:
                raise ConfigError(
                    f"{source}: jobs {seen[job.job_id]!r} and {job.label!r} resolve to the same configuration "
                    f"(id {job.job_id}); remove the duplicate grid value or list entry"
                )
            seen[job.job_id] = job.label
            jobs.append(job)
    return jobs


def resolve_job(flat: dict[str, Any], axes: dict[str, Any], root: Path, source: str = "<sweep>") -> Job:
    """Validate one job (flat dotted keys) and build its resolved configuration and id."""
    job_part = {k: v for k, v in flat.items() if k.split(".", 1)[0] in JOB_KEYS}
    ppo_part = {k: v for k, v in flat.items() if k.split(".", 1)[0] not in JOB_KEYS}
    try:
        js = JobSpec.model_validate(_nest(job_part))
    except ValidationError as err:
        detail = "; ".join(f"{'.'.join(map(str, e['loc']))}: {e['msg']}" for e in err.errors())
        raise ConfigError(f"{source}: job {_axis_label(axes)!r}: {detail}") from None
    ppo = PPOConfig.validated(ppo_part, f"{source}: job {_axis_label(axes)!r}")

    station_path = (
        _resolve_path(js.station, root, "station", source) if js.station else default_station_path()
    )
    station_sha = _file_sha(station_path, "station file", source)
    station = load_station_with(station_path, js.station_overrides, source)
    config: dict[str, Any] = {
        "source": js.source,
        "station": {"path": str(station_path), "sha256": station_sha, "overrides": js.station_overrides},
        "forecasts": js.forecasts,
        "env_options": js.env_options,
        "ppo": ppo.model_dump(mode="json"),
    }
    if js.controller == "mpc":
        if js.source == "toy":
            raise ConfigError(
                f"{source}: job {_axis_label(axes)!r} has controller 'mpc' on source 'toy'; MPC plans on "
                "a fitted emulator: give source: emulator (data:, emulator:) or source: pipeline"
            )
        if js.mpc.prices and station.tariff is None:
            raise ConfigError(
                f"{source}: job {_axis_label(axes)!r} has mpc.prices: true but station {station.name!r} "
                f"({station_path}) has no tariff:; add one (docs/tariffs.md) or drop mpc.prices"
            )
        # a PPO job's identity is unchanged; an MPC job's holds no PPO settings (they do not apply)
        del config["ppo"], config["env_options"]
        config |= {"controller": "mpc", "mpc": js.mpc.model_dump(mode="json")}
    if js.source == "emulator":
        if js.data is None or js.emulator is None:
            raise ConfigError(
                f"{source}: job {_axis_label(axes)!r} has source 'emulator' but no "
                f"{'data' if js.data is None else 'emulator'} folder; give data: and emulator: (or source: pipeline)"
            )
        config["data"] = str(_resolve_path(js.data, root, "data", source))
        config["emulator"] = str(_resolve_path(js.emulator, root, "emulator", source))
    if js.source == "pipeline":
        pl = js.pipeline.model_dump(mode="json")
        if js.pipeline.history is not None:
            hist = _resolve_path(js.pipeline.history, root, "history", source)
            pl["history"] = str(hist)
            pl["history_sha256"] = _file_sha(hist, "pipeline.history", source)
            pl.pop("days"), pl.pop("sim_seed")  # not used with a recorded history
        # One preparation per station and pipeline settings, shared by all its jobs; the
        # forecast stage runs in it when any of them needs probabilistic forecasts.
        config["prepare"] = {"station": config["station"], "pipeline": pl}
    job_id = stable_hash(config)
    return Job(job_id=job_id, label=_axis_label(axes), config=config, axes=axes, ppo=ppo, station=station)
