"""``trackcmp report``: Markdown and self-contained HTML from one or more results files."""

from __future__ import annotations

from pathlib import Path

import typer

from ..errors import fail
from .options import EMBED_FIGURES


def report(
    results: list[Path] = typer.Argument(..., help="Results JSON files written by `trackcmp evaluate` or `compare`."),
    out: Path = typer.Option(..., "--out", "-o", help="Directory for report.md, report.html and figures/."),
    title: str = typer.Option(None, help="Title of the report."),
    gif: bool = typer.Option(True, help="Render an animated GIF of one example window."),
    embed_figures: bool = EMBED_FIGURES,
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace an earlier report (report.md, report.html, figures/) in --out."),
) -> None:
    """Write report.md and report.html (figures embedded, or linked) comparing every tracker in the results."""
    from ..outputs import REPORT, check_files_output
    from ..report import write_report

    check_files_output(out, REPORT, inputs=results, overwrite=overwrite)
    try:
        paths = write_report(results, out, title=title, gif=gif, embed_figures=embed_figures)
    except (OSError, ValueError) as e:
        fail(e)
    typer.echo(f"report: {paths['markdown']}\n        {paths['html']}")
