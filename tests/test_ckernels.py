"""The fused C kernels of the float32 step (deeptracking/gru_kernels.c) against the torch path."""

from dataclasses import replace

import pytest
import torch

from deeptracking import ckernels
from deeptracking.fast import FastGRUStep
from deeptracking.models import DeepTrackingGRU, build_model, get_spec, init_state

kernels = ckernels.load()
needs_kernels = pytest.mark.skipif(kernels is None, reason=f"C kernels unavailable: {ckernels.unavailable_reason()}")
cl = torch.channels_last


def _model(spec, shape=(9, 12), seed=1):
    torch.manual_seed(seed)
    m = DeepTrackingGRU(spec, shape).eval() if not isinstance(spec, str) else build_model(spec, shape).eval()
    with torch.no_grad():
        for n, p in m.named_parameters():
            if n.endswith("_map"):
                p.normal_(0, 0.5)
    return m.to(memory_format=cl)


@needs_kernels
@pytest.mark.parametrize(
    "spec",
    [
        "gru3dilconvbias_48",  # C = 16, bias maps, decoder over all layers
        "gru3dilconvbias_16",  # bias maps, decoder over the last layer only
        "gru3dilconv_48",  # no bias maps
        replace(get_spec("gru3dilconvbias_48"), hidden=(5, 7, 3)),  # the generic-C kernels, unequal layers
    ],
    ids=lambda s: s if isinstance(s, str) else "hidden-5-7-3",
)
def test_kernel_step_equals_torch_step_over_a_batch(spec):
    m = _model(spec)
    torch.manual_seed(2)
    fast, ref = FastGRUStep(m, kernels=True), FastGRUStep(m, kernels=False)
    assert fast.kernels is not None and ref.kernels is None
    with torch.inference_mode():
        # a batch of two different images and random (not zero) states: the kernels' per-image and per-pixel addressing
        sa = [torch.randn(2, C, 9, 12).contiguous(memory_format=cl) for C in m.state_channels]
        sb = [s.clone() for s in sa]
        for t in range(4):
            x = (torch.rand(2, 2, 9, 12) > 0.5).float().contiguous(memory_format=cl)
            a, sa = ref(x, sa)
            sa = [s.clone() for s in sa]
            b, sb = fast(x, sb)
            sb = [s.clone() for s in sb]
            torch.testing.assert_close(b, a, atol=2e-6, rtol=1e-5)
            for u, v in zip(sa, sb):
                torch.testing.assert_close(v, u, atol=2e-6, rtol=1e-5)
        # and against the model itself, from a zero state, with an NCHW input (the copy's fallback)
        s1 = init_state(m, 1, memory_format=cl)
        s2 = [s.clone() for s in s1]
        x = (torch.rand(1, 2, 9, 12) > 0.3).float()
        for _ in range(3):
            a, s1 = m.step(x.contiguous(memory_format=cl), s1)
            b, s2 = fast(x, s2)
        torch.testing.assert_close(b, a, atol=2e-6, rtol=1e-5)


@needs_kernels
def test_gate_kernel_saturates_exactly_and_stays_finite():
    # z = sigmoid(pre) is written over the first C channels, q = sigmoid(pre_r) * h into q
    C, n = 16, 8
    pre = torch.tensor([-1e4, -200.0, -88.5, -30.0, 0.0, 30.0, 88.5, 200.0] * 4).view(1, 1, 1, 32).expand(1, n, 1, 32)
    g = pre.reshape(n, 32).clone()
    h = torch.full((n, C), 2.0)
    q = torch.empty(n, C)
    kernels.dt_gru_gates(1, n, C, g.data_ptr(), 32, None, h.data_ptr(), C, q.data_ptr(), C)
    want = torch.sigmoid(pre.reshape(n, 32))
    torch.testing.assert_close(g[:, :C], want[:, :C], atol=1e-7, rtol=0)
    torch.testing.assert_close(q, 2.0 * want[:, C:], atol=2e-7, rtol=0)
    assert 0.0 <= g[0, 0] < 1e-37 and g[0, 7] == 1.0  # saturated, no NaN or inf from exp's overflow
    # tanh through the update: h <- h + z (tanh(c) - h) with z = 1 gives tanh(c)
    c = torch.tensor([-1e4, -50.0, -1e-4, 0.0, 1e-4, 0.5, 50.0, 1e4] * 2).repeat(n, 1)
    gz = torch.ones(n, 2 * C)
    h = torch.zeros(n, C)
    kernels.dt_gru_update(1, n, C, c.data_ptr(), C, None, gz.data_ptr(), 2 * C, h.data_ptr(), C, None, 0, None, 0, None, None)
    torch.testing.assert_close(h, torch.tanh(c), atol=2e-7, rtol=0)
    assert h[0, 0] == -1.0 and h[0, 7] == 1.0


