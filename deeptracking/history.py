"""A training run's history (the rows of metrics.csv / a checkpoint's ``history``): which validation is
the best, the one ``best.pt`` holds: the higher F1, a tie going to the lower loss.

Training (:mod:`deeptracking.train`) keeps ``best.pt`` by this rule, and a checkpoint's summary
(:mod:`deeptracking.checkpoint`) names the best validation by it.
"""

from __future__ import annotations

import math


def better_validation(score: tuple[float, float], best: tuple[float, float]) -> bool:
    """Whether a validation (F1, loss) beats the best so far: a higher F1, or the same F1 at a lower loss.
    The tie matters early in a run, while nothing is predicted above 0.5 yet (F1 0 at every validation):
    the best checkpoint is then the one nearest to predicting, not the first validation."""
    f1, loss = score
    loss = math.inf if loss is None or math.isnan(loss) else loss
    return f1 > best[0] or (f1 == best[0] and loss < best[1])


def validation_score(row: dict) -> tuple[float, float]:
    """(F1, loss) of a validation row of a run's history (a row without a loss: loss inf)."""
    return row["val_f1"], row.get("val_loss", math.inf)


def best_validation(history: list[dict]) -> dict | None:
    """The best validation row of a run's history by :func:`better_validation` (the first of equals;
    rows with a NaN F1 left out), or None when there is none."""
    best_row, best = None, (-1.0, math.inf)
    for h in history:
        if "val_f1" in h and not math.isnan(h["val_f1"]) and better_validation(validation_score(h), best):
            best_row, best = h, validation_score(h)
    return best_row
