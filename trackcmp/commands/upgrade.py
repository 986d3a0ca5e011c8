"""``trackcmp upgrade SEQ...``: bring sequences (e.g. cached simulations) up to the current format."""

from __future__ import annotations

from pathlib import Path
from typing import List

import typer

from ..errors import fail


def upgrade(
    sequences: List[Path] = typer.Argument(..., help="Sequence directories (NAME.tcseq) to upgrade in place."),
    progress: bool = typer.Option(True, "--progress/--no-progress", help="Show a progress bar while regenerating."),
) -> None:
    """Upgrade sequences of an older format version.

    Simulated ones are regenerated from their stored config (gaining visible-surface truth and the
    static map); real ones get the new version.
    """
    from ..upgrade import upgrade_sequence

    for s in sequences:
        try:
            typer.echo(upgrade_sequence(s, progress=progress))
        except (OSError, ValueError) as e:
            fail(e)
