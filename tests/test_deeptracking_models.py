"""The ConvGRU cell against a literal reference, the architectures and their parameter counts."""

from dataclasses import replace

import numpy as np
import pytest
import torch

from deeptracking.convgru import ConvGRUCell
from deeptracking.models import (
    ARCHITECTURES,
    DeepTrackingRNN,
    build_model,
    count_parameters,
    get_spec,
    init_state,
)


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def conv_same(x, w, b, dilation):
    """Literal 2D cross-correlation with zero 'same' padding: x (Cin, H, W), w (Cout, Cin, k, k)."""
    cout, cin, k, _ = w.shape
    H, W = x.shape[1:]
    half = (k - 1) // 2
    out = np.zeros((cout, H, W))
    for o in range(cout):
        for i in range(H):
            for j in range(W):
                s = b[o]
                for c in range(cin):
                    for u in range(k):
                        for v in range(k):
                            ii, jj = i + (u - half) * dilation, j + (v - half) * dilation
                            if 0 <= ii < H and 0 <= jj < W:
                                s += w[o, c, u, v] * x[c, ii, jj]
                out[o, i, j] = s
    return out


def sigmoid(a):
    return 1.0 / (1.0 + np.exp(-a))


@pytest.mark.parametrize("dilation", [1, 2])
def test_convgru_matches_hand_written_reference(dilation):
    torch.manual_seed(0)
    cin, C, H, W = 2, 3, 5, 6
    cell = ConvGRUCell(cin, C, kernel_size=3, dilation=dilation, grid_shape=(H, W)).double()
    with torch.no_grad():
        cell.gates_map.normal_(0, 0.3)
        cell.candidate_map.normal_(0, 0.3)
    x = torch.rand(1, cin, H, W, dtype=torch.float64)
    h = torch.rand(1, C, H, W, dtype=torch.float64) * 2 - 1
    got = cell(x, h)[0].detach().numpy()

    wg, bg = cell.gates.weight.detach().numpy(), cell.gates.bias.detach().numpy()
    wc, bc = cell.candidate.weight.detach().numpy(), cell.candidate.bias.detach().numpy()
    mg, mc = cell.gates_map.detach().numpy()[0], cell.candidate_map.detach().numpy()[0]
    xn, hn = x[0].numpy(), h[0].numpy()
    xh = np.concatenate([xn, hn])
    z = sigmoid(conv_same(xh, wg[:C], bg[:C], dilation) + mg[:C])  # update gate
    r = sigmoid(conv_same(xh, wg[C:], bg[C:], dilation) + mg[C:])  # reset gate
    cand = np.tanh(conv_same(np.concatenate([xn, r * hn]), wc, bc, dilation) + mc)
    want = (1 - z) * hn + z * cand
    np.testing.assert_allclose(got, want, rtol=1e-10, atol=1e-12)


def test_convgru_keeps_state_where_update_gate_is_closed():
    cell = ConvGRUCell(2, 4, 3, 1)
    with torch.no_grad():
        cell.gates.weight.zero_()
        cell.gates.bias[:4] = -50.0  # z ~ 0: h_t = h_{t-1}
    h = torch.randn(1, 4, 7, 7)
    out = cell(torch.rand(1, 2, 7, 7), h)
    torch.testing.assert_close(out, h, atol=1e-6, rtol=0)


def test_same_padding_keeps_map_size_and_needs_odd_kernels():
    for name in ARCHITECTURES:
        m = build_model(name, (13, 11))
        y, st = m.step(torch.zeros(2, 2, 13, 11), init_state(m, 2))
        assert y.shape == (2, 1, 13, 11)
        assert [s.shape[1] for s in st] == list(m.state_channels)
        assert all(s.shape[-2:] == (13, 11) for s in st)
    with pytest.raises(ValueError, match="odd kernel"):
        ConvGRUCell(2, 4, kernel_size=4)


# The table of deeptracking/models.py's docstring, at 101 x 101.
DOCUMENTED = {
    "rnn16": (27_473, 0),
    "rnn48": (154_513, 0),
    "gru3_16_a": (170_753, 0),
    "gru3dilconv_16": (35_585, 0),
    "gru3dilconv_48": (35_617, 0),
    "gru3dilconvbias_16": (1_514_730, 1_479_145),
    "gru3dilconvbias_48": (1_514_762, 1_479_145),
    "gru3dilconvfb_48": (42_529, 0),
}


