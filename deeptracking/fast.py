"""A fast single-step inference path for the ConvGRU models on a CPU.

It computes exactly what :meth:`DeepTrackingGRU.step` computes (the tests compare them), but:

* tensors are channels-last (NHWC), the layout oneDNN convolves small channel counts fastest in;
* each convolution's per-pixel bias map (static memory) is added *inside* the convolution by
  oneDNN's fused ``conv + add`` post-op (``torch.ops.mkldnn._convolution_pointwise.binary``)
  instead of a separate pass over memory;
* the gate non-linearities run in place, and the update ``h + z (c - h)`` is one ``lerp``;
* in float32 nothing is concatenated: each layer convolves two persistent buffers,
  ``[input | h]`` for the gates and ``[input | r * h]`` for the candidate, and every new state is
  written straight into the buffers that read it next (``torch.cat`` was a fifth of the step);
* the 1x1 decoder over the states is a matrix-vector product per layer on those buffers' strided
  views, instead of a concatenation and a one-output convolution;
* where a C compiler is found, the float32 elementwise work of a layer (bias maps, gates, r h,
  tanh, the update, the copies into the next layer, the decoder) runs as two fused C passes
  (:mod:`deeptracking.ckernels`) instead of eight torch passes over memory.

Where the fused oneDNN operators are missing or refuse the CPU in the chosen dtype (another
build, a GPU, bf16 on a CPU without AVX-512), it falls back to plain ``F.conv2d`` calls, which is
still channels-last and in place.
"""

from __future__ import annotations

import numpy as np
import torch
from torch.nn import functional as F

from . import ckernels
from .models import DeepTrackingGRU


_FUSION_WORKS: dict[torch.dtype, bool] = {}


def _has_onednn_fusion(dtype: torch.dtype = torch.float32) -> bool:
    """Whether oneDNN's fused ``conv + add`` runs here in ``dtype``.

    Probed once per dtype by running it on a tiny input: the operator can exist and still refuse
    the CPU (oneDNN's bf16 post-ops need AVX-512 BW/VL/DQ or AVX-NE-CONVERT, which an AVX2-only
    CPU lacks), and then the plain convolutions are used instead.
    """
    if dtype not in _FUSION_WORKS:
        try:
            op = torch.ops.mkldnn._convolution_pointwise
            ok = torch.backends.mkldnn.is_available() and hasattr(op, "binary")
            if ok:
                x = torch.zeros(1, 2, 3, 3, dtype=dtype).contiguous(memory_format=torch.channels_last)
                w = torch.zeros(2, 2, 3, 3, dtype=dtype).contiguous(memory_format=torch.channels_last)
                b = torch.zeros(2, dtype=dtype)
                op.binary(x, x.clone(), w, b, [1, 1], [1, 1], [1, 1], 1, "add", None, None, [], None)
        except (AttributeError, RuntimeError):
            ok = False
        _FUSION_WORKS[dtype] = ok
    return _FUSION_WORKS[dtype]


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

        self._packed: tuple[tuple, torch.Tensor] | None = None

    def _weight_for(self, x: torch.Tensor) -> torch.Tensor:
        """The weights in oneDNN's own blocked layout for inputs of x's shape, reordered once
        (otherwise every call reorders them from channels-last, ~3% of a convolution)."""
        shape = tuple(x.shape)
        if self._packed is None or self._packed[0] != shape:
            try:
                packed = torch._C._nn.mkldnn_reorder_conv2d_weight(
                    self.weight.to_mkldnn(), self.padding, [1, 1], self.dilation, 1, list(shape)
                )
            except (RuntimeError, TypeError):  # bf16 weights or a build without it: plain weights
                packed = self.weight
            self._packed = (shape, packed)
        return self._packed[1]

    def __call__(self, x: torch.Tensor, add_map: bool = True) -> torch.Tensor:
        """conv(x) + bias (+ the bias map unless ``add_map`` is False: the C kernels add it)."""
        add_map = add_map and self.map is not None
        if self.fused:
            op = torch.ops.mkldnn._convolution_pointwise
            w = self._weight_for(x)
            if add_map:
                return op.binary(x, self.map, w, self.bias, self.padding, [1, 1], self.dilation, 1, "add", None, None, [], None)
            return op(x, w, self.bias, self.padding, [1, 1], self.dilation, 1, "none", [], None)
        y = F.conv2d(x, self.weight, self.bias, padding=self.padding, dilation=self.dilation)
        return y.add_(self.map) if add_map else y


