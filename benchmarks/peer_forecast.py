"""The skforecast side of the forecast comparison; runs in ``.venv-peer`` (skforecast pins pandas<3).

Called by ``bench_forecast.py`` as ``.venv-peer/bin/python benchmarks/peer_forecast.py DIR``.
Reads what our side wrote into ``DIR``:

* ``series.parquet``: ``time_ns`` (epoch ns, UTC), ``inflow_m3h`` [m³/h], the exogenous
  columns named in the spec, computed by our feature code and aligned to each row's own
  time (the calendar of that time, the value 24 h before it), and ``train_weight``: 0 for
  every row whose lags, exogenous values or targets could touch a gap of the record
  (gaps are filled forward in ``inflow_m3h``, as our side fills them at issue time, and
  then weighted out of the fit through skforecast's ``weight_func``: the rows our side
  drops are the rows this side ignores);
* ``spec.json``: ``step_s``, ``lags``, ``steps`` (H), ``quantiles``, ``exog`` (column names),
  ``lgbm_params`` (scikit-learn names), ``fit_rows`` (rows ``[0, fit_rows)`` are in sample),
  ``issues`` (row positions of the out-of-sample issue times), ``configs`` (a label and
  extra LGBMRegressor arguments for each configuration to run);

and writes ``DIR/peer_quantiles_<j>.parquet`` for configuration ``j`` (``issue``, ``lead``,
one ``q…`` column per quantile [m³/h]) and ``DIR/peer_result.json`` (fit and predict
times per configuration, versions).

skforecast is used as its user guide on probabilistic forecasting with quantile regression
shows: one ``ForecasterDirect`` per quantile, each with ``LGBMRegressor(objective="quantile",
alpha=q)``, ``lags`` and ``exog``; ``n_jobs`` left at skforecast's default ("auto"), which
picks its parallelism from the estimator's own ``n_jobs``: LightGBM's default threads (then
skforecast fits steps one after the other) or ``n_jobs=1`` (then skforecast fits steps in
``cpu_count - 1`` joblib workers). In a direct forecaster the exogenous values of step
``k`` are those of the target time, which is what our calendar and 24-h-before features are.
Scoring is done on our side with our metric functions, so both are scored alike.
"""

from __future__ import annotations

import json
import platform
import resource
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd


def _cpu_s() -> float:
    """CPU seconds of this process and its finished children (joblib workers)."""
    own = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def main(folder: Path) -> None:
    import lightgbm
    import skforecast
    from lightgbm import LGBMRegressor
    from skforecast.direct import ForecasterDirect

    spec = json.loads((folder / "spec.json").read_text())
    frame = pd.read_parquet(folder / "series.parquet")
    index = pd.DatetimeIndex(pd.to_datetime(frame["time_ns"].to_numpy(), utc=True))
    index.freq = pd.tseries.frequencies.to_offset(pd.Timedelta(seconds=float(spec["step_s"])))
    y = pd.Series(frame["inflow_m3h"].to_numpy(dtype=float), index=index, name="inflow_m3h")
    exog = pd.DataFrame({c: frame[c].to_numpy(dtype=float) for c in spec["exog"]}, index=index)
    weight = pd.Series(frame["train_weight"].to_numpy(dtype=float), index=index)
    has_gaps = bool((weight == 0).any())

    def weight_func(idx: pd.Index) -> np.ndarray:
        return weight.reindex(idx).fillna(0.0).to_numpy()

    n_fit, lags, steps = int(spec["fit_rows"]), int(spec["lags"]), int(spec["steps"])
    quantiles = [float(q) for q in spec["quantiles"]]

    issues = [int(i) for i in spec["issues"]]
    results = []
    for j, config in enumerate(spec["configs"]):
        t, c = time.perf_counter(), _cpu_s()
        forecasters = []
        for q in quantiles:
            est = LGBMRegressor(
                objective="quantile",
                alpha=q,
                random_state=0,
                verbose=-1,
                **spec["lgbm_params"],
                **config["lgbm"],
            )
            f = ForecasterDirect(
                estimator=est, steps=steps, lags=lags, weight_func=weight_func if has_gaps else None
            )
            f.fit(y=y.iloc[:n_fit], exog=exog.iloc[:n_fit])
            forecasters.append(f)
        fit_s, fit_cpu_s = time.perf_counter() - t, _cpu_s() - c

        # Every scored issue time at once: skforecast's own training matrices of the whole
        # series (create_train_X_y / filter_train_X_y_for_step) fed to each step's estimator.
        # A row of X_train is indexed by the time of its last step's target (issue + steps).
        out = np.empty((len(issues), steps, len(quantiles)))
        for b, f in enumerate(forecasters):
            x_all, y_all = f.create_train_X_y(y=y, exog=exog, suppress_warnings=True)
            pos = y.index.get_indexer(x_all.index) - steps
            at = pd.Index(pos).get_indexer(issues)
            if (at < 0).any():
                raise SystemExit(f"issue rows {np.asarray(issues)[at < 0][:5]} have no training-matrix row")
            for k in range(1, steps + 1):
                x_k, _ = f.filter_train_X_y_for_step(k, x_all, y_all)
                out[:, k - 1, b] = f.estimators_[k].predict(x_k.iloc[at])
        # The documented one-issue-time path on the first issues: its latency, and a check
        # that the batch above gives the same numbers.
        latency = []
        for a, i in enumerate(issues[:100]):
            window = y.iloc[i - lags + 1 : i + 1]
            ahead = exog.iloc[i + 1 : i + 1 + steps]
            t = time.perf_counter()
            one = np.column_stack(
                [f.predict(steps=steps, last_window=window, exog=ahead).to_numpy() for f in forecasters]
            )
            latency.append(time.perf_counter() - t)
            if not np.allclose(one, out[a], rtol=1e-6, atol=1e-6):
                raise SystemExit(f"issue {i}: batch and predict() differ by {np.abs(one - out[a]).max():g}")
        cols = {f"q{q:g}": out[:, :, b].ravel() for b, q in enumerate(quantiles)}
        pd.DataFrame(
            {"issue": np.repeat(issues, steps), "lead": np.tile(np.arange(1, steps + 1), len(issues)), **cols}
        ).to_parquet(folder / f"peer_quantiles_{j}.parquet", index=False)
        ms = 1e3 * np.asarray(latency)
        results.append(
            {
                "label": config["label"],
                "fit_s": fit_s,
                "fit_cpu_s": fit_cpu_s,
                "predict_one_median_ms": float(np.median(ms)),
                "predict_one_p95_ms": float(np.percentile(ms, 95)),
                "n_jobs_skforecast": forecasters[0].n_jobs,
            }
        )
        print(json.dumps(results[-1]), flush=True)
    versions = {
        "python": platform.python_version(),
        "skforecast": skforecast.__version__,
        "lightgbm": lightgbm.__version__,
        "pandas": pd.__version__,
        "numpy": np.__version__,
    }
    report = {"configs": results, "fit_rows": n_fit, "n_issues": len(issues), "versions": versions}
    (folder / "peer_result.json").write_text(json.dumps(report, indent=1))


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit("usage: peer_forecast.py DIR (written by bench_forecast.py)")
    main(Path(sys.argv[1]))