@pytest.mark.parametrize("name", sorted(DOCUMENTED))
def test_parameter_counts_as_documented(name):
    assert count_parameters(name, (101, 101)) == DOCUMENTED[name]
    import deeptracking.models as mod

    total, static = DOCUMENTED[name]
    row = next(line for line in mod.__doc__.splitlines() if line.startswith(name + " "))
    assert f"{total:,}" in row and f"{static:,}" in row


def test_static_memory_is_one_map_per_convolution_output():
    total, static = count_parameters("gru3dilconvbias_48", (101, 101))
    assert static == 101 * 101 * (3 * 48 + 1)
    # the dynamic part equals the model without static memory
    assert total - static == count_parameters("gru3dilconv_48", (101, 101))[0]


def test_rnn_with_32_maps_is_the_public_deeptracking_v1_1():
    spec = replace(get_spec("rnn16"), hidden=(32,))
    assert count_parameters(DeepTrackingRNN(spec, (51, 51)))[0] == 78_449


def test_receptive_fields_dilated_and_dense_agree():
    assert build_model("gru3dilconv_16", (21, 21)).receptive_field == 15
    assert build_model("gru3_16_a", (21, 21)).receptive_field == 15
    assert [c.receptive_field for c in build_model("gru3dilconv_48", (21, 21)).cells] == [3, 5, 9]


