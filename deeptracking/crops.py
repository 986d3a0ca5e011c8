"""Random crops of training windows, for the architectures without per-pixel memory.

Why: a ConvGRU stack without bias maps is translation-equivariant (every weight is shared over
the grid), so a window cut to a ``size`` x ``size`` crop is itself a valid, smaller training
world: the same window everywhere in the crop, zero padding at its edge as at the grid's.  More,
smaller windows per batch give more independent samples per second for the same cells computed.
The bias-map architectures learn one value per cell of the full grid and cannot be cropped (their
maps would be trained out of place); they keep the full grid (:func:`check_croppable` refuses).

Honest loss: a cell near a crop edge that is not the grid's own edge has lost the context beyond
that edge (what walks in from outside the crop), which the full grid would see.  The loss
therefore scores only cells at least ``margin`` cells inside such an edge; edges that are the
grid's keep all their cells (the full grid has the same zero padding there).  One step of the
dilated stack sees 15 x 15 cells (7 each side), so the default margin is 8.  Throughput with crops
counts only the scored cells.

The crop is the same for every frame of a window (the scene moves through it, as through the
grid) and drawn per window from the training sampler, so runs resume exactly.
"""

from __future__ import annotations

import numpy as np
import torch

DEFAULT_MARGIN = 8  # cells: one step's receptive radius of the dilated stack (7) + 1


def check_croppable(arch_spec, grid_shape: tuple[int, int] | None, size: int, margin: int, stm: bool) -> None:
    """Raise ValueError (one line, saying what to do) when crops of ``size`` cannot train this model
    (``grid_shape`` None: check all but the fit to the grid)."""
    if arch_spec.static_bias:
        raise ValueError(
            f"{arch_spec.name} has per-pixel bias maps tied to the whole grid, so it cannot be trained on crops; "
            "train it on the full grid (drop --crop)"
        )
    if stm:
        raise ValueError("crops are not supported with the spatial transformer (it warps whole grids about the sensor); drop --crop or --stm")
    if size < 1 or margin < 0:
        raise ValueError(f"the crop size must be positive and its margin non-negative; got {size} / {margin}")
    if grid_shape is None:
        return
    rows, cols = grid_shape
    if size > min(rows, cols):
        raise ValueError(f"a crop of {size} cells does not fit the {rows} x {cols} grid")
    if size < min(rows, cols) and size <= 2 * margin:
        raise ValueError(f"a crop of {size} cells with a {margin}-cell margin scores no cell; use a crop larger than {2 * margin}")


def draw_offsets(rng: np.random.Generator, count: int, grid_shape: tuple[int, int], size: int) -> np.ndarray:
    """(count, 2) top-left (row, col) corners of crops, uniform over the grid."""
    rows, cols = grid_shape
    return np.stack([rng.integers(0, rows - size + 1, size=count), rng.integers(0, cols - size + 1, size=count)], axis=1)


def margin_mask(offset: tuple[int, int], size: int, grid_shape: tuple[int, int], margin: int) -> np.ndarray:
    """(size, size) bool: True on the cells of the crop at ``offset`` that the loss scores.

    Cells closer than ``margin`` to a crop edge that lies inside the grid are left out; along an
    edge that is the grid's own edge every cell is kept.
    """
    rows, cols = grid_shape
    r0, c0 = int(offset[0]), int(offset[1])
    keep = np.ones((size, size), bool)
    if r0 > 0:
        keep[:margin] = False
    if r0 + size < rows:
        keep[size - margin :] = False
    if c0 > 0:
        keep[:, :margin] = False
    if c0 + size < cols:
        keep[:, size - margin :] = False
    return keep


def crop_batch(batch, offsets: np.ndarray, size: int, margin: int):
    """The batch cut to ``size`` x ``size`` crops at ``offsets`` (one per window), its loss weight
    zero on each crop's margin.  Returns a batch of the same type."""
    from dataclasses import replace

    grid_shape = tuple(batch.target.shape[-2:])
    if len(offsets) != batch.target.shape[0]:
        raise ValueError(f"{len(offsets)} crop offsets for a batch of {batch.target.shape[0]} windows")
    ins, tgt, wts, vis = [], [], [], []
    for i, (r0, c0) in enumerate(offsets):
        r0, c0 = int(r0), int(c0)
        rs, cs = slice(r0, r0 + size), slice(c0, c0 + size)
        keep = torch.from_numpy(margin_mask((r0, c0), size, grid_shape, margin)).to(batch.weight.device)
        ins.append(batch.inputs[i, :, :, rs, cs])
        tgt.append(batch.target[i, :, rs, cs])
        wts.append(batch.weight[i, :, rs, cs] * keep)
        if getattr(batch, "visibility", None) is not None:  # every frame's view (the loss's static structure)
            vis.append(batch.visibility[i, :, rs, cs])
    extra = {"visibility": torch.stack(vis)} if vis else {}
    return replace(batch, inputs=torch.stack(ins), target=torch.stack(tgt), weight=torch.stack(wts), **extra)


def scored_fraction(size: int, grid_shape: tuple[int, int], margin: int, offsets: np.ndarray) -> float:
    """Mean fraction of a full grid's cells that the crops at ``offsets`` score (for throughput)."""
    rows, cols = grid_shape
    return float(np.mean([margin_mask(o, size, grid_shape, margin).sum() for o in offsets])) / (rows * cols)
