"""A training batch: the windows at a step's starts read into inputs (blanked frames zero), targets
and loss masks (visible cells, scored frames, the predictable space of a moving sensor, the weight of
what moves), and the window's own static structure that tells what moves."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from trackcmp.sequence import OCCUPANCY, VISIBILITY, Sequence

from .config import TrainConfig
from .recurrence import last_shown, schedule
from .stm import chain_egomotion, predictable_mask


@dataclass
class Batch:
    inputs: torch.Tensor  # (B, T, 2, H, W) float, blanked frames zero
    target: torch.Tensor  # (B, T, H, W) float occupancy
    weight: torch.Tensor  # (B, T, H, W) float: loss mask (visible, scored frames, predictable space)
    egomotion: torch.Tensor  # (B, T, 3) float64
    hidden_mask: np.ndarray  # (T,) bool
    visibility: torch.Tensor | None = None  # (B, T, H, W) float: every frame's visible cells (the window's own view)


STATIC_HIT_FRACTION = 0.8  # a cell occupied in this share of the frames that see it is static structure (walls)
STATIC_MIN_SEEN = 3  # frames a cell must be seen in before it can be called static


def static_structure(visibility: torch.Tensor, occupancy: torch.Tensor) -> torch.Tensor:
    """The static structure of each window (walls, what stands still): (B, H, W) bool.

    visibility, occupancy: (B, T, H, W) of a window.  A cell is static when the window's frames see
    it at least STATIC_MIN_SEEN times and find it occupied in at least STATIC_HIT_FRACTION of them
    (the evaluator's kind of rule, :mod:`trackcmp.evaluation.background`, but within one window and
    stricter, since a window is short).  A static sensor's only: a moving sensor's walls move in the
    grid.
    """
    seen = visibility.sum(1)
    hit = occupancy.sum(1)
    return (seen >= STATIC_MIN_SEEN) & (hit >= STATIC_HIT_FRACTION * seen)


def dynamic_cells(visibility: torch.Tensor, occupancy: torch.Tensor) -> torch.Tensor:
    """Occupied cells off the static structure of their own window (:func:`static_structure`):
    (B, T, H, W) bool; something that moves, or stops for a while."""
    return (occupancy > 0) & ~static_structure(visibility, occupancy).unsqueeze(1)


def make_batch(seq: Sequence, starts, cfg: TrainConfig, shown: int, hidden: int, device) -> Batch:
    """Read the windows at ``starts`` and build inputs, targets and loss masks."""
    L = cfg.seq_len
    windows = [seq.window(int(s), L) for s in starts]
    grids = torch.from_numpy(np.stack([w.grids for w in windows])).to(device)  # uint8
    ego = torch.from_numpy(np.stack([w.egomotion for w in windows]))
    show = schedule(L, shown, hidden)
    show_t = torch.from_numpy(show).to(device)
    inputs = grids.float() * show_t.view(1, L, 1, 1, 1)
    vis = grids[:, :, VISIBILITY].float()
    target = grids[:, :, OCCUPANCY].float()
    scored = torch.ones(L, device=device) if cfg.loss_on_shown else (~show_t).float()
    weight = vis * scored.view(1, L, 1, 1)
    if cfg.use_predictable_mask:
        src_index = last_shown(show)
        ego_np = ego.numpy()
        for t in np.flatnonzero(~show):
            s = int(src_index[t])
            T_ts = chain_egomotion(ego_np, s, t)
            src = vis[:, s] if cfg.predictable_space == "visible" else None
            pm = predictable_mask(src, T_ts, seq.geometry, batch=len(windows), device=device)
            weight[:, t] = weight[:, t] * pm.float()
    if cfg.dynamic_weight != 1.0:
        weight = weight * (1.0 + (cfg.dynamic_weight - 1.0) * dynamic_cells(vis, target).float())
    return Batch(inputs, target, weight, ego, ~show, vis)
