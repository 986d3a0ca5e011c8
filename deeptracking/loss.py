"""The training loss: the masked binary cross-entropy of each window (summed over cells and frames,
divided by a constant, so that a batch split over ranks gives the same gradient), an optional
soft-F1 term on the blanked frames, and the decoder's start at the occupancy prior."""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import distributed as dist
from torch.nn import functional as F

from .batches import Batch, static_structure
from .config import TrainConfig


def training_loss(net, b: Batch, cfg: TrainConfig) -> torch.Tensor:
    """The mean masked BCE of one training batch (the forward of a training step).  Under bf16 the
    inputs, and so the state, are bf16: no float32 state converted before every convolution."""
    inputs = b.inputs.to(torch.bfloat16) if cfg.bf16 else b.inputs
    with torch.autocast(b.inputs.device.type, dtype=torch.bfloat16, enabled=cfg.bf16):
        logits = net(inputs, b.egomotion)
    loss = masked_bce(logits, b.target, b.weight).mean()
    if cfg.f1_weight > 0:
        weight = b.weight
        if cfg.f1_cells == "dynamic":  # what moves: off the window's own static structure
            weight = weight * ~static_structure(b.visibility, b.target).unsqueeze(1)
        f1 = soft_f1(logits, b.target, weight, b.hidden_mask, per_frame=cfg.f1_pool == "frame")
        loss = loss + cfg.f1_weight * (1.0 - f1).mean()
    return loss


PRIOR_RANGE = (1e-3, 0.5)  # the occupied share the decoder bias is started at is clipped to this


def init_output_prior(model: torch.nn.Module, b: Batch, distributed: bool = False) -> dict | None:
    """Set ``model``'s decoder bias to the logit of the occupied share of batch ``b``'s scored cells
    (the cells of positive loss weight; over all ranks' shares when distributed) and return what was
    set, or None (and change nothing) when the batch scores no cell.  See TrainConfig.prior_init."""
    scored = b.weight > 0
    sums = torch.stack([(b.target * scored).sum(), scored.sum()]).double()
    if distributed:
        dist.all_reduce(sums)
    occupied, cells = (float(v) for v in sums)
    if cells <= 0:
        return None
    share = occupied / cells
    p = min(max(share, PRIOR_RANGE[0]), PRIOR_RANGE[1])
    bias = math.log(p / (1.0 - p))
    with torch.no_grad():
        model.decoder.bias.fill_(bias)
    return {"occupied_share": share, "decoder_bias": bias, "cells": int(cells)}


def masked_bce(logits: torch.Tensor, target: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
    """Per-sequence loss (B,): sum of weight x BCE over frames and cells / (frames x cells)."""
    bce = F.binary_cross_entropy_with_logits(logits.float(), target, reduction="none")
    return (bce * weight).flatten(1).sum(1) / float(logits[0].numel())


def soft_f1(logits: torch.Tensor, target: torch.Tensor, weight: torch.Tensor, hidden_mask,
            per_frame: bool = False) -> torch.Tensor:
    """Per-sequence soft F1 (B,) of the blanked frames (``hidden_mask``, (T,) bool) on the cells of
    positive ``weight``: 2 sum(p y) / (sum(p) + sum(y)), with p the predicted probabilities; 1 where a
    window has nothing occupied and predicts nothing (the F1 the evaluator gives an empty frame).
    ``per_frame``: the mean over the blanked frames of each frame's own soft F1 instead."""
    hidden = torch.as_tensor(np.asarray(hidden_mask), device=logits.device)
    m = ((weight > 0) & hidden.view(1, -1, 1, 1)).float()
    p = torch.sigmoid(logits.float()) * m
    y = target * m
    eps = 1e-6  # an empty window (or frame) scores (0 + eps) / (0 + eps) = 1
    tp = (p * y).flatten(2).sum(2)  # (B, T), zero on the shown frames (m)
    total = p.flatten(2).sum(2) + y.flatten(2).sum(2)
    if per_frame:
        return ((2.0 * tp + eps) / (total + eps))[:, hidden].mean(1)
    return (2.0 * tp.sum(1) + eps) / (total.sum(1) + eps)
