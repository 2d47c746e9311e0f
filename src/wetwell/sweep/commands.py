"""CLI: ``wetwell sweep --config SWEEP.yaml --out DIR [--address auto | ray://HOST:PORT]``."""

from __future__ import annotations

import json
from pathlib import Path

import typer

from wetwell.errors import WetwellError


def register(app: typer.Typer) -> None:
    """Add ``sweep`` to ``app``."""

    @app.command("sweep")
    def sweep_cmd(
        config: Path = typer.Option(..., "--config", help="sweep file (YAML; examples in stations/sweeps/)"),
        out: Path = typer.Option(..., "--out", help="sweep folder: jobs/, results.csv/md, failures.json"),
        address: str | None = typer.Option(
            None, "--address", help="Ray cluster: auto or ray://HOST:PORT; none = a local Ray on this machine"
        ),
        num_cpus: int | None = typer.Option(
            None, "--num-cpus", help="local Ray only: CPUs (default: all cores)"
        ),
        reference: Path | None = typer.Option(
            None,
            "--reference",
            help="REPORT_DIR/evaluation.json: rules and optimum markers on the Pareto plot",
        ),
        progress: bool = typer.Option(True, "--progress/--no-progress"),
    ) -> None:
        """Train and evaluate a grid of jobs (stations × seeds × rewards × any key) as Ray tasks."""
        from wetwell.sweep.plots import pareto_figure
        from wetwell.sweep.runner import run_sweep
        from wetwell.sweep.spec import load_sweep

        try:
            spec, root = load_sweep(config)
            outcome = run_sweep(
                spec, root, out, address=address, num_cpus=num_cpus, progress=progress, source=str(config)
            )
            figures = []
            stations = sorted({r["station"] for r in outcome.results.values()})
            for name in stations:
                rewards = {(r["c1"], r["c2"]) for r in outcome.results.values() if r["station"] == name}
                if len(rewards) > 1:
                    png, _ = pareto_figure(out / "results.csv", reference, out / f"pareto_{name}.png", name)
                    figures.append(str(png))
        except WetwellError as err:
            typer.echo(f"error: {err}", err=True)
            raise typer.Exit(2) from None
        summary = {
            "out": str(out),
            "jobs": len(outcome.jobs),
            "done": len(outcome.results),
            "skipped": outcome.skipped,
            "failed": len(outcome.failures),
            "wall_s": round(outcome.wall_s, 1),
            "results": str(out / "results.md"),
            "pareto": figures,
        }
        typer.echo(json.dumps(summary))
        if outcome.failures:
            for f in outcome.failures:
                first = str(f.get("error", "")).splitlines()[0][:200] if f.get("error") else ""
                typer.echo(
                    f"failed: {f['label']} ({f['job_id']}) after {f.get('attempts')} attempt(s): {first}",
                    err=True,
                )
            raise typer.Exit(1)
