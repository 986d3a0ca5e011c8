"""The convolutional gated recurrent unit (ConvGRU) of the DeepTracking family.

One cell maps an input ``x`` (B, C_in, rows, cols) and its own previous state ``h`` (B, C, rows, cols)
to the new state::

    z = sigmoid(W_z * [x, h] + b_z)          update gate
    r = sigmoid(W_r * [x, h] + b_r)          reset gate
    c = tanh(W_c * [x, r . h] + b_c)         candidate, from the input and the reset state
    h_t = (1 - z) . h_{t-1} + z . c

where ``*`` is a 2D convolution with "same" padding (the maps keep their size, so the recurrence can
run forever) and ``.`` the element-wise product.  The two gate convolutions read the same input
and are fused into one convolution with 2 C outputs (channels ``[:C]`` = z, ``[C:]`` = r): one
large convolution is faster than two small ones on a CPU.

With ``grid_shape`` given, every convolution's output also receives a learned per-pixel bias map
(the paper's "static memory"): one (C, rows, cols) map per convolution output channel, initialised
to zero, which ties the cell to that grid size.
"""

from __future__ import annotations

import torch
from torch import nn


def same_padding(kernel_size: int, dilation: int) -> int:
    """Zero padding (cells) that keeps the map size for an odd kernel dilated by ``dilation``."""
    if kernel_size % 2 != 1:
        raise ValueError(f"'same' padding needs an odd kernel size; got {kernel_size}")
    return dilation * (kernel_size - 1) // 2


class ConvGRUCell(nn.Module):
    """One ConvGRU layer.

    in_channels: channels of the input x.
    hidden_channels: feature maps of the state h (C).
    kernel_size: odd kernel edge, cells.
    dilation: spacing of the kernel taps, cells (receptive field of one layer:
        dilation * (kernel_size - 1) + 1 cells).
    grid_shape: (rows, cols) to learn per-pixel bias maps for; None for none.
    """

    def __init__(
        self,
        in_channels: int,
        hidden_channels: int,
        kernel_size: int = 3,
        dilation: int = 1,
        grid_shape: tuple[int, int] | None = None,
    ):
        super().__init__()
        if in_channels < 1 or hidden_channels < 1:
            raise ValueError(f"channel counts must be positive; got {in_channels}, {hidden_channels}")
        pad = same_padding(kernel_size, dilation)
        self.in_channels = in_channels
        self.hidden_channels = hidden_channels
        self.kernel_size = kernel_size
        self.dilation = dilation
        both = in_channels + hidden_channels
        self.gates = nn.Conv2d(both, 2 * hidden_channels, kernel_size, padding=pad, dilation=dilation)
        self.candidate = nn.Conv2d(both, hidden_channels, kernel_size, padding=pad, dilation=dilation)
        if grid_shape is not None:
            rows, cols = grid_shape
            self.gates_map = nn.Parameter(torch.zeros(1, 2 * hidden_channels, rows, cols))
            self.candidate_map = nn.Parameter(torch.zeros(1, hidden_channels, rows, cols))
        else:
            self.gates_map = None
            self.candidate_map = None

    @property
    def receptive_field(self) -> int:
        """Cells one output cell sees of this layer's input, along each axis."""
        return self.dilation * (self.kernel_size - 1) + 1

    def forward(self, x: torch.Tensor, h: torch.Tensor) -> torch.Tensor:
        g = self.gates(torch.cat([x, h], dim=1))
        if self.gates_map is not None:
            g = g + self.gates_map
        z, r = torch.sigmoid(g).chunk(2, dim=1)
        c = self.candidate(torch.cat([x, r * h], dim=1))
        if self.candidate_map is not None:
            c = c + self.candidate_map
        c = torch.tanh(c)
        # (1 - z) h + z c = h + z (c - h): one fused kernel.
        # (under bf16 autocast the gates come out in bf16 while the state stays float32)
        return torch.lerp(h, c.to(h.dtype), z.to(h.dtype))

