"""The fused training path of the ConvGRU: a hand-written backward, one autograd node per cell (float32)
or per frame (bf16 with the C kernels).

Why: under plain autograd a ConvGRU cell records about a dozen nodes (two concatenations, the
bias-map additions, sigmoid, chunk, r * h, tanh, the update and, under bf16 autocast, a dtype copy
of every float32 state before each convolution), each of which saves its inputs and runs its own
backward pass over the maps.  Here the forward runs the same arithmetic without recording it and
saves only what the backward needs (the two convolution inputs [x, h] and [x, r h], the gates and
the candidate); the backward is the chain rule written out, two ``convolution_backward`` calls and
a few in-place passes.  The numbers are those of :class:`deeptracking.convgru.ConvGRUCell` (tests
check loss and gradients against it, float32 and bf16, with and without bias maps and the STM).

Precision: the cell computes in its inputs' dtype.  For bf16 training the caller passes bf16
inputs and a bf16 state (so nothing is converted per step).  The float32 master weights are cast
to bf16 once per window (:func:`prepare`: once per optimiser step in training, since they change
only at ``opt.step()``), not once per frame; each frame's node returns its weight gradients in
float32, so that autograd sums a window's frames into the master gradients in float32.

bf16 layout and kernels (issue 41; 2026-12-25, AVX512-BF16 without AMX).  On NCHW bf16 maps
oneDNN runs its blocked ``jit_bf16`` convolutions and reorders every map into and out of the
blocked layout around each call (126 reorders for two frames of 4 x 101 x 101 windows, more time
than the convolutions); on channels-last maps and weights it runs ``brg_conv_fwd`` and
``brg_conv_bwd`` (backward data; backward weights stays ``jit_bf16``, on the channels-last maps
directly) with only the small weights reordered, 1.6x faster over forward and backward.  On
channels-last maps, though, the gate halves z and r are strided channel slices on which torch's
elementwise operations are slow, and autograd's accumulation of a state's three gradients (the
next frame, the layer above, the decoder) costs a copy and an addition each.  So in bf16 on the
CPU each frame of the whole stack and its decoder is one node (:class:`_FrameFunction`) whose
elementwise work is five C passes a cell (:mod:`deeptracking.trainkernels`), the three gradients
meeting in the first backward pass, and the first layer's backward-data convolutions read only
its state's channels.  Where the kernels cannot be built (or off the CPU) the bf16 path keeps NCHW
and the per-cell node :class:`_ConvGRUFunction` with torch operations, as float32 does (the
arithmetic of :class:`deeptracking.convgru.ConvGRUCell` either way).

:func:`gru_step` is the fused counterpart of ``DeepTrackingGRU.step``; :func:`supports` says
whether a model can use it (the ConvGRU stacks; the ``rnn*`` models keep their autograd step).
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import nn
from torch.nn import functional as F

from . import trainkernels
from .convgru import ConvGRUCell
from .models import first_layer_input


def supports(model: nn.Module) -> bool:
    """True for models whose step is a stack of :class:`ConvGRUCell` (the ``gru*`` architectures)."""
    cells = getattr(model, "cells", None)
    return cells is not None and all(isinstance(c, ConvGRUCell) for c in cells)


_CL = torch.channels_last


def _conv_args(padding: int, dilation: int) -> dict:
    return dict(stride=[1, 1], padding=[padding, padding], dilation=[dilation, dilation],
                transposed=False, output_padding=[0, 0], groups=1)


def _ptr(t: torch.Tensor | None) -> int | None:
    return None if t is None else t.data_ptr()


def _evenly_cl(t: torch.Tensor) -> torch.Tensor:
    """``t`` as an evenly spaced channels-last view (a copy only where it is not one already)."""
    try:
        trainkernels.pixel_stride(t)
        return t
    except ValueError:
        return t.contiguous(memory_format=_CL)


class _ConvGRUFunction(torch.autograd.Function):
    """h_t = (1 - z) h + z tanh(W_c * [x, r h] + b_c (+ map)); [z, r] = sigmoid(W_g * [x, h] + b_g (+ map)).

    The differentiable arguments are the master parameters (float32 in bf16 training: gradients
    are returned in their dtype); the forward computes with ``work``, their copies in the inputs'
    dtype (:func:`prepare`).  Torch operations on any layout: the path of float32, and of bf16
    where the kernels of :class:`_FrameFunction` cannot be built."""

    @staticmethod
    def forward(ctx, x, h, wg, bg, wc, bc, mg, mc, work, padding: int, dilation: int):
        wg_, bg_, wc_, bc_, mg_, mc_ = work
        cin, C = x.shape[1], h.shape[1]
        xh = torch.cat([x, h], dim=1)
        g = F.conv2d(xh, wg_, bg_, padding=padding, dilation=dilation)
        if mg_ is not None:
            g.add_(mg_)
        g.sigmoid_()  # g = [z, r]
        r = g[:, C:]
        xrh = torch.empty_like(xh)
        xrh[:, :cin] = x
        torch.mul(r, h, out=xrh[:, cin:])
        c = F.conv2d(xrh, wc_, bc_, padding=padding, dilation=dilation)
        if mc_ is not None:
            c.add_(mc_)
        c.tanh_()
        h_new = torch.lerp(h, c, g[:, :C])
        ctx.save_for_backward(xh, xrh, g, c)
        ctx.work = (wg_, wc_)
        ctx.conv = (padding, dilation, cin, C, mg is not None, mc is not None)
        ctx.master_dtypes = tuple(None if p is None else p.dtype for p in (wg, bg, wc, bc, mg, mc))
        return h_new

    @staticmethod
    def backward(ctx, dh_new):
        xh, xrh, g, c = ctx.saved_tensors
        wg, wc = ctx.work
        padding, dilation, cin, C, has_mg, has_mc = ctx.conv
        conv = _conv_args(padding, dilation)
        need_dx = ctx.needs_input_grad[0]
        h = xh[:, cin:]
        z, r = g[:, :C], g[:, C:]
        dh_new = dh_new.contiguous()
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
        dx = d_xh[:, :cin] + d_xrh[:, :cin] if need_dx else None
        dmg = dg.sum(0, keepdim=True, dtype=torch.float32) if has_mg and ctx.needs_input_grad[6] else None
        dmc = dc.sum(0, keepdim=True, dtype=torch.float32) if has_mc and ctx.needs_input_grad[7] else None
        grads = [dwg, dbg, dwc, dbc, dmg, dmc]
        grads = [None if gr is None or dt is None else gr.to(dt) for gr, dt in zip(grads, ctx.master_dtypes)]
        return (dx, dh, *grads, None, None, None)


class _FrameFunction(torch.autograd.Function):
    """One frame of the whole ConvGRU stack and its decoder as one autograd node, bf16 on
    channels-last maps, its elementwise work in the C kernels of :mod:`deeptracking.trainkernels`.

    apply(prepared, x, h_1 .. h_L, masters...) -> (logits, h_1' .. h_L'): x the first layer's input,
    h_l the states, masters the model's parameters (``_masters``; their gradients return in their
    own dtype, float32).  Inside one node the gradients between the layers and from the decoder
    meet in the kernels' first backward pass instead of in autograd's accumulations (which on
    channel slices of channels-last maps cost a copy and an addition each), and the first layer's
    input gradient, not needed where the input is data, is not computed (its backward-data
    convolutions read only the state's channels)."""

    @staticmethod
    def forward(ctx, prep, x, *rest):
        L = len(prep.cells)
        hs, masters = rest[:L], rest[L:]
        lib = prep.lib
        B, _, H, W = x.shape
        n, hw = B * H * W, H * W
        decode_all = prep.decode_all
        total = sum(h.shape[1] for h in hs)
        dec = torch.empty((B, total, H, W), dtype=x.dtype, memory_format=_CL) if decode_all else None
        saved, new, inp, off = [], [], x, 0
        hs = list(hs)
        for l, ((wg, bg, wc, bc, mg, mc), (padding, dilation), h) in enumerate(zip(prep.cells, prep.conv, hs)):
            cin, C = inp.shape[1], h.shape[1]
            xh = _evenly_cl(torch.cat([inp, h], dim=1))
            h = hs[l] = _evenly_cl(h)  # saved: the backward reads h from it, 32 bytes a pixel, not its half of a line of xh
            s = xh.stride(3)
            g = _evenly_cl(F.conv2d(xh, wg, bg, padding=padding, dilation=dilation))
            xrh = torch.empty_like(xh)
            lib.dt_train_fwd_gates(n, hw, C, cin, g.data_ptr(), g.stride(3), _ptr(mg), xh.data_ptr(), s,
                                   xh[:, cin:].data_ptr(), s, xrh.data_ptr(), xrh.stride(3))
            c = _evenly_cl(F.conv2d(xrh, wc, bc, padding=padding, dilation=dilation))
            h_new = torch.empty((B, C, H, W), dtype=x.dtype, memory_format=_CL)
            slot = dec[:, off:off + C] if decode_all else None
            lib.dt_train_fwd_update(n, hw, C, c.data_ptr(), c.stride(3), _ptr(mc), g.data_ptr(), g.stride(3),
                                    xh[:, cin:].data_ptr(), s, h_new.data_ptr(), h_new.stride(3), _ptr(slot),
                                    0 if slot is None else slot.stride(3))
            saved += [xh, xrh, g, c]
            new.append(h_new)
            inp, off = h_new, off + C
        if not decode_all:
            dec = new[-1]
        wd, bd, md = prep.decoder
        y = F.conv2d(dec, wd, bd)
        if md is not None:
            y.add_(md)
        ctx.save_for_backward(dec, *hs, *saved)  # the states: contiguous channels-last, what the backward reads of h
        ctx.prep = prep
        ctx.shape = (B, H, W, x.shape[1], tuple(h.shape[1] for h in hs))
        ctx.master_dtypes = tuple(None if m is None else m.dtype for m in masters)
        ctx.set_materialize_grads(False)
        return (y, *new)

    @staticmethod
    def backward(ctx, dy, *dh_next):
        prep, lib = ctx.prep, ctx.prep.lib
        B, H, W, cin0, Cs = ctx.shape
        L, n = len(Cs), B * H * W
        dec, *rest = ctx.saved_tensors
        states, saved = rest[:L], rest[L:]
        need = ctx.needs_input_grad  # (prep, x, h_1 .. h_L, masters...)
        need_dx = need[1]
        wd = prep.decoder[0]
        if dy is not None:
            dy = dy.contiguous()  # one channel: channels-last is contiguous
            _, dwd, dbd = torch.ops.aten.convolution_backward(dy, dec, wd, [1], output_mask=[False, True, True],
                                                               **_conv_args(0, 1))
            dmd = dy.sum(0, keepdim=True, dtype=torch.float32) if prep.decoder[2] is not None else None
        else:
            dwd = dbd = dmd = None
        dhs = [None] * L
        above = None  # (d_xh, d_xrh) of the layer above: its input gradient, in two parts
        off_end = sum(Cs)
        cell_grads = [None] * L
        for l in reversed(range(L)):
            xh, xrh, g, c = saved[4 * l: 4 * l + 4]
            wg, bg, wc, bc, mg, mc = prep.cells[l]
            padding, dilation = prep.conv[l]
            C = Cs[l]
            cin = xh.shape[1] - C
            off = off_end - C
            conv = _conv_args(padding, dilation)
            h = states[l]
            s = h.stride(3)
            dhn = None if dh_next[l] is None else _evenly_cl(dh_next[l])
            use_y = dy is not None and (prep.decode_all or l == L - 1)
            wdec = prep.decoder_f32[off:off + C] if prep.decode_all else prep.decoder_f32
            dc = torch.empty_like(c, memory_format=_CL)
            dg = torch.empty_like(g, memory_format=_CL)
            acc = torch.empty_like(c, memory_format=_CL)  # becomes the state's gradient
            xa = xb = None
            if above is not None:
                xa, xb = above
            lib.dt_train_bwd_update(n, C, _ptr(dhn), 0 if dhn is None else dhn.stride(3),
                                    _ptr(xa), 0 if xa is None else xa.stride(3), _ptr(xb), 0 if xb is None else xb.stride(3),
                                    dy.data_ptr() if use_y else None, wdec.data_ptr() if use_y else None,
                                    g.data_ptr(), g.stride(3), c.data_ptr(), c.stride(3), h.data_ptr(), s,
                                    dc.data_ptr(), dg.data_ptr(), acc.data_ptr())
            full = l > 0 or need_dx  # the input's gradient too: the layer below needs it
            if full:
                d_xrh, dwc, dbc = torch.ops.aten.convolution_backward(dc, xrh, wc, [C], output_mask=[True, True, True], **conv)
                d_xrh = _evenly_cl(d_xrh)
                d_rh = d_xrh[:, cin:]
            else:  # the state's part only: [x, r h] convolved backward through W_c's state channels
                d_rh = _evenly_cl(torch.ops.aten.convolution_backward(dc, h, prep.first_h[1], [C], output_mask=[True, False, False], **conv)[0])
                _, dwc, dbc = torch.ops.aten.convolution_backward(dc, xrh, wc, [C], output_mask=[False, True, True], **conv)
            lib.dt_train_bwd_reset(n, C, d_rh.data_ptr(), d_rh.stride(3), g.data_ptr(), g.stride(3), h.data_ptr(), s,
                                   dg.data_ptr(), acc.data_ptr())
            if full:
                d_xh, dwg, dbg = torch.ops.aten.convolution_backward(dg, xh, wg, [2 * C], output_mask=[True, True, True], **conv)
                d_xh = _evenly_cl(d_xh)
                d_xh_h = d_xh[:, cin:]
            else:
                d_xh_h = _evenly_cl(torch.ops.aten.convolution_backward(dg, h, prep.first_h[0], [2 * C], output_mask=[True, False, False], **conv)[0])
                _, dwg, dbg = torch.ops.aten.convolution_backward(dg, xh, wg, [2 * C], output_mask=[False, True, True], **conv)
            if need[2 + l]:
                lib.dt_train_bwd_state(n, C, d_xh_h.data_ptr(), d_xh_h.stride(3), acc.data_ptr())
                dhs[l] = acc
            above = (d_xh[:, :cin], d_xrh[:, :cin]) if full else None
            dmg = dg.sum(0, keepdim=True, dtype=torch.float32) if mg is not None else None
            dmc = dc.sum(0, keepdim=True, dtype=torch.float32) if mc is not None else None
            cell_grads[l] = [dwg, dbg, dwc, dbc, dmg, dmc]
            off_end = off
        dx = (above[0] + above[1]) if need_dx and above is not None else None
        grads = [gr for cg in cell_grads for gr in cg] + [dwd, dbd, dmd]
        grads = [None if gr is None or dt is None else gr.to(dt) for gr, dt in zip(grads, ctx.master_dtypes)]
        return (None, dx, *dhs, *grads)


def _masters(model: nn.Module) -> list:
    """The parameters of :class:`_FrameFunction`, in its order (None where a cell has no bias maps)."""
    out = [p for cell in model.cells for p in _params(cell)]
    return out + [model.decoder.weight, model.decoder.bias, getattr(model, "decoder_map", None)]


class Prepared(NamedTuple):
    """A model's weights for one window of fused steps in one dtype: per cell the working copies
    (wg, bg, wc, bc, mg, mc), and the decoder's (weight, bias, map); ``lib`` the bf16 kernels or None;
    ``memory_format`` of the maps that suits them.  With the kernels also: ``conv`` each cell's
    (padding, dilation), ``first_h`` the first cell's (W_g, W_c) restricted to its state's input
    channels, ``decoder_f32`` the decoder's weights as float32 (the kernels' operand), ``decode_all``."""

    dtype: torch.dtype
    cells: tuple
    decoder: tuple
    lib: object
    memory_format: torch.memory_format
    conv: tuple = ()
    first_h: tuple = ()
    decoder_f32: torch.Tensor | None = None
    decode_all: bool = False


def kernels_for(dtype: torch.dtype, device: torch.device | str = "cpu"):
    """The bf16 training kernels where ``dtype`` is bf16 on the CPU and they build, else None."""
    return trainkernels.load() if dtype == torch.bfloat16 and torch.device(device).type == "cpu" else None


def memory_format(dtype: torch.dtype, device: torch.device | str = "cpu") -> torch.memory_format:
    """The layout of the maps the fused step runs fastest on in ``dtype`` (see the module docstring)."""
    return _CL if kernels_for(dtype, device) is not None else torch.contiguous_format


def prepare(model: nn.Module, dtype: torch.dtype) -> Prepared:
    """The working copies of ``model``'s weights in ``dtype`` (and the layout of :func:`memory_format`),
    detached: made once per window (the master weights change only at the optimiser's step)."""
    lib = kernels_for(dtype, model.decoder.weight.device)
    fmt = _CL if lib is not None else torch.contiguous_format

    def cast(p):
        if p is None:
            return None
        p = p.detach().to(dtype)
        return p.contiguous(memory_format=fmt) if p.ndim == 4 else p

    cells = tuple(tuple(cast(p) for p in _params(cell)) for cell in model.cells)
    decoder = (cast(model.decoder.weight), cast(model.decoder.bias), cast(getattr(model, "decoder_map", None)))
    if lib is None:
        return Prepared(dtype, cells, decoder, lib, fmt)
    cin = model.cells[0].in_channels
    first_h = tuple(w[:, cin:].contiguous(memory_format=_CL) for w in (cells[0][0], cells[0][2]))
    conv = tuple((cell.gates.padding[0], cell.dilation) for cell in model.cells)
    return Prepared(dtype, cells, decoder, lib, fmt, conv, first_h, decoder[0].float().flatten().contiguous(),
                    model.spec.decode == "all")


def _params(cell: ConvGRUCell) -> tuple:
    return (cell.gates.weight, cell.gates.bias, cell.candidate.weight, cell.candidate.bias, cell.gates_map, cell.candidate_map)


def cell_forward(cell: ConvGRUCell, x: torch.Tensor, h: torch.Tensor, work: tuple | None = None) -> torch.Tensor:
    """``cell(x, h)`` through the per-cell fused autograd node (torch operations), in ``x``'s dtype
    (``h`` must match it); ``work``: the cell's weights from :func:`prepare` (default: cast now)."""
    if x.dtype != h.dtype:
        raise ValueError(f"the fused ConvGRU step needs input and state of one dtype; got {x.dtype} and {h.dtype}")
    if work is None:
        work = tuple(None if p is None else p.detach().to(x.dtype) for p in _params(cell))
    with torch.autocast(x.device.type, enabled=False):
        return _ConvGRUFunction.apply(x, h, *_params(cell), work, cell.gates.padding[0], cell.dilation)


class _Cast(torch.autograd.Function):
    """A master parameter's working copy (made in :func:`prepare`) as a differentiable function of it:
    the gradient returns in the master's dtype."""

    @staticmethod
    def forward(ctx, master, work):
        ctx.dtype = master.dtype
        return work

    @staticmethod
    def backward(ctx, grad):
        return grad.to(ctx.dtype), None


def gru_step(model: nn.Module, x: torch.Tensor, state: list[torch.Tensor],
             prepared: Prepared | None = None) -> tuple[torch.Tensor, list[torch.Tensor]]:
    """The fused counterpart of ``DeepTrackingGRU.step``: (logits (B, 1, rows, cols), new state);
    ``prepared``: the weights of :func:`prepare` for ``x``'s dtype (default: prepared now)."""
    if prepared is None or prepared.dtype != x.dtype:
        prepared = prepare(model, x.dtype)
    inp = first_layer_input(model, x, state)
    if prepared.lib is not None:
        with torch.autocast(x.device.type, enabled=False):
            y, *new = _FrameFunction.apply(prepared, inp, *state, *_masters(model))
        return y, new
    new = []
    for cell, h, work in zip(model.cells, state, prepared.cells):
        inp = cell_forward(cell, inp, h, work)
        new.append(inp)
    dec = torch.cat(new, dim=1) if model.spec.decode == "all" else new[-1]
    w, b, m = prepared.decoder
    with torch.autocast(x.device.type, enabled=False):
        y = F.conv2d(dec, _Cast.apply(model.decoder.weight, w), _Cast.apply(model.decoder.bias, b))
        if m is not None:
            y = y + _Cast.apply(model.decoder_map, m)
    return y, new
