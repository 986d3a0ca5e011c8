"""The fused training path of the ConvGRU: one autograd node per cell with a hand-written backward.

Why: under plain autograd a ConvGRU cell records about a dozen nodes (two concatenations, the
bias-map additions, sigmoid, chunk, r * h, tanh, the update and, under bf16 autocast, a dtype copy
of every float32 state before each convolution), each of which saves its inputs and runs its own
backward pass over the maps.  Here the forward runs the same arithmetic without recording it and
saves only what the backward needs (the two convolution inputs [x, h] and [x, r h], the gates and
the candidate); the backward is the chain rule written out, two ``convolution_backward`` calls and
a few in-place passes.  The numbers are those of :class:`deeptracking.convgru.ConvGRUCell` (tests
check loss and gradients against it, float32 and bf16, with and without bias maps and the STM).

Precision: the cell computes in its inputs' dtype.  For bf16 training the caller passes bf16
inputs and a bf16 state (so nothing is converted per step) and the weights are cast to bf16 on
the way in (their gradients flow back to the float32 master weights through the cast).  The
reference bf16 path (autocast) keeps the state in float32 and converts it before every
convolution; the fused path keeps it in bf16 throughout a training window.

:func:`gru_step` is the fused counterpart of ``DeepTrackingGRU.step``; :func:`supports` says
whether a model can use it (the ConvGRU stacks; the ``rnn*`` models keep their autograd step).
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F

from .convgru import ConvGRUCell
from .models import first_layer_input


def supports(model: nn.Module) -> bool:
    """True for models whose step is a stack of :class:`ConvGRUCell` (the ``gru*`` architectures)."""
    cells = getattr(model, "cells", None)
    return cells is not None and all(isinstance(c, ConvGRUCell) for c in cells)


class _ConvGRUFunction(torch.autograd.Function):
    """h_t = (1 - z) h + z tanh(W_c * [x, r h] + b_c (+ map)); [z, r] = sigmoid(W_g * [x, h] + b_g (+ map))."""

    @staticmethod
    def forward(ctx, x, h, wg, bg, wc, bc, mg, mc, padding: int, dilation: int):
        cin, C = x.shape[1], h.shape[1]
        xh = torch.cat([x, h], dim=1)
        g = F.conv2d(xh, wg, bg, padding=padding, dilation=dilation)
        if mg is not None:
            g.add_(mg)
        g.sigmoid_()  # g = [z, r]
        z, r = g[:, :C], g[:, C:]
        xrh = torch.empty_like(xh)
        xrh[:, :cin] = x
        torch.mul(r, h, out=xrh[:, cin:])
        c = F.conv2d(xrh, wc, bc, padding=padding, dilation=dilation)
        if mc is not None:
            c.add_(mc)
        c.tanh_()
        h_new = torch.lerp(h, c, z)
        ctx.save_for_backward(xh, xrh, g, c, wg, wc)
        ctx.conv = (padding, dilation, cin, C, mg is not None, mc is not None)
        return h_new

    @staticmethod
    def backward(ctx, dh_new):
        xh, xrh, g, c, wg, wc = ctx.saved_tensors
        padding, dilation, cin, C, has_mg, has_mc = ctx.conv
        h = xh[:, cin:]
        z, r = g[:, :C], g[:, C:]
        dh_new = dh_new.contiguous()
        conv = dict(stride=[1, 1], padding=[padding, padding], dilation=[dilation, dilation],
                    transposed=False, output_padding=[0, 0], groups=1)
        # candidate: dc = dh z (1 - c^2)   (torch's fused tanh/sigmoid backward passes: one read of each map)
        dc = torch.ops.aten.tanh_backward(dh_new * z, c)
        d_xrh, dwc, dbc = torch.ops.aten.convolution_backward(dc, xrh, wc, [C], output_mask=[True, True, True], **conv)
        d_rh = d_xrh[:, cin:]
        # gates: dz = dh (c - h) z (1 - z); dr = d(rh) h r (1 - r)
        dg = torch.empty_like(g)
        torch.sub(c, h, out=dg[:, :C]).mul_(dh_new)
        torch.mul(d_rh, h, out=dg[:, C:])
        dg = torch.ops.aten.sigmoid_backward(dg, g)
        d_xh, dwg, dbg = torch.ops.aten.convolution_backward(dg, xh, wg, [2 * C], output_mask=[True, True, True], **conv)
        # state: direct path (1 - z) dh, through r h, and through the gate convolution
        dh = torch.lerp(dh_new, torch.zeros((), dtype=dh_new.dtype), z)  # (1 - z) dh
        dh.addcmul_(d_rh, r).add_(d_xh[:, cin:])
        dx = d_xh[:, :cin] + d_xrh[:, :cin] if ctx.needs_input_grad[0] else None
        dmg = dg.sum(0, keepdim=True) if has_mg and ctx.needs_input_grad[6] else None
        dmc = dc.sum(0, keepdim=True) if has_mc and ctx.needs_input_grad[7] else None
        return dx, dh, dwg, dbg, dwc, dbc, dmg, dmc, None, None


def cell_forward(cell: ConvGRUCell, x: torch.Tensor, h: torch.Tensor) -> torch.Tensor:
    """``cell(x, h)`` through the fused autograd node, in ``x``'s dtype (``h`` must match it)."""
    if x.dtype != h.dtype:
        raise ValueError(f"the fused ConvGRU step needs input and state of one dtype; got {x.dtype} and {h.dtype}")
    dt = x.dtype

    def cast(p):
        return None if p is None else p.to(dt)

    with torch.autocast(x.device.type, enabled=False):
        return _ConvGRUFunction.apply(
            x, h, cast(cell.gates.weight), cast(cell.gates.bias), cast(cell.candidate.weight), cast(cell.candidate.bias),
            cast(cell.gates_map), cast(cell.candidate_map), cell.gates.padding[0], cell.dilation,
        )


def gru_step(model: nn.Module, x: torch.Tensor, state: list[torch.Tensor]) -> tuple[torch.Tensor, list[torch.Tensor]]:
    """The fused counterpart of ``DeepTrackingGRU.step``: (logits (B, 1, rows, cols), new state)."""
    new, inp = [], first_layer_input(model, x, state)
    for cell, h in zip(model.cells, state):
        inp = cell_forward(cell, inp, h)
        new.append(inp)
    dec = torch.cat(new, dim=1) if model.spec.decode == "all" else new[-1]
    dt = x.dtype
    with torch.autocast(x.device.type, enabled=False):
        y = F.conv2d(dec, model.decoder.weight.to(dt), model.decoder.bias.to(dt))
        if model.decoder_map is not None:
            y = y + model.decoder_map.to(dt)
    return y, new
