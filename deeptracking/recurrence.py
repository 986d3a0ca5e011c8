"""Running a model over a window of frames: the blanking schedule and the unrolled recurrence.

The schedule of the paper: with 0-based frame index t within a window, frame t is *shown* when
``t mod (shown + hidden) < shown`` and *blanked* (all-zero input, the network must predict it)
otherwise.  The static-sensor default is 10 shown / 10 hidden over 40 frames (two cycles at 8 Hz),
the moving-sensor default 5 / 5 at 10 Hz.
"""

from __future__ import annotations

import warnings

import numpy as np
import torch
from torch import nn

from trackcmp.geometry import GridGeometry

from . import fused as fused_mod
from .accel import CompiledStep
from .models import init_state
from .stm import warp_state


def schedule(length: int, shown: int, hidden: int) -> np.ndarray:
    """(length,) bool: True where frame t of a window is shown to the network."""
    if shown < 1 or hidden < 0:
        raise ValueError(f"a schedule needs shown >= 1 and hidden >= 0 frames; got {shown} / {hidden}")
    if length < 1:
        raise ValueError(f"a window needs at least one frame; got {length}")
    t = np.arange(length)
    return (t % (shown + hidden)) < shown


def last_shown(shown_mask: np.ndarray) -> np.ndarray:
    """For each frame, the index of the latest shown frame at or before it (-1 if none)."""
    idx = np.where(shown_mask, np.arange(len(shown_mask)), -1)
    return np.maximum.accumulate(idx)


class Unrolled(nn.Module):
    """A DeepTracking model run over whole windows, for training and batched evaluation.

    forward(inputs, egomotion) -> logits (B, T, rows, cols), where inputs (B, T, 2, rows, cols) are
    already blanked (zeros where hidden) and egomotion (B, T, 3) holds T_{t,t-1} per frame
    (needed only with ``stm``; frame 0's is unused since h_0 = 0).  The state takes the inputs'
    dtype (bf16 inputs: a bf16 state) and size: a model without bias maps also runs on crops
    smaller than its grid (:mod:`deeptracking.crops`; not with the STM, whose warp is the grid's).

    fused: step ConvGRU models through :mod:`deeptracking.fused` (one autograd node per cell, same
        numbers); other models, or ``fused=False``, use the model's own step.  Where the fused
        step fails (an operator this CPU or torch build lacks), a RuntimeWarning says why and the
        model's own step takes over for the rest of the run.
    compiled: run training forwards through the model's step compiled by ``torch.compile``
        (:class:`deeptracking.accel.CompiledStep`; same numbers within float rounding, falls back to
        the eager step with a message where compilation fails).  Not together with ``fused``.
    """

    def __init__(self, model: nn.Module, geometry: GridGeometry, stm: bool = False, fused: bool = False,
                 compiled: bool = False):
        super().__init__()
        if tuple(model.grid_shape) != geometry.shape:
            raise ValueError(f"model is built for {model.grid_shape} grids; geometry is {geometry.shape}")
        self.model = model
        self.geometry = geometry
        self.stm = bool(stm)
        if fused and compiled:
            raise ValueError("choose the fused step or the compiled step, not both")
        self.fused = bool(fused) and fused_mod.supports(model)
        self.compiled = CompiledStep(model) if compiled else None

    def forward(self, inputs: torch.Tensor, egomotion: torch.Tensor | None = None) -> torch.Tensor:
        B, T = inputs.shape[:2]
        if self.stm and egomotion is None:
            raise ValueError("a model with the spatial transformer needs the egomotion of every frame")
        ego = egomotion.detach().cpu().numpy() if self.stm else None
        shape = tuple(inputs.shape[-2:])
        if self.stm and shape != self.geometry.shape:
            raise ValueError(f"the spatial transformer warps whole {self.geometry.shape} grids; got inputs of {shape}")
        prepared, fmt = None, torch.contiguous_format
        if self.fused:  # the weights in the inputs' dtype, once per window; the maps in the layout that suits them
            prepared = fused_mod.prepare(self.model, inputs.dtype)
            fmt = prepared.memory_format
            if fmt == torch.channels_last:  # each frame a channels-last view
                inputs = inputs.permute(0, 1, 3, 4, 2).contiguous().permute(0, 1, 4, 2, 3)
        state = init_state(self.model, B, device=inputs.device, dtype=inputs.dtype, shape=shape, memory_format=fmt)
        outputs = []
        for t in range(T):
            if self.stm and t > 0:
                state = warp_state(state, ego[:, t], self.geometry)
            y, state = self._step(inputs[:, t], state, prepared)
            outputs.append(y[:, 0])
        return torch.stack(outputs, dim=1)

    def _step(self, x, state, prepared=None):
        if self.compiled is not None:
            return self.compiled(x, state)
        if not self.fused:
            return self.model.step(x, state)
        try:
            return fused_mod.gru_step(self.model, x, state, prepared)
        except RuntimeError as e:  # e.g. an operator this CPU or torch build lacks for the dtype
            warnings.warn(f"the fused ConvGRU step failed ({str(e).splitlines()[0]}); training goes on with the reference autograd path",
                          RuntimeWarning, stacklevel=3)
            self.fused = False
            return self.model.step(x, state)
