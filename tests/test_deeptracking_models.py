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