class FastGRUStep:
    """``step(x, state) -> (logits, new_state)`` of a :class:`DeepTrackingGRU`, for inference on a CPU.

    Build it after loading the weights; it reads them once (later changes to the model are not
    seen).  Inputs and states are channels-last float32 tensors of batch 1 or more; with
    ``dtype=torch.bfloat16`` the weights, maps and convolution inputs are bfloat16 while the state
    and the update stay float32 (on a CPU with AVX512-BF16 the whole step runs in the C kernels of
    ``gru_bf16.c``, :class:`_Bf16Kernels`; elsewhere through torch operations).  Logits are
    returned as float32.

    In float32, and with the bf16 C kernels, the returned state tensors are views of its own buffers,
    overwritten by the next call (clone them to keep them); passing them back in costs nothing, any
    other state (a fresh one, a warped one) is copied into the buffers first.

    kernels: use the C kernels (``None``: where they build and run this model; ``False``: torch ops
    only; ``True``: raise if they cannot).  In float32 both give the same numbers to ~1e-7; in bf16
    the kernels round less than the torch path (``gru_bf16.c``).
    """

    @staticmethod
    def supports(model) -> bool:
        """True for the models this step runs: ConvGRU stacks without feedback (its buffers hold each
        layer's input beside its state; the feedback would need a third)."""
        return isinstance(model, DeepTrackingGRU) and not model.spec.feedback

    def __init__(self, model: DeepTrackingGRU, fused: bool | None = None, dtype: torch.dtype = torch.float32,
                 kernels: bool | None = None):
        if not isinstance(model, DeepTrackingGRU):
            raise TypeError(f"FastGRUStep runs ConvGRU models; got {type(model).__name__}")
        if not self.supports(model):
            raise TypeError(f"FastGRUStep runs ConvGRU stacks without feedback; {model.spec.name} steps through model.step")
        if dtype not in (torch.float32, torch.bfloat16):
            raise ValueError(f"FastGRUStep runs in float32 or bfloat16; got {dtype}")
        self.dtype = dtype
        self.fused = _has_onednn_fusion(dtype) if fused is None else bool(fused)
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
        # For the buffered float32 path: the decoder's weights per layer it reads, and its bias (+ map).
        channels = [C for C, _, _ in self.layers]
        read = list(range(len(channels))) if self.decode_all else [len(channels) - 1]
        w = model.decoder.weight.detach().float()[0, :, 0, 0]
        offsets = np.cumsum([0] + [channels[i] for i in read])
        self._decode = [(i, w[a:b].contiguous()) for i, a, b in zip(read, offsets[:-1], offsets[1:])]
        bias = model.decoder.bias.detach().float().view(1, 1, 1)
        self._decode_bias = (bias + dec_map.detach().float()[0] if dec_map is not None else bias.expand(1, *model.grid_shape)).contiguous()
        self._buffers = None  # (batch, rows, cols) -> per layer [input | h] and [input | r h], channels-last
        self._plan = None  # the C kernels' arguments for the current buffers (_kernel_plan)
        # The fused C kernels (deeptracking/ckernels.py) for the float32 elementwise work: None
        # asks for them where they build, False keeps the torch path, True insists.
        self.kernels = None
        self.grid_shape = tuple(model.grid_shape)
        self.input_channels = model.cells[0].gates.in_channels - model.cells[0].hidden_channels
        if kernels is not False:
            lib = ckernels.load()
            why = ckernels.unavailable_reason() if lib is None else None
            if lib is not None and dtype == torch.bfloat16:
                why = _Bf16Kernels.unsupported(lib, model)
                if why is None:
                    self._bf16 = _Bf16Kernels(model, dict(self._decode), self._decode_bias)
            if why is None:
                self.kernels = lib
            elif kernels:
                raise RuntimeError(f"the C kernels are unavailable: {why}")

    def _buffers_for(self, x: torch.Tensor):
        key = (x.shape[0], x.shape[2], x.shape[3], x.device)
        if self._buffers is None or self._buffers[0] != key:
            B, _, H, W = x.shape
            inputs = [x.shape[1]] + [C for C, _, _ in self.layers[:-1]]
            new = lambda c: torch.zeros(B, c, H, W, device=x.device).contiguous(memory_format=torch.channels_last)
            gates_in = [new(ci + C) for ci, (C, _, _) in zip(inputs, self.layers)]
            cand_in = [new(ci + C) for ci, (C, _, _) in zip(inputs, self.layers)]
            self._buffers = (key, inputs, gates_in, cand_in)
        return self._buffers[1:]

    @staticmethod
    def _load_state(hs: list[torch.Tensor], state: list[torch.Tensor]) -> None:
        """Copy ``state`` into the buffers' state views ``hs``, unless it already is those views."""
        for h, s in zip(hs, state):
            if s.data_ptr() != h.data_ptr() or s.stride() != h.stride():
                h.copy_(s)

    def __call__(self, x: torch.Tensor, state: list[torch.Tensor]) -> tuple[torch.Tensor, list[torch.Tensor]]:
        if self.dtype == torch.bfloat16:
            if self.kernels is not None and x.device.type == "cpu":
                return self._bf16(self.kernels, self._checked(x), state)
            return self._step_bf16(x, state)
        if self.kernels is not None and x.device.type == "cpu":
            return self._step_kernels(x, state)
        return self._step_buffered(x, state)

    def _kernel_plan(self, x: torch.Tensor):
        """The kernels' fixed arguments for x's batch and grid (pointers and pixel strides into the
        persistent buffers, the bias maps and decoder weights), built once per buffer set."""
        inputs, gates_in, cand_in = self._buffers_for(x)
        if self._plan is None or self._plan[0] is not self._buffers:
            ps, ptr = ckernels.pixel_stride, lambda t: t.data_ptr() if t is not None else None
            n = len(self.layers)
            hs = [gates_in[i][:, inputs[i]:] for i in range(n)]
            decode = dict(self._decode)
            layers = []
            for i, (C, gates, candidate) in enumerate(self.layers):
                h, q = hs[i], cand_in[i][:, inputs[i]:]
                if i + 1 < n:
                    o1, o2 = gates_in[i + 1][:, :C], cand_in[i + 1][:, :C]
                    outs = (o1.data_ptr(), ps(o1), o2.data_ptr(), ps(o2))
                else:
                    outs = (None, 0, None, 0)
                gates_args = (ptr(gates.map), h.data_ptr(), ps(h), q.data_ptr(), ps(q))
                update_args = (ptr(candidate.map), h.data_ptr(), ps(h), *outs, ptr(decode.get(i)))
                layers.append((C, gates, candidate, gates_in[i], cand_in[i], gates_args, update_args))
            x_slots = [b[:, : inputs[0]] for b in (gates_in[0], cand_in[0])]
            x_args = tuple(a for t in x_slots for a in (t.data_ptr(), ps(t)))
            self._plan = (self._buffers, hs, x_slots, x_args, layers)
        return self._plan[1:]

    def _step_kernels(self, x, state):
        """The buffered float32 step with its elementwise work in two fused C passes per layer:
        after the gate convolution, z = sigmoid(. + map) and r h into the candidate's input;
        after the candidate convolution, the update of h, its copies into the next layer's inputs
        and the decoder's dot product.  The convolutions run without their bias maps, which the
        kernels add while they read the outputs anyway."""
        k = self.kernels
        self._checked(x)
        hs, x_slots, x_args, layers = self._kernel_plan(x)
        self._load_state(hs, state)
        B, ci0, H, W = x.shape
        hw = H * W
        if x.dtype == torch.float32 and x.stride(2) == W * x.stride(3):  # (x is on the CPU: __call__)
            # channels-last or NCHW alike: element (b, k, row, col) at b s0 + k s1 + (row W + col) s3
            k.dt_copy2(B, hw, ci0, x.data_ptr(), x.stride(0), x.stride(1), x.stride(3), *x_args)
        else:
            for slot in x_slots:
                slot.copy_(x)
        logits = self._decode_bias.expand(B, H, W).clone()
        lp = logits.data_ptr()
        for C, gates, candidate, g_in, c_in, gates_args, update_args in layers:
            g = gates(g_in, add_map=False)
            gp, gs = g.data_ptr(), ckernels.pixel_stride(g)
            k.dt_gru_gates(B, hw, C, gp, gs, *gates_args)
            c = candidate(c_in, add_map=False)
            cmap, *rest = update_args
            k.dt_gru_update(B, hw, C, c.data_ptr(), ckernels.pixel_stride(c), cmap, gp, gs, *rest, lp)
        return logits.view(B, 1, H, W), hs

    def _checked(self, x: torch.Tensor) -> torch.Tensor:
        if x.dim() != 4 or x.shape[1] != self.input_channels or tuple(x.shape[2:]) != self.grid_shape:
            # the kernels index the bias maps by pixel: a grid of another size must not reach them
            raise ValueError(f"input of shape (B, {self.input_channels}, {self.grid_shape[0]}, {self.grid_shape[1]}) expected; got {tuple(x.shape)}")
        return x

    def _step_buffered(self, x, state):
        inputs, gates_in, cand_in = self._buffers_for(x)
        n = len(self.layers)
        hs = [gates_in[i][:, inputs[i]:] for i in range(n)]  # the states live in the gate buffers
        self._load_state(hs, state)
        gates_in[0][:, : inputs[0]].copy_(x)
        cand_in[0][:, : inputs[0]].copy_(x)
        for i, (C, gates, candidate) in enumerate(self.layers):
            ci, h = inputs[i], hs[i]
            g = gates(gates_in[i]).sigmoid_()
            z, r = g[:, :C], g[:, C:]
            torch.mul(r, h, out=cand_in[i][:, ci:])
            c = candidate(cand_in[i]).tanh_()
            h.lerp_(c, z)
            if i + 1 < n:  # the next layer's input
                gates_in[i + 1][:, :C].copy_(h)
                cand_in[i + 1][:, :C].copy_(h)
        B, _, H, W = x.shape
        logits = self._decode_bias.expand(B, H, W).reshape(B, H * W, 1).clone()
        for i, w in self._decode:
            # (B, H W, C) strided view of the state, times the decoder's weights for its maps
            logits.baddbmm_(hs[i].permute(0, 2, 3, 1).reshape(B, H * W, -1), w.view(1, -1, 1).expand(B, -1, 1))
        return logits.view(B, 1, H, W), hs

    def _step_concat(self, x, state):
        """The straightforward float32 step (concatenations, decoder convolution); kept for comparison."""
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


