"""A run's record on disk: ``metrics.csv`` (one row per validation or checkpoint) and the
``curves.png`` drawn from it."""

from __future__ import annotations

import csv
from pathlib import Path

from trackcmp.atomic import atomic_path, save_figure

CSV_FIELDS = ["step", "train_loss", "val_loss", "val_f1", "val_f1_last", "val_f1_dynamic", "val_f1_dynamic_last", "lr",
              "frames_per_s", "elapsed_s"]


def write_csv(path: Path, history: list[dict]) -> None:
    with atomic_path(path) as tmp, open(tmp, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=CSV_FIELDS, extrasaction="ignore")
        w.writeheader()
        for row in history:
            w.writerow({k: row.get(k, "") for k in CSV_FIELDS})


def plot_curves(csv_path, out_png) -> Path:
    """Training loss and validation F1 against optimiser steps, from ``metrics.csv``, as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = list(csv.DictReader(open(csv_path)))
    if not rows:
        raise ValueError(f"{csv_path} holds no metrics yet")
    step = [int(r["step"]) for r in rows]
    loss = [float(r["train_loss"]) for r in rows]
    vr = [(int(r["step"]), float(r["val_loss"]), float(r["val_f1"])) for r in rows if r.get("val_f1")]
    dyn = [(int(r["step"]), float(r["val_f1_dynamic"])) for r in rows if r.get("val_f1_dynamic")]
    fig, ax = plt.subplots(1, 2, figsize=(9, 3.2))
    ax[0].plot(step, loss, label="train")
    if vr:
        ax[0].plot([v[0] for v in vr], [v[1] for v in vr], label="validation")
        ax[1].plot([v[0] for v in vr], [v[2] for v in vr], color="C2", label="all visible cells")
    if dyn:
        ax[1].plot([v[0] for v in dyn], [v[1] for v in dyn], color="C3", label="dynamic cells")
        ax[1].legend()
    ax[0].set(xlabel="step", ylabel="masked BCE", title="loss")
    ax[0].legend()
    ax[1].set(xlabel="step", ylabel="F1 (blanked frames)", title="validation F1", ylim=(0, 1))
    fig.tight_layout()
    return save_figure(fig, out_png, dpi=120)
