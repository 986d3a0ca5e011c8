"""The online DeepTracking filter: a trained network as a :class:`trackcmp.tracker.Tracker`.

``step(frame, egomotion)`` feeds one observation (a (2, rows, cols) grid, channels
``[visibility, occupancy]``, or ``None`` for a blanked frame) and returns the predicted unoccluded
occupancy P(y_t | x_1:t) of the current sensor frame as (rows, cols) float32 probabilities.  With
the spatial transformer the egomotion T_{t,t-1} (dx m, dy m, dyaw rad) is required on every step
after the first.  ``predict_windows`` runs many windows at once (the batched mode for fast
evaluation); it gives the same numbers as stepping each window alone.

Inference runs under ``torch.inference_mode`` with channels-last tensors; on a CPU the ConvGRU
models step through :class:`deeptracking.fast.FastGRUStep` (fused oneDNN convolutions).
``bf16=True`` runs in bfloat16: in ``step`` bf16 convolutions with a float32 state (on a CPU with
AVX512-BF16 the whole step in the C kernels of ``gru_bf16.c``, about half the float32 step's time),
bf16 autocast in ``predict_windows``; the spatial transformer always samples in float32.  Where the
hardware has no native bf16 the filter runs in float32 and says so; ``bf16="auto"`` (the commands'
default) picks bf16 exactly where it is native, silently (:func:`deeptracking.accel.resolve_precision`).
"""

from __future__ import annotations

import numpy as np
import torch

from trackcmp.geometry import GridGeometry
from trackcmp.tracker import check_frame

from .accel import resolve_precision
from .checkpoint import load_checkpoint, model_from_checkpoint, training_summary
from .fast import FastGRUStep
from .models import init_state
from .recurrence import Unrolled
from .stm import check_egomotion, warp_state


