"""A fast single-step inference path for the ConvGRU models on a CPU.

It computes exactly what :meth:`DeepTrackingGRU.step` computes (the tests compare them), but:

* tensors are channels-last (NHWC), the layout oneDNN convolves small channel counts fastest in;
* each convolution's per-pixel bias map (static memory) is added *inside* the convolution by
  oneDNN's fused ``conv + add`` post-op (``torch.ops.mkldnn._convolution_pointwise.binary``)
  instead of a separate pass over memory;
* the gate non-linearities run in place, and the update ``h + z (c - h)`` is one ``lerp``.

Where the fused oneDNN operators are missing (another build, a GPU), it falls back
to plain ``F.conv2d`` calls, which is still channels-last and in place.
"""

from __future__ import annotations

import torch
from torch.nn import functional as F

from .models import DeepTrackingGRU


def _has_onednn_fusion() -> bool:
    try:
        op = torch.ops.mkldnn._convolution_pointwise
        return torch.backends.mkldnn.is_available() and hasattr(op, "binary")
    except (AttributeError, RuntimeError):
        return False


class _Conv:
    """One convolution with an optional per-pixel bias map, as fast as this build allows."""

    def __init__(self, conv: torch.nn.Conv2d, bias_map: torch.Tensor | None, fused: bool, dtype: torch.dtype):
        # channels-last weights: the fused operator would otherwise copy them into that layout per call
        self.weight = conv.weight.detach().to(dtype).contiguous(memory_format=torch.channels_last)
        self.bias = conv.bias.detach().to(dtype).contiguous() if conv.bias is not None else None
        self.padding = list(conv.padding)
        self.dilation = list(conv.dilation)
        self.map = bias_map.detach().to(dtype).contiguous(memory_format=torch.channels_last) if bias_map is not None else None
        self.fused = fused

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        if self.fused:
            op = torch.ops.mkldnn._convolution_pointwise
            if self.map is not None:
                return op.binary(x, self.map, self.weight, self.bias, self.padding, [1, 1], self.dilation, 1, "add", None, None, [], None)
            return op(x, self.weight, self.bias, self.padding, [1, 1], self.dilation, 1, "none", [], None)
        y = F.conv2d(x, self.weight, self.bias, padding=self.padding, dilation=self.dilation)
        return y.add_(self.map) if self.map is not None else y


class FastGRUStep:
    """``step(x, state) -> (logits, new_state)`` of a :class:`DeepTrackingGRU`, for inference on a CPU.

    Build it after loading the weights; it reads them once (later changes to the model are not
    seen).  Inputs and states are channels-last float32 tensors; with ``dtype=torch.bfloat16`` the
    weights, maps and convolution inputs are bfloat16 (AMX on recent Intel CPUs) while the state
    and the update stay float32.  Logits are returned as float32.
    """

    def __init__(self, model: DeepTrackingGRU, fused: bool | None = None, dtype: torch.dtype = torch.float32):
        if not isinstance(model, DeepTrackingGRU):
            raise TypeError(f"FastGRUStep runs ConvGRU models; got {type(model).__name__}")
        if dtype not in (torch.float32, torch.bfloat16):
            raise ValueError(f"FastGRUStep runs in float32 or bfloat16; got {dtype}")
        self.dtype = dtype
        self.fused = _has_onednn_fusion() if fused is None else bool(fused)
        self.decode_all = model.spec.decode == "all"
        self.layers = []
        for cell in model.cells:
            self.layers.append(
                (
                    cell.hidden_channels,
                    _Conv(cell.gates, cell.gates_map, self.fused, dtype),
                    _Conv(cell.candidate, cell.candidate_map, self.fused, dtype),
                )
            )
        dec_map = model.decoder_map
        self.decoder = _Conv(model.decoder, dec_map, self.fused, dtype)

    def __call__(self, x: torch.Tensor, state: list[torch.Tensor]) -> tuple[torch.Tensor, list[torch.Tensor]]:
        if self.dtype == torch.bfloat16:
            return self._step_bf16(x, state)
        new = []
        inp = x
        for (C, gates, candidate), h in zip(self.layers, state):
            g = gates(torch.cat([inp, h], dim=1)).sigmoid_()
            z, r = g[:, :C], g[:, C:]
            c = candidate(torch.cat([inp, r * h], dim=1)).tanh_()
            inp = torch.lerp(h, c, z)
            new.append(inp)
        dec = torch.cat(new, dim=1) if self.decode_all else new[-1]
        return self.decoder(dec), new

    def _step_bf16(self, x, state):
        """bf16 convolutions (AMX); the state, tanh and the update stay float32.

        This CPU's bf16 tanh and lerp kernels are slower than float32 ones, and a float32 state
        does not accumulate bf16 rounding over a long stream.
        """
        bf = torch.bfloat16
        new, new_bf = [], []
        inp = x.to(bf)
        for (C, gates, candidate), h in zip(self.layers, state):
            h_bf = h.to(bf)
            g = gates(torch.cat([inp, h_bf], dim=1)).sigmoid_()
            z, r = g[:, :C], g[:, C:]
            c = candidate(torch.cat([inp, r * h_bf], dim=1)).float().tanh_()
            h_new = torch.lerp(h, c, z.float())
            new.append(h_new)
            inp = h_new.to(bf)
            new_bf.append(inp)
        dec = torch.cat(new_bf, dim=1) if self.decode_all else new_bf[-1]
        return self.decoder(dec).float(), new