def _state_response(name, rows=31):
    """|change| of each layer's new state after one blank step, when a unit impulse is added at the
    centre of the top layer's previous state (float64, random weights)."""
    torch.manual_seed(3)
    m = build_model(name, (rows, rows)).double()
    with torch.no_grad():
        for p in m.parameters():
            p.normal_(0, 0.5)
    x = torch.zeros(1, 2, rows, rows, dtype=torch.float64)
    base = [torch.rand(1, c, rows, rows, dtype=torch.float64) - 0.5 for c in m.state_channels]
    kicked = [s.clone() for s in base]
    kicked[-1][0, 0, rows // 2, rows // 2] += 1.0
    with torch.no_grad():
        _, a = m.step(x, base)
        _, b = m.step(x, kicked)
    return [(u - v).abs().amax(dim=(0, 1)) for u, v in zip(a, b)]


def _reach(diff):
    """Chebyshev radius (cells) around the centre of the cells a change reached."""
    rows = diff.shape[0]
    i, j = torch.nonzero(diff > 1e-12, as_tuple=True)
    return int(torch.maximum((i - rows // 2).abs(), (j - rows // 2).abs()).max())


def test_feedback_lets_the_top_state_reach_every_cell_within_fourteen_in_a_frame():
    """Without input the top layer of the dilated stack moves its state only through its own 3x3
    kernel at dilation 4, twice through the reset gate: to the 4-cell lattice within 8 cells (25
    places).  With feedback the state passes the dilation-1, 2 and 4 layers in turn each frame, each
    twice (gates, then candidate): every cell within 2 (2 + 4 + 8) = 14."""
    rows, c = 41, 20
    plain = _state_response("gru3dilconv_48", rows)
    assert [_reach(d) if (d > 1e-12).any() else None for d in plain] == [None, None, 8]
    moved = torch.nonzero(plain[-1] > 1e-12)
    assert len(moved) == 25 and bool(((moved - c) % 4 == 0).all())
    fb = _state_response("gru3dilconvfb_48", rows)
    assert [_reach(d) for d in fb] == [2, 6, 14]
    assert bool((fb[-1][c - 14 : c + 15, c - 14 : c + 15] > 1e-12).all())


def test_grown_feedback_model_computes_its_source_function_and_learns_the_feedback():
    from deeptracking.models import grow_state_dict

    torch.manual_seed(4)
    src = build_model("gru3dilconv_48", (13, 11))
    fb = build_model("gru3dilconvfb_48", (13, 11))
    fb.load_state_dict(grow_state_dict(src.state_dict(), "gru3dilconvfb_48"))
    sa, sb = init_state(src, 2), init_state(fb, 2)
    frames = [(torch.rand(2, 2, 13, 11) > 0.6).float() for _ in range(3)] + [torch.zeros(2, 2, 13, 11)] * 3
    for x in frames:
        a, sa = src.step(x, sa)
        b, sb = fb.step(x, sb)
        torch.testing.assert_close(b, a, rtol=0, atol=1e-6)
    b.sum().backward()
    fb_w = fb.cells[0].gates.weight.grad[:, 2:18]  # the feedback's input channels, started at zero
    assert float(fb_w.abs().max()) > 0
    with pytest.raises(ValueError, match="no smaller architecture"):
        grow_state_dict(src.state_dict(), "gru3dilconv_48")
    with pytest.raises(ValueError, match="input channels"):
        grow_state_dict({"cells.0.gates.weight": torch.zeros(32, 5, 3, 3), "cells.0.candidate.weight": torch.zeros(16, 5, 3, 3)},
                        "gru3dilconvfb_48")


def test_fast_step_refuses_feedback_and_the_filter_steps_it_exactly():
    from deeptracking.fast import FastGRUStep
    from deeptracking.filter import DeepTrackingFilter
    from trackcmp.geometry import GridGeometry

    geom = GridGeometry.centred(4.0, 0.4)  # 11 x 11 cells
    torch.manual_seed(5)
    m = build_model("gru3dilconvfb_48", geom.shape).eval()
    with pytest.raises(TypeError, match="without feedback"):
        FastGRUStep(m)
    f = DeepTrackingFilter(m, geom)
    grids = (np.random.default_rng(0).random((2, 6, 2, *geom.shape)) > 0.5).astype(np.float32)
    batched = f.predict_windows(grids, 3)
    for w in range(2):
        f.reset()
        streamed = [f.step(grids[w, t] if t < 3 else None) for t in range(6)]
        np.testing.assert_allclose(np.stack(streamed), batched[w], atol=1e-5)


def test_unknown_architecture_is_a_clear_error():
    with pytest.raises(ValueError, match="unknown architecture 'gru9'.*gru3dilconv_48"):
        build_model("gru9")


@pytest.mark.parametrize("name", ["gru3dilconvbias_48", "gru3dilconv_16", "gru3_16_a"])
def test_fast_inference_step_equals_model_step(name):
    from deeptracking.fast import FastGRUStep

    torch.manual_seed(1)
    m = build_model(name, (9, 12)).eval()
    with torch.no_grad():
        for n, p in m.named_parameters():
            if n.endswith("_map"):
                p.normal_(0, 0.5)
    cl = torch.channels_last
    x = (torch.rand(1, 2, 9, 12) > 0.5).float().contiguous(memory_format=cl)
    for fused, kernels in ((True, None), (False, None), (True, False), (False, False)):  # C kernels where they build, and not
        fast = FastGRUStep(m, fused=fused, kernels=kernels)
        with torch.inference_mode():
            sa = init_state(m, 1, memory_format=cl)
            sb = [s.clone() for s in sa]
            for _ in range(3):
                a, sa = m.step(x, sa)
                b, sb = fast(x, sb)
            torch.testing.assert_close(b, a, atol=1e-5, rtol=1e-5)
            for u, v in zip(sa, sb):
                torch.testing.assert_close(v, u, atol=1e-5, rtol=1e-5)
    bf = FastGRUStep(m, dtype=torch.bfloat16)
    with torch.inference_mode():
        s = init_state(m, 1, memory_format=cl)
        for _ in range(3):
            c, s = bf(x, s)
    assert c.dtype == torch.float32 and all(v.dtype == torch.float32 for v in s)
    assert (torch.sigmoid(c) - torch.sigmoid(a)).abs().max() < 0.03


def test_fast_step_falls_back_to_plain_convolutions_where_onednn_refuses_the_dtype(monkeypatch):
    """oneDNN's fused conv + add exists in every CPU build but refuses bf16 on a CPU without AVX-512
    (an AVX2-only EPYC raised 'bf16 path needs the cpu support ...' mid-step): the step must probe
    it and use plain convolutions, with the same numbers."""
    from deeptracking import fast as fast_mod

    torch.manual_seed(2)
    m = build_model("gru3dilconvbias_48", (9, 12)).eval()
    x = (torch.rand(1, 2, 9, 12) > 0.5).float().contiguous(memory_format=torch.channels_last)
    monkeypatch.setattr(fast_mod, "_FUSION_WORKS", {torch.float32: False, torch.bfloat16: False})
    for dtype in (torch.float32, torch.bfloat16):
        step = fast_mod.FastGRUStep(m, dtype=dtype)
        assert step.fused is False
        with torch.inference_mode():
            s = init_state(m, 1, memory_format=torch.channels_last)
            c, _ = step(x, s)
            a, _ = m.step(x, init_state(m, 1, memory_format=torch.channels_last))
        assert (torch.sigmoid(c) - torch.sigmoid(a)).abs().max() < (1e-5 if dtype == torch.float32 else 0.03)
    # the probe itself answers from a real run of the operator, once per dtype
    monkeypatch.setattr(fast_mod, "_FUSION_WORKS", {})
    assert isinstance(fast_mod._has_onednn_fusion(torch.bfloat16), bool) and torch.bfloat16 in fast_mod._FUSION_WORKS
