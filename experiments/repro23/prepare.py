"""Issue 23: the stages of ``wetwell demo --full`` up to the emulator, into one folder.

    python experiments/repro23/prepare.py --out /tmp/repro23 [--days 365] [--trials 0]

A year of the default station under today's rules (seed 0) → ingest → intake forecasts
(GBT on every training row, as ``--full``; ``--trials`` Optuna trials, ``--full`` uses 8) and
the out-of-fold episode forecasts → the learned emulator. The ablation
(``experiments/repro23/ablation.yaml``) and the diagnosis (``diagnose.py``) read the folder.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from wetwell.config import default_station_path, load_station
from wetwell.data.ingest import ingest
from wetwell.emulator.fit import fit_emulator
from wetwell.forecast.pipeline import fit_suite
from wetwell.station.simulate import simulate_history, write_history


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--days", type=float, default=365.0)
    ap.add_argument("--trials", type=int, default=0)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    st = load_station(default_station_path())
    root: Path = args.out
    root.mkdir(parents=True, exist_ok=True)
    seconds: dict[str, float] = {}
    t = time.perf_counter()
    if not (root / "history.parquet").is_file():
        write_history(simulate_history(st, args.days, seed=args.seed), root / "history.parquet")
    seconds["simulate"] = time.perf_counter() - t
    t = time.perf_counter()
    if not (root / "data" / "episodes.json").is_file():
        ingest(root / "history.parquet", st, root / "data", seed=args.seed, overwrite=True)
    seconds["ingest"] = time.perf_counter() - t
    t = time.perf_counter()
    if not (root / "data" / "forecasts.parquet").is_file():
        fit_suite(
            root / "data",
            root / "forecast",
            trials=args.trials,
            max_rows_gbt=None,
            seed=args.seed,
            progress=print,
        )
    seconds["forecast"] = time.perf_counter() - t
    t = time.perf_counter()
    if not (root / "emulator" / "emulator.json").is_file():
        fit_emulator(root / "data", st, root / "emulator", progress=print)
    seconds["emulator"] = time.perf_counter() - t
    (root / "prepare.json").write_text(
        json.dumps({**vars(args), "out": str(root), "seconds": seconds}, indent=1)
    )
    print(json.dumps(seconds))


if __name__ == "__main__":
    main()