class DeepTrackingFilter:
    """A trained DeepTracking network run as an online filter.

    model: a network of :mod:`deeptracking.models`; geometry: the grid it was trained on;
    stm: warp the state with the egomotion before each update; bf16: bfloat16 convolutions (True,
    False, or "auto" / "on" / "off").
    """

    name = "deeptracking"

    def __init__(self, model: torch.nn.Module, geometry: GridGeometry, stm: bool = False, *, device="cpu",
                 bf16: bool | str = False, name: str | None = None):
        if tuple(model.grid_shape) != geometry.shape:
            raise ValueError(f"model is built for {model.grid_shape} grids; geometry is {geometry.shape}")
        self.device = torch.device(device)
        self.memory_format = torch.channels_last
        self.model = model.to(self.device).eval().to(memory_format=self.memory_format)
        for p in self.model.parameters():
            p.requires_grad_(False)
        self.geometry = geometry
        self.stm = bool(stm)
        self.bf16 = resolve_precision(bf16, self.device, what="the filter")  # float32 where bf16 is only emulated
        self.name = name or f"{model.spec.name}{'+stm' if stm else ''}"
        self._state: list[torch.Tensor] | None = None
        self._x = torch.zeros(1, 2, *geometry.shape, device=self.device).contiguous(memory_format=self.memory_format)
        self._blank = torch.zeros(1, 2, *geometry.shape)  # a blanked frame's input, for the C-kernel path
        # On a CPU the ConvGRU models step through the fused oneDNN path (same numbers, faster), where it runs them.
        self._fast = None
        if self.device.type == "cpu" and FastGRUStep.supports(self.model):
            self._fast = FastGRUStep(self.model, dtype=torch.bfloat16 if self.bf16 else torch.float32)
        self._state_dtype = torch.float32  # the state stays float32 on every path

    @classmethod
    def from_checkpoint(cls, path, *, device="cpu", bf16: bool | str = False) -> "DeepTrackingFilter":
        data = load_checkpoint(path, map_location="cpu")
        model, geometry, stm = model_from_checkpoint(data)
        from pathlib import Path

        f = cls(model, geometry, stm, device=device, bf16=bf16, name=Path(data["path"]).stem)
        f.checkpoint_info = {k: data.get(k) for k in ("architecture", "stm", "geometry", "step", "config", "data", "code", "schedule")}
        f.training_summary = training_summary(data)
        return f

    def _check_geometry(self, geometry: GridGeometry) -> None:
        if not isinstance(geometry, GridGeometry):
            raise TypeError(f"geometry must be a trackcmp GridGeometry; got {type(geometry).__name__}")
        if geometry != self.geometry:
            raise ValueError(
                f"this {self.name} model was trained on a grid of {self.geometry.describe()}; "
                f"it cannot run on {geometry.describe()}; to make a recording's grid fit it, convert the recording "
                f"with {self.geometry.fit_hint()}"
            )

    def reset(self, geometry: GridGeometry | None = None) -> None:
        if geometry is not None:
            self._check_geometry(geometry)
        self._state = None

    @torch.inference_mode()
    def step(self, frame, egomotion=None) -> np.ndarray:
        first = self._state is None
        if first:
            self._state = init_state(self.model, 1, device=self.device, dtype=self._state_dtype, memory_format=self.memory_format)
        elif self.stm:
            if egomotion is None:
                raise ValueError(f"{self.name} uses the spatial transformer: give the egomotion T_{{t,t-1}} (dx m, dy m, dyaw rad) on every step")
            self._state = warp_state(self._state, check_egomotion(egomotion, 1), self.geometry)
        x = None if frame is None else torch.from_numpy(np.ascontiguousarray(check_frame(frame, self.geometry.shape), dtype=np.float32))[None]
        if self._fast is not None and self._fast.kernels is not None:
            # the C kernels copy the frame (any layout) straight into the step's input buffers
            logits, self._state = self._fast(self._blank if x is None else x, self._state)
            return torch.sigmoid(logits)[0, 0].numpy()
        if x is None:
            self._x.zero_()
        else:
            self._x.copy_(x)
        if self._fast is not None:
            logits, self._state = self._fast(self._x, self._state)
        else:
            with torch.autocast(self.device.type, dtype=torch.bfloat16, enabled=self.bf16):
                logits, state = self.model.step(self._x, self._state)
            self._state = [s.float() for s in state] if self.bf16 else state
        return torch.sigmoid(logits.float())[0, 0].cpu().numpy()

    @torch.inference_mode()
    def predict_windows(self, grids, shown, egomotion=None, batch_size: int = 16) -> np.ndarray:
        """Probabilities (B, L, rows, cols) float32 for B windows at once.

        grids: (B, L, 2, rows, cols) observations; shown: (L,) bool, or an int n (first n frames shown,
        the rest blanked); egomotion: (B, L, 3) T_{t,t-1} per frame (required with the STM).
        """
        g = np.asarray(grids)
        if g.ndim != 5 or g.shape[2:] != (2,) + self.geometry.shape:
            raise ValueError(f"grids of shape (B, L, 2, {self.geometry.rows}, {self.geometry.cols}) expected; got {g.shape}")
        B, L = g.shape[:2]
        if np.isscalar(shown):
            show = np.arange(L) < int(shown)
        else:
            show = np.asarray(shown, dtype=bool)
            if show.shape != (L,):
                raise ValueError(f"shown must be an int or (L,) = ({L},) bools; got shape {show.shape}")
        if g.dtype.kind == "f" and not np.all(np.isfinite(g)):
            raise ValueError("grids hold NaN or infinite values")
        if self.stm:
            if egomotion is None:
                raise ValueError(f"{self.name} uses the spatial transformer: give egomotion of shape (B, L, 3)")
            ego = np.asarray(egomotion, dtype=np.float64)
            if ego.shape != (B, L, 3) or not np.all(np.isfinite(ego)):
                raise ValueError(f"egomotion must be finite with shape ({B}, {L}, 3); got {ego.shape}")
        net = Unrolled(self.model, self.geometry, self.stm)
        out = np.empty((B, L) + self.geometry.shape, np.float32)
        mask = torch.from_numpy(show).view(1, L, 1, 1, 1)
        for i in range(0, B, batch_size):
            x = torch.from_numpy(np.ascontiguousarray(g[i : i + batch_size], dtype=np.float32)) * mask
            e = torch.from_numpy(ego[i : i + batch_size]) if self.stm else None
            with torch.autocast(self.device.type, dtype=torch.bfloat16, enabled=self.bf16):
                logits = net(x.to(self.device), e)
            out[i : i + batch_size] = torch.sigmoid(logits.float()).cpu().numpy()
        return out


def load_tracker(path, device="cpu", bf16: bool | str = False) -> DeepTrackingFilter:
    """The online tracker of a checkpoint file (or a training directory holding best.pt / last.pt)."""
    return DeepTrackingFilter.from_checkpoint(path, device=device, bf16=bf16)