@needs_kernels
def test_kernel_step_refuses_another_grid_size_or_channel_count():
    fast = FastGRUStep(_model("gru3dilconvbias_48"), kernels=True)
    state = [torch.zeros(1, 16, 10, 12).contiguous(memory_format=cl)] * 3
    with torch.inference_mode(), pytest.raises(ValueError, match=r"\(B, 2, 9, 12\) expected; got \(1, 2, 10, 12\)"):
        fast(torch.zeros(1, 2, 10, 12).contiguous(memory_format=cl), state)
    with torch.inference_mode(), pytest.raises(ValueError, match=r"\(B, 2, 9, 12\) expected; got \(1, 3, 9, 12\)"):
        fast(torch.zeros(1, 3, 9, 12), state)


def test_pixel_stride_of_views_and_its_refusals():
    buf = torch.zeros(2, 50, 4, 5).contiguous(memory_format=cl)
    assert ckernels.pixel_stride(buf[:, 18:34]) == 50
    with pytest.raises(ValueError, match="evenly spaced channels-last"):
        ckernels.pixel_stride(torch.zeros(1, 3, 4, 5))  # NCHW
    with pytest.raises(ValueError, match="float32"):
        ckernels.pixel_stride(buf.double())


def test_kernels_can_be_switched_off(monkeypatch):
    monkeypatch.setenv("TRACKCMP_NO_C_KERNELS", "1")
    monkeypatch.setattr(ckernels, "_tried", False)
    monkeypatch.setattr(ckernels, "_loaded", None)
    assert ckernels.load() is None
    assert "TRACKCMP_NO_C_KERNELS" in ckernels.unavailable_reason()
    m = _model("gru3dilconv_16")
    assert FastGRUStep(m).kernels is None  # the torch path, silently
    with pytest.raises(RuntimeError, match="C kernels are unavailable: disabled"):
        FastGRUStep(m, kernels=True)


def test_a_failed_build_is_reported_not_raised(monkeypatch, tmp_path):
    monkeypatch.delenv("TRACKCMP_NO_C_KERNELS", raising=False)
    monkeypatch.setenv("TRACKCMP_CACHE", str(tmp_path))
    monkeypatch.setenv("CC", "false")  # a "compiler" that always fails
    monkeypatch.setattr(ckernels, "_tried", False)
    monkeypatch.setattr(ckernels, "_loaded", None)
    assert ckernels.load() is None
    assert "could not compile" in ckernels.unavailable_reason()
    assert not list((tmp_path / "kernels").glob("*.tmp"))  # no half-written library left behind


@needs_kernels
def test_filter_streams_the_same_with_and_without_kernels(monkeypatch):
    import numpy as np

    from deeptracking.filter import DeepTrackingFilter
    from trackcmp.geometry import GridGeometry

    geom = GridGeometry(rows=9, cols=12, resolution_m=0.5, sensor_row=4, sensor_col=6)
    m = _model("gru3dilconvbias_48")
    with_kernels = DeepTrackingFilter(m, geom)
    monkeypatch.setenv("TRACKCMP_NO_C_KERNELS", "1")
    monkeypatch.setattr(ckernels, "_tried", False)
    monkeypatch.setattr(ckernels, "_loaded", None)
    without = DeepTrackingFilter(m, geom)
    assert with_kernels._fast.kernels is not None and without._fast.kernels is None
    rng = np.random.default_rng(0)
    for t in range(6):  # shown frames as uint8 and float, then blanked ones
        frame = None if t >= 3 else (rng.random((2, 9, 12)) < 0.4).astype(np.uint8 if t % 2 else np.float32)
        a, b = with_kernels.step(frame), without.step(frame)
        np.testing.assert_allclose(a, b, atol=1e-6)
