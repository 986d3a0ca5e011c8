"""Validation during training: loss and F1 (threshold 0.5) on the blanked frames of fixed validation
windows, pooled and per horizon, and on a static sensor's dynamic cells too."""

from __future__ import annotations

import math

import numpy as np
import torch

from trackcmp.metrics import batch_confusion, f1_from_counts
from trackcmp.sequence import Sequence

from .batches import make_batch, static_structure
from .config import TrainConfig
from .loss import masked_bce
from .recurrence import Unrolled, last_shown


@torch.no_grad()
def evaluate(net: Unrolled, seq: Sequence, starts, cfg: TrainConfig, shown: int, hidden: int, device,
             static_sensor: bool = False) -> dict:
    """Validation loss and F1 (threshold 0.5) on the blanked frames, pooled and per horizon.

    static_sensor: also score the *dynamic* cells, the evaluator's headline within a window: the
    visible cells off the window's static structure (:func:`static_structure`), free ones included.
    Walls and open space outnumber what moves a hundredfold, so the pooled F1 can stand still while
    the model still learns to carry moving objects; this shows it (``val_f1_dynamic`` pooled over the
    blanked frames, ``val_f1_dynamic_last`` at the last; left out where no cell is dynamic)."""
    net.eval()
    loss_sum, n = 0.0, 0
    counts = np.zeros((hidden, 4), np.int64)
    counts_dyn = np.zeros((hidden, 4), np.int64)
    # F1 is scored on blanked frames only, on their visible (and predictable) cells.
    eval_cfg = TrainConfig.from_dict({**cfg.to_dict(), "loss_on_shown": False, "dynamic_weight": 1.0})
    for i in range(0, len(starts), cfg.batch):
        b = make_batch(seq, starts[i : i + cfg.batch], eval_cfg, shown, hidden, device)
        with torch.autocast(device.type, dtype=torch.bfloat16, enabled=cfg.bf16):
            logits = net(b.inputs, b.egomotion)
        loss_sum += float(masked_bce(logits, b.target, b.weight).sum())
        n += logits.shape[0]
        prob = torch.sigmoid(logits.float()).cpu().numpy()
        target = b.target.cpu().numpy()
        mask = b.weight.cpu().numpy()
        off_static = (~static_structure(b.visibility, b.target)).cpu().numpy()[:, None] if static_sensor else None
        run = np.arange(len(b.hidden_mask)) - last_shown(~b.hidden_mask)  # 1, 2, ... within a blanked run
        for t in np.flatnonzero(b.hidden_mask):
            c = batch_confusion(prob[:, t], target[:, t], mask[:, t]).sum(0)
            counts[run[t] - 1] += c
            if off_static is not None:
                counts_dyn[run[t] - 1] += batch_confusion(prob[:, t], target[:, t], mask[:, t] * off_static[:, 0]).sum(0)
    net.train()
    f1_h = f1_from_counts(counts)
    out = {
        "val_loss": loss_sum / max(n, 1),
        "val_f1": float(f1_from_counts(counts.sum(0))),
        "val_f1_last": float(f1_h[-1]),
        "val_f1_horizon": [float(v) for v in f1_h],
    }
    if static_sensor:
        pooled, last = float(f1_from_counts(counts_dyn.sum(0))), float(f1_from_counts(counts_dyn[-1]))
        out.update({k: v for k, v in (("val_f1_dynamic", pooled), ("val_f1_dynamic_last", last)) if not math.isnan(v)})
    return out
