"""Quantile regressors for one lead time, behind one protocol (DIGEST §3).

Each regressor maps a feature matrix ``X`` ``(n, n_features)`` to quantile forecasts
``(n, n_quantiles)`` [m³/h], one column per nominal proportion, sorted so they never
cross. The direct strategy (:mod:`wetwell.forecast.forecaster`) holds one per lead.

=============== ============================================================ =========
kind            model                                                        features
=============== ============================================================ =========
gbt             LightGBM, quantile loss, one booster per quantile            any
lqr             linear quantile regression (statsmodels ``QuantReg``)        any
cond_by_hour    LQR on hour-of-day indicators only = the sample quantile of  ``hour``
                the target per hour of the target time (the LQR solution
                with one dummy per hour and no other regressor)
persistence     ``W(t + k) = W(t)`` for every quantile (a point forecast)    ``lag1``
auto            per lead, the GBT, the LQR or their mean, whichever scored   any
                best on the calibration window (:class:`Blend`); the GBT
                from either start, with or without the rain forecast
=============== ============================================================ =========

State is saved without pickles: LightGBM boosters as text, coefficients as JSON.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Protocol

import lightgbm as lgb
import numpy as np
import numpy.typing as npt

from wetwell.errors import ModelError
from wetwell.forecast.metrics import rearrange

FloatArray = npt.NDArray[np.float64]

KINDS = ("gbt", "lqr", "cond_by_hour", "persistence", "auto")

# Candidate GBT weights of the per-lead choice: the LQR alone, their mean, the GBT alone.
BLEND_WEIGHTS = (0.0, 0.5, 1.0)
# Rows of the LQR member of a blend: statsmodels IRLS on more rows costs time, not skill.
LQR_MAX_ROWS = 20_000

# Defaults chosen for speed on a year of 2-min data on 2 cores; tuning replaces them.
GBT_DEFAULTS: dict[str, Any] = {
    "learning_rate": 0.12,
    "num_leaves": 15,
    "min_data_in_leaf": 500,
    "feature_fraction": 0.9,
    "lambda_l2": 5.0,
    "n_estimators": 120,
}

# Seed offset between the bags of a GBT (params["n_bags"] > 1): bag b trains with seed + b * this.
BAG_SEED_STEP = 7919


def bag_mean(raw: FloatArray, n_quantiles: int) -> FloatArray:
    """The mean over bags of raw booster outputs ``(n, n_bags * n_quantiles)``, bag-major.

    Returns ``(n, n_quantiles)``. The pinball loss is convex in the forecast, so on any rows
    the mean's CRPS is at most the members' mean CRPS (it removes part of the seed's luck).
    """
    n_bags = raw.shape[1] // n_quantiles
    if n_bags == 1:
        return raw
    return np.asarray(raw.reshape(raw.shape[0], n_bags, n_quantiles).mean(axis=1), dtype=float)


# Binning of a lead's training Dataset, shared by its quantiles' boosters (changing any of
# these between two training calls would make LightGBM re-bin the data).
DATASET_PARAMS: dict[str, Any] = {"max_bin": 127, "feature_pre_filter": False, "verbose": -1}


def qlabel(tau: float) -> str:
    """Column name of a quantile: ``0.25 -> "q0.25"``."""
    return f"q{tau:.2f}" if round(tau * 100) == tau * 100 else f"q{tau:g}"


class QuantileRegressor(Protocol):
    """One lead time, all quantiles."""

    quantiles: tuple[float, ...]

    def fit(self, x: FloatArray, y: FloatArray) -> None: ...

    def predict(self, x: FloatArray) -> FloatArray:
        """``(n, n_quantiles)`` [m³/h], ascending along the last axis."""
        ...

    def save(self, folder: Path, prefix: str) -> dict[str, Any]:
        """Write the state under ``folder``; return what the manifest must hold to load it."""
        ...


class Persistence:
    """The last known value for every quantile; input column ``lag1``."""

    def __init__(self, quantiles: Sequence[float]) -> None:
        self.quantiles = tuple(quantiles)

    def fit(self, x: FloatArray, y: FloatArray) -> None:
        return None

    def predict(self, x: FloatArray) -> FloatArray:
        return np.repeat(np.asarray(x[:, :1], dtype=float), len(self.quantiles), axis=1)

    def save(self, folder: Path, prefix: str) -> dict[str, Any]:
        return {}

    @classmethod
    def load(cls, quantiles: Sequence[float], folder: Path, state: dict[str, Any]) -> Persistence:
        return cls(quantiles)


class CondByHour:
    """Sample quantiles of the target per integer hour of the target time; input ``hour`` [h]."""

    def __init__(self, quantiles: Sequence[float], table: FloatArray | None = None) -> None:
        self.quantiles = tuple(quantiles)
        self.table = table  # (24, n_quantiles)

    def fit(self, x: FloatArray, y: FloatArray) -> None:
        hour = np.floor(x[:, 0]).astype(int) % 24
        table = np.empty((24, len(self.quantiles)))
        for h in range(24):
            sel = y[hour == h]
            if sel.size == 0:
                raise ModelError(f"cond_by_hour: no training rows at hour {h}; fit on at least one full day")
            # inverted_cdf: a minimiser of the pinball loss, as the LQR solution is (no interpolation)
            table[h] = np.quantile(sel, self.quantiles, method="inverted_cdf")
        self.table = table

    def predict(self, x: FloatArray) -> FloatArray:
        if self.table is None:
            raise ModelError("cond_by_hour: predict before fit")
        return rearrange(self.table[np.floor(x[:, 0]).astype(int) % 24])

    def save(self, folder: Path, prefix: str) -> dict[str, Any]:
        assert self.table is not None
        return {"table_m3h": self.table.round(6).tolist()}

    @classmethod
    def load(cls, quantiles: Sequence[float], folder: Path, state: dict[str, Any]) -> CondByHour:
        return cls(quantiles, np.asarray(state["table_m3h"], dtype=float))


class LinearQuantile:
    """Linear quantile regression with an intercept, one fit per quantile (statsmodels).

    The IRLS solver stops when no coefficient (of standardised features, so in [m³/h])
    moves by more than ``p_tol_m3h``; 1e-3 m³/h is far below any score's resolution and
    needs a fraction of the iterations of statsmodels' default 1e-6.
    """

    def __init__(
        self,
        quantiles: Sequence[float],
        coef: FloatArray | None = None,
        max_iter: int = 2000,
        p_tol_m3h: float = 1e-3,
    ) -> None:
        self.quantiles = tuple(quantiles)
        self.coef = coef  # (n_quantiles, 1 + n_features), intercept first
        self.max_iter = max_iter
        self.p_tol_m3h = p_tol_m3h
        self.not_converged = 0

    def fit(self, x: FloatArray, y: FloatArray) -> None:
        from statsmodels.regression.quantile_regression import QuantReg
        from statsmodels.tools.sm_exceptions import IterationLimitWarning

        # Standardise so the IRLS solver converges on features of very different scales.
        mu, sd = x.mean(axis=0), x.std(axis=0)
        sd = np.where(sd > 0, sd, 1.0)
        design = np.column_stack([np.ones(len(x)), (x - mu) / sd])
        coef = np.empty((len(self.quantiles), design.shape[1]))
        for a, tau in enumerate(self.quantiles):
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always", IterationLimitWarning)
                warnings.simplefilter("ignore", RuntimeWarning)
                res = QuantReg(y, design).fit(q=tau, max_iter=self.max_iter, p_tol=self.p_tol_m3h)
            self.not_converged += sum(isinstance(w.message, IterationLimitWarning) for w in caught)
            beta = np.asarray(res.params, dtype=float)
            # Back to raw feature units: intercept' = b0 - Σ b_j μ_j / σ_j, slope' = b_j / σ_j.
            slope = beta[1:] / sd
            coef[a] = np.concatenate([[beta[0] - np.sum(slope * mu)], slope])
        self.coef = coef

    def predict(self, x: FloatArray) -> FloatArray:
        if self.coef is None:
            raise ModelError("lqr: predict before fit")
        return rearrange(self.coef[:, 0][None, :] + x @ self.coef[:, 1:].T)

    def save(self, folder: Path, prefix: str) -> dict[str, Any]:
        assert self.coef is not None
        return {"coef": self.coef.tolist(), "not_converged": self.not_converged}

    @classmethod
    def load(cls, quantiles: Sequence[float], folder: Path, state: dict[str, Any]) -> LinearQuantile:
        return cls(quantiles, np.asarray(state["coef"], dtype=float))


class GradientBoosted:
    """LightGBM with the quantile (pinball) loss, one booster per quantile.

    Boosting starts from a linear least-squares fit of the target on the same features
    (LightGBM's ``init_score``) instead of a constant: the trees learn the quantiles of
    what the linear model leaves. Shifting by a known value maps quantiles to quantiles,
    so nothing is lost; piecewise-constant trees then need not rebuild the level from
    bins of the lags (without it they trail LQR at short leads). ``base`` holds the
    intercept and slopes ``(1 + n_features,)``.

    Training uses one LightGBM thread per booster (``n_jobs`` is the thread count of
    ``predict`` only); :class:`~wetwell.forecast.forecaster.Forecaster` fits leads in
    parallel instead.
    """

    def __init__(
        self,
        quantiles: Sequence[float],
        params: dict[str, Any] | None = None,
        n_jobs: int = 1,
        seed: int = 0,
        boosters: list[lgb.Booster] | None = None,
        base: FloatArray | None = None,
        linear_base: bool = True,
        muted: Sequence[int] = (),
    ) -> None:
        self.quantiles = tuple(quantiles)
        self.params = {**GBT_DEFAULTS, **(params or {})}
        self.n_jobs = n_jobs
        self.seed = seed
        self.boosters = boosters or []
        self.base = base
        # False: boost from zero (LightGBM's own start, the τ-quantile of y), base all zeros
        self.linear_base = linear_base
        # Design columns this model does not read: zeroed for the fit, so no tree splits on
        # them (a constant column has one bin) and their base slope is 0; the design keeps
        # its layout, so every predict path (the packed trees included) serves it unchanged.
        self.muted = tuple(int(j) for j in muted)

    def _offset(self, x: FloatArray) -> FloatArray:
        """The linear base [m³/h] for rows ``x``."""
        if self.base is None:
            raise ModelError("gbt: predict before fit")
        return np.asarray(self.base[0] + x @ self.base[1:], dtype=float)

    @property
    def n_bags(self) -> int:
        """Members averaged per quantile (``params["n_bags"]``, default 1), each with its own seed."""
        return int(self.params.get("n_bags", 1))

    def _lgb_params(self, tau: float, bag: int = 0) -> dict[str, Any]:
        p = {k: v for k, v in self.params.items() if k not in ("n_estimators", "n_bags")}
        return {
            **p,
            **DATASET_PARAMS,
            "objective": "quantile",
            "alpha": tau,
            # One thread per booster: parallelism comes from fitting leads side by side
            # (Forecaster.fit), which has no OpenMP barriers to stall on a shared machine.
            "num_threads": 1,
            # Fixed layout (no per-fit timing test): row-wise measured 12 % less CPU than
            # col-wise on a year of 2-min rows, 9 features, one thread.
            "force_row_wise": True,
            # bag 0 keeps the model's own seed, so one bag is the model of before
            "seed": self.seed + BAG_SEED_STEP * bag,
        }

    def fit(self, x: FloatArray, y: FloatArray) -> None:
        if self.muted:
            x = x.copy()
            x[:, list(self.muted)] = 0.0
        design = np.column_stack([np.ones(len(x)), x])
        if self.linear_base:
            self.base = np.asarray(np.linalg.lstsq(design, y, rcond=None)[0], dtype=np.float64)
            self.base[[1 + j for j in self.muted]] = 0.0  # lstsq's min-norm answer for a zero column
        else:
            self.base = np.zeros(design.shape[1])
        # One binned Dataset serves every quantile of this lead: its parameters equal the
        # dataset keys of every training call, so LightGBM never re-bins it.
        data = lgb.Dataset(x, y - self._offset(x), free_raw_data=False, params=dict(DATASET_PARAMS))
        data.construct()
        rounds = int(self.params["n_estimators"])
        # bag-major: bag 0's quantiles, then bag 1's, … (the fast path reads this order)
        self.boosters = [
            lgb.train(self._lgb_params(tau, bag), data, num_boost_round=rounds)
            for bag in range(self.n_bags)
            for tau in self.quantiles
        ]

    def predict(self, x: FloatArray) -> FloatArray:
        if not self.boosters:
            raise ModelError("gbt: predict before fit")
        q = np.column_stack([b.predict(x, num_threads=self.n_jobs) for b in self.boosters])
        q = bag_mean(q, len(self.quantiles))
        return rearrange(q + self._offset(x)[:, None])

    def save(self, folder: Path, prefix: str) -> dict[str, Any]:
        files = []
        taus = [(bag, tau) for bag in range(self.n_bags) for tau in self.quantiles]  # the boosters' order
        for (bag, tau), b in zip(taus, self.boosters, strict=True):
            name = f"{prefix}_{qlabel(tau)}.txt" if bag == 0 else f"{prefix}_bag{bag}_{qlabel(tau)}.txt"
            b.save_model(str(folder / name))
            files.append(name)
        assert self.base is not None
        return {"files": files, "base": self.base.tolist(), "muted": list(self.muted)}

    @classmethod
    def load(
        cls, quantiles: Sequence[float], folder: Path, state: dict[str, Any], params: dict[str, Any]
    ) -> GradientBoosted:
        boosters = []
        for name in state["files"]:
            path = folder / name
            if not path.is_file():
                raise ModelError(f"{path}: booster file missing; refit with `wetwell forecast fit`")
            boosters.append(lgb.Booster(model_file=str(path)))
        base = np.asarray(state["base"], dtype=float)
        n_q = len(tuple(quantiles))
        if len(boosters) % n_q:
            raise ModelError(
                f"{folder}: {len(boosters)} booster files for {n_q} quantiles (expected a multiple); "
                "refit with `wetwell forecast fit`"
            )
        # the bag count is what was saved (files), whatever the manifest's params say
        params = {**params, "n_bags": len(boosters) // n_q}
        # saved before the rain choice: no "muted" (every column read)
        return cls(quantiles, params, boosters=boosters, base=base, muted=state.get("muted", ()))


class Blend:
    """``w · GBT + (1 − w) · LQR`` quantile by quantile, ``w`` in :data:`BLEND_WEIGHTS`.

    Every candidate is fitted: the LQR and two GBTs, one boosting from the linear
    least-squares base and one from LightGBM's own start (``flat``, no base): on hourly
    intake with a strong daily cycle the linear base cost 4-10 % CRPS at leads of 2-24 h,
    on 2-min data it helps at short leads (``docs/forecast.md``). With ``rain_fc_col`` (the
    design column of the rain forecast) the start the window prefers also gets a GBT that
    does not read it (:meth:`add_muted`, :attr:`GradientBoosted.muted`): a forecast of the
    next minutes can add more noise than the gauge's last hours leave to explain. Only the
    preferred start gets one: a muted GBT per start doubled the candidates' cost, and the
    start is a choice about the daily cycle, not about rain. :meth:`Forecaster.fit` picks
    the GBT and ``w`` per lead on its calibration window (the candidates fitted on every
    k-th row of a long history, ``choice_rows``) and :meth:`choose` drops what is not used, so a lead that
    chose the LQR costs no tree evaluation; the kept GBT, whichever it is, is :attr:`gbt` (a
    flat one has a base of zeros, a muted one a zero slope, so it saves, loads and serves
    like any). The LQR reads every column. The mean of two sorted quantile vectors is
    sorted, so no rearrangement is needed beyond each member's own.
    """

    STARTS = ("linear", "flat")

    def __init__(
        self,
        quantiles: Sequence[float],
        params: dict[str, Any] | None = None,
        n_jobs: int = 1,
        seed: int = 0,
        gbt: GradientBoosted | None = None,
        lqr: LinearQuantile | None = None,
        weight_gbt: float = 1.0,
        rain_fc_col: int | None = None,
    ) -> None:
        self.quantiles = tuple(quantiles)
        self.lqr = lqr if lqr is not None else LinearQuantile(quantiles)
        # The GBT candidates before the choice, by (start, reads the rain forecast); a loaded
        # blend has chosen and has none.
        self.trees: dict[tuple[str, bool], GradientBoosted] = {}
        self.params, self.n_jobs, self.seed = params, n_jobs, seed
        self.rain_fc_col = None if rain_fc_col is None else int(rain_fc_col)
        if gbt is None:
            for start in self.STARTS:
                self.trees[(start, True)] = self._tree(start, muted=())
        self.gbt = gbt if gbt is not None else self.trees[("linear", True)]
        self.weight_gbt = float(weight_gbt)

    def _tree(self, start: str, muted: tuple[int, ...]) -> GradientBoosted:
        return GradientBoosted(
            self.quantiles,
            self.params,
            n_jobs=self.n_jobs,
            seed=self.seed,
            linear_base=start == "linear",
            muted=muted,
        )

    def add_muted(self, start: str) -> GradientBoosted:
        """A candidate GBT of ``start`` that does not read the rain forecast (unfitted; :meth:`fit_new`)."""
        if self.rain_fc_col is None or not self.trees:
            raise ModelError(
                "auto: a GBT without the rain forecast needs rain_fc among the features, before the choice"
            )
        tree = self.trees[(start, False)] = self._tree(start, muted=(self.rain_fc_col,))
        return tree

    def fit_new(self, x: FloatArray, y: FloatArray) -> None:
        """Fit the candidates added since :meth:`fit` (:meth:`add_muted`); the fitted ones stay."""
        for tree in self.trees.values():
            if not tree.boosters:
                tree.fit(x, y)

    def fit(self, x: FloatArray, y: FloatArray) -> None:
        """Fit every member still in the blend (all candidates before :meth:`choose`)."""
        if self.trees:
            for tree in self.trees.values():
                tree.fit(x, y)
        elif self.weight_gbt > 0.0:
            self.gbt.fit(x, y)
        if self.weight_gbt < 1.0 or self.trees:
            sel = np.arange(len(x))
            if sel.size > LQR_MAX_ROWS:  # a seeded, time-ordered subsample
                sel = np.sort(np.random.default_rng(self.seed).choice(sel, size=LQR_MAX_ROWS, replace=False))
            self.lqr.fit(x[sel], y[sel])

    def candidates(
        self, x: FloatArray, known: dict[tuple[str, bool], FloatArray] | None = None
    ) -> dict[tuple[str, bool, float], FloatArray]:
        """Quantiles ``(n, n_quantiles)`` of every (GBT start, reads rain_fc, weight) choice on rows ``x``.

        Keys ``("linear" | "flat", rain_fc, w)``; the LQR alone (w = 0) appears once, as
        ``("linear", True, 0)``. ``known``: GBT quantiles already predicted on these rows, by
        (start, reads rain_fc), not predicted again (filled with the ones predicted here).
        """
        lq = self.lqr.predict(x)
        out: dict[tuple[str, bool, float], FloatArray] = {}
        known = {} if known is None else known
        for key, tree in self.trees.items():
            if key not in known:
                known[key] = tree.predict(x)
            g, (start, rain) = known[key], key
            for w in BLEND_WEIGHTS:
                if w > 0.0 or (start, rain) == ("linear", True):
                    out[(start, rain, w)] = self.mix(g, lq, w)
        return out

    def choose(self, start: str, weight_gbt: float, rain_fc: bool = True) -> None:
        """Keep the GBT of ``start`` (``"linear"`` or ``"flat"``, reading the rain forecast or
        not) at ``weight_gbt``; drop the rest."""
        if (start, rain_fc) not in self.trees:
            raise ModelError(
                f"auto: no GBT candidate {start!r} (rain_fc {rain_fc}) was fitted; have {sorted(self.trees)}"
            )
        self.gbt = self.trees[(start, rain_fc)]
        self.trees = {}
        self.weight_gbt = float(weight_gbt)
        self.prune()

    def members(self, x: FloatArray) -> tuple[FloatArray | None, FloatArray | None]:
        """Each member's quantiles ``(n, n_quantiles)``, None for a pruned member."""
        g = self.gbt.predict(x) if self.gbt.boosters else None
        lq = self.lqr.predict(x) if self.lqr.coef is not None else None
        return g, lq

    @staticmethod
    def mix(g: FloatArray | None, lq: FloatArray | None, w: float) -> FloatArray:
        if w >= 1.0 or lq is None:
            assert g is not None
            return g
        if w <= 0.0 or g is None:
            return lq
        return w * g + (1.0 - w) * lq

    def predict(self, x: FloatArray) -> FloatArray:
        g, lq = self.members(x)
        return self.mix(g, lq, self.weight_gbt)

    def prune(self) -> None:
        """Drop the member a weight of 0 or 1 never reads."""
        if self.weight_gbt >= 1.0:
            self.lqr = LinearQuantile(self.quantiles)
        elif self.weight_gbt <= 0.0:
            self.gbt = GradientBoosted(self.quantiles, self.gbt.params)

    def save(self, folder: Path, prefix: str) -> dict[str, Any]:
        return {
            "weight_gbt": self.weight_gbt,
            "gbt": self.gbt.save(folder, prefix) if self.gbt.boosters else None,
            "lqr": self.lqr.save(folder, prefix) if self.lqr.coef is not None else None,
        }

    @classmethod
    def load(
        cls, quantiles: Sequence[float], folder: Path, state: dict[str, Any], params: dict[str, Any]
    ) -> Blend:
        g = GradientBoosted.load(quantiles, folder, state["gbt"], params) if state["gbt"] else None
        lq = LinearQuantile.load(quantiles, folder, state["lqr"]) if state["lqr"] else None
        b = cls(quantiles, params, gbt=g, lqr=lq, weight_gbt=float(state["weight_gbt"]))
        b.trees = {}  # a saved blend has chosen
        return b


def make_regressor(
    kind: str,
    quantiles: Sequence[float],
    params: dict[str, Any] | None,
    n_jobs: int,
    seed: int,
    rain_fc_col: int | None = None,
) -> QuantileRegressor:
    """A fresh, unfitted regressor of ``kind`` (``rain_fc_col``: ``auto``'s rain-forecast column)."""
    if kind == "gbt":
        return GradientBoosted(quantiles, params, n_jobs=n_jobs, seed=seed)
    if kind == "lqr":
        return LinearQuantile(quantiles)
    if kind == "cond_by_hour":
        return CondByHour(quantiles)
    if kind == "persistence":
        return Persistence(quantiles)
    if kind == "auto":
        return Blend(quantiles, params, n_jobs=n_jobs, seed=seed, rain_fc_col=rain_fc_col)
    raise ModelError(f"unknown model kind {kind!r}; choose one of {', '.join(KINDS)}")


def load_regressor(
    kind: str, quantiles: Sequence[float], folder: Path, state: dict[str, Any], params: dict[str, Any]
) -> QuantileRegressor:
    """A fitted regressor from its manifest entry and files."""
    if kind == "gbt":
        return GradientBoosted.load(quantiles, folder, state, params)
    if kind == "lqr":
        return LinearQuantile.load(quantiles, folder, state)
    if kind == "cond_by_hour":
        return CondByHour.load(quantiles, folder, state)
    if kind == "persistence":
        return Persistence.load(quantiles, folder, state)
    if kind == "auto":
        return Blend.load(quantiles, folder, state, params)
    raise ModelError(
        f"{folder}: unknown model kind {kind!r} in the manifest; expected one of {', '.join(KINDS)}"
    )