class _Bf16Kernels:
    """The bf16 step through the AVX512-BF16 C kernels (``gru_bf16.c``): per layer, one pass that
    convolves the gates and applies their non-linearity, one that convolves the candidate and
    updates the state, with nothing between them in torch.

    Buffers (per batch size): each layer's input ``[h | x | r h]`` as bf16 NHWC with a zero border of
    the layer's dilation and spare columns (``gru_bf16.c``), the gate convolution reading its
    ``[h | x]`` and the candidate's its ``[x | r h]``; the float32 states (the returned state is
    views of them, overwritten by the next call, as in float32); one bf16 scratch map for z.
    Weights are packed once, [tap][channel pair][output][2].
    """

    SPARE_COLUMNS = 16  # DT_PB_MAX in gru_bf16.c: a pixel block may read this far past the grid

    @staticmethod
    def unsupported(lib, model: DeepTrackingGRU) -> str | None:
        """Why these kernels cannot run ``model`` here (None if they can)."""
        if not lib.dt_bf16_supported():
            return "the C compiler does not target AVX512-BF16 on this CPU"
        for cell in model.cells:
            if cell.hidden_channels != 16 or cell.kernel_size != 3 or cell.in_channels % 2:
                return (f"the bf16 kernels run 3x3 layers of 16 maps on an even number of input channels; this model has a "
                        f"layer of {cell.hidden_channels} maps of {cell.kernel_size}x{cell.kernel_size} on {cell.in_channels}")
        return None

    def __init__(self, model: DeepTrackingGRU, decode: dict, decode_bias: torch.Tensor):
        """decode: the decoder's float32 weights by the layer whose maps they read; decode_bias: its
        bias plus bias map, (1, rows, cols) (both as :class:`FastGRUStep` splits them)."""
        H, W = model.grid_shape
        self.H, self.W = H, W
        self.layers = []
        for cell in model.cells:
            ci, C, d = cell.in_channels, cell.hidden_channels, cell.dilation
            gates_w = cell.gates.weight.detach()
            self.layers.append(dict(
                ci=ci, C=C, d=d, ps=2 * C + ci, wp=W + 2 * d + self.SPARE_COLUMNS,
                # the gate convolution reads [h | x]: its weights' input channels reordered from [x | h]
                wg=self._pack(torch.cat([gates_w[:, ci:], gates_w[:, :ci]], dim=1)), gates_init=self._init(cell.gates, cell.gates_map),
                wc=self._pack(cell.candidate.weight), candidate_init=self._init(cell.candidate, cell.candidate_map),
            ))
        self.decode = decode
        self.decode_bias = decode_bias
        self._buffers = None

    @staticmethod
    def _pack(weight: torch.Tensor) -> torch.Tensor:
        w = weight.detach().float()  # (out, in, 3, 3), in even
        out, cin = w.shape[:2]
        # (out, pair, 2, ky, kx) -> (ky, kx, pair, out, 2): tap t = 3 ky + kx, as the kernel walks them
        return w.reshape(out, cin // 2, 2, 3, 3).permute(3, 4, 1, 0, 2).contiguous().to(torch.bfloat16)

    @staticmethod
    def _init(conv, bias_map) -> tuple[torch.Tensor, torch.Tensor | None]:
        """What a convolution's accumulators start from: its float32 bias and, with static memory,
        the bias map plus the bias as bf16 (rows, cols, outputs) (half the bytes to stream)."""
        b = conv.bias.detach().float() if conv.bias is not None else torch.zeros(conv.out_channels)
        if bias_map is None:
            return b.contiguous(), None
        return b.contiguous(), (bias_map.detach().float()[0].permute(1, 2, 0) + b).to(torch.bfloat16).contiguous()

    def _buffers_for(self, B: int):
        """Per batch size: each layer's buffers, the z scratch map, and the kernel's layer table."""
        if self._buffers is None or self._buffers[0] != B:
            H, W = self.H, self.W
            bufs = [dict(B=torch.zeros(B, H + 2 * L["d"], L["wp"], L["ps"], dtype=torch.bfloat16), h=torch.zeros(B, H, W, L["C"]))
                    for L in self.layers]
            z = torch.empty(B, H, W, max(L["C"] for L in self.layers), dtype=torch.bfloat16)
            ptr = lambda t: None if t is None else t.data_ptr()
            table = (ckernels.BF16Layer * len(self.layers))(*[
                ckernels.BF16Layer(L["d"], L["ps"], L["wp"], L["ci"], L["C"], buf["B"].data_ptr(),
                                   L["wg"].data_ptr(), L["wc"].data_ptr(), L["gates_init"][0].data_ptr(),
                                   L["candidate_init"][0].data_ptr(), ptr(L["gates_init"][1]), ptr(L["candidate_init"][1]),
                                   buf["h"].data_ptr(), ptr(self.decode.get(i)))
                for i, (L, buf) in enumerate(zip(self.layers, bufs))])
            self._buffers = (B, bufs, z, table)
        return self._buffers[1:]

    def _load_state(self, bufs, state) -> None:
        """Copy a state that is not this object's own (a fresh or warped one) into the float32 states
        and, rounded to bf16, into each layer's input's h channels."""
        H, W = self.H, self.W
        for L, buf, s in zip(self.layers, bufs, state):
            h = buf["h"]
            view = h.permute(0, 3, 1, 2)
            if s.data_ptr() == h.data_ptr() and s.stride() == view.stride():
                continue
            h.copy_(s.permute(0, 2, 3, 1))
            d = L["d"]
            buf["B"][:, d : d + H, d : d + W, : L["C"]].copy_(h)

    def __call__(self, lib, x: torch.Tensor, state):
        B = x.shape[0]
        H, W = self.H, self.W
        bufs, z, table = self._buffers_for(B)
        self._load_state(bufs, state)
        if x.dtype != torch.float32 or x.stride(2) != W * x.stride(3):
            x = x.float().contiguous()
        logits = self.decode_bias.expand(B, H, W).clone()
        rc = lib.dt_bf16_step(B, H, W, len(self.layers), table, z.data_ptr(), x.data_ptr(), x.stride(0), x.stride(1),
                              x.stride(3), logits.data_ptr())
        if rc:
            raise RuntimeError("the bf16 C kernels refused a layer (checked at construction: a bug)")
        return logits.view(B, 1, H, W), [buf["h"].permute(0, 3, 1, 2) for buf in bufs]
