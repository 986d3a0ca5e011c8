"""The fused (deeptracking.fused) and compiled (deeptracking.accel) training paths against the reference
autograd path, and the fallbacks where the hardware or the compiler cannot serve them."""

import warnings

import numpy as np
import pytest
import torch

from deeptracking import accel, fused
from deeptracking.models import build_model
from deeptracking.recurrence import Unrolled
from deeptracking.loss import masked_bce
from trackcmp.geometry import GridGeometry

GEOM = GridGeometry(rows=20, cols=22, resolution_m=0.5, sensor_row=10, sensor_col=11)


def _data(B=2, T=6, seed=0):
    g = torch.Generator().manual_seed(seed)
    vis = (torch.rand(B, T, GEOM.rows, GEOM.cols, generator=g) < 0.7).float()
    occ = (torch.rand(B, T, GEOM.rows, GEOM.cols, generator=g) < 0.3).float() * vis
    inputs = torch.stack([vis, occ], dim=2)
    inputs[:, T // 2 :] = 0  # blanked frames
    ego = torch.zeros(B, T, 3, dtype=torch.float64)
    ego[:, 1:, 0] = 0.4  # metres per frame: the STM warps by almost a cell
    ego[:, 1:, 2] = 0.05
    return inputs, occ, vis, ego


def _loss_and_grads(arch, stm, fused_path, precision, seed=0, compiled=False):
    torch.manual_seed(1)
    model = build_model(arch, GEOM.shape)
    with torch.no_grad():  # non-zero bias maps, so that their gradients and additions are tested
        for n, p in model.named_parameters():
            if n.endswith("_map"):
                p.normal_(0, 0.3)
    net = Unrolled(model, GEOM, stm=stm, fused=fused_path, compiled=compiled)
    inputs, target, weight, ego = _data(seed=seed)
    bf16 = precision == "bf16"
    with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
        logits = net(inputs.to(torch.bfloat16) if bf16 else inputs, ego)
    loss = masked_bce(logits, target, weight).mean()
    loss.backward()
    return float(loss.detach()), {n: p.grad.detach().clone() for n, p in model.named_parameters()}


def _rel(a, b):
    return float((a.float() - b.float()).norm() / b.float().norm().clamp_min(1e-12))


@pytest.mark.parametrize("arch", ["gru3dilconv_48", "gru3dilconvbias_16", "gru3dilconvfb_48"])
@pytest.mark.parametrize("stm", [False, True])
def test_fused_matches_reference_float32(arch, stm):
    loss_ref, g_ref = _loss_and_grads(arch, stm, False, "float32")
    loss_f, g_f = _loss_and_grads(arch, stm, True, "float32")
    assert loss_f == pytest.approx(loss_ref, rel=1e-6)
    assert set(g_f) == set(g_ref)
    for n in g_ref:
        assert _rel(g_f[n], g_ref[n]) < 1e-4, n  # float32 rounding of a different summation order


@pytest.mark.parametrize("arch", ["gru3dilconv_48", "gru3dilconvbias_16", "gru3dilconvfb_48"])
@pytest.mark.parametrize("stm", [False, True])
def test_fused_matches_reference_bf16(arch, stm, monkeypatch):
    # the same precision on both sides: bf16 inputs and state, bf16 convolutions (autocast for the reference);
    # the fused side is the path train --bf16 takes: one node a frame with the C kernels where they build
    monkeypatch.setenv(accel.FORCE_BF16_ENV, "1")
    loss_ref, g_ref = _loss_and_grads(arch, stm, False, "bf16")
    loss_f, g_f = _loss_and_grads(arch, stm, True, "bf16")
    assert loss_f == pytest.approx(loss_ref, rel=1e-2)
    for n in g_ref:
        assert _rel(g_f[n], g_ref[n]) < 5e-2, n  # bf16 has 8 mantissa bits; orders of rounding differ
    # and bf16 stays near float32
    loss_32, g_32 = _loss_and_grads(arch, stm, False, "float32")
    assert loss_f == pytest.approx(loss_32, rel=2e-2)
    for n in g_32:
        assert _rel(g_f[n], g_32[n]) < 1e-1, n


def _kernels_or_skip():
    from deeptracking import trainkernels

    if fused.kernels_for(torch.bfloat16) is None:
        pytest.skip(f"bf16 training kernels unavailable: {trainkernels.unavailable_reason()}")


@pytest.mark.parametrize("arch", ["gru3dilconv_48", "gru3dilconvbias_16", "gru3dilconvfb_48"])
@pytest.mark.parametrize("stm", [False, True])
def test_bf16_kernels_match_the_torch_operations(arch, stm, monkeypatch):
    # the per-frame node with the C kernels against the per-cell node's torch operations, both bf16:
    # the same arithmetic, rounded in other places (measured: loss to 1e-5, gradients to 0.6 % at worst)
    monkeypatch.setenv(accel.FORCE_BF16_ENV, "1")
    _kernels_or_skip()
    loss_k, g_k = _loss_and_grads(arch, stm, True, "bf16")
    monkeypatch.setattr(fused, "kernels_for", lambda dtype, device="cpu": None)
    loss_t, g_t = _loss_and_grads(arch, stm, True, "bf16")
    assert loss_k == pytest.approx(loss_t, rel=1e-3)
    for n in g_t:
        assert _rel(g_k[n], g_t[n]) < 2e-2, n


@pytest.mark.parametrize("kernels", [True, False])
@pytest.mark.parametrize("stm", [False, True])
def test_bf16_training_step_matches_float32(stm, kernels, monkeypatch):
    """One training step as train --bf16 runs it (training_loss, the path TrainConfig.use_fused picks)
    against the float32 reference step: loss within 2 %, every parameter gradient within 10 %
    (relative L2; measured 0.5-2 % on these data), the gradients float32 (the master weights')."""
    from deeptracking.config import TrainConfig
    from deeptracking.loss import training_loss

    monkeypatch.setenv(accel.FORCE_BF16_ENV, "1")
    if kernels:
        _kernels_or_skip()
    else:
        monkeypatch.setattr(fused, "kernels_for", lambda dtype, device="cpu": None)
    inputs, target, weight, ego = _data()

    class _B:  # the fields of a Batch that training_loss reads
        pass

    b = _B()
    b.inputs, b.target, b.weight, b.egomotion = inputs, target, weight, ego
    out = {}
    for bf16 in (False, True):
        cfg = TrainConfig(arch="gru3dilconvbias_16", stm=stm, bf16=bf16)
        assert cfg.use_fused is bf16  # the bf16 default is the fused path
        torch.manual_seed(1)
        model = build_model(cfg.arch, GEOM.shape)
        with torch.no_grad():
            for n, p in model.named_parameters():
                if n.endswith("_map"):
                    p.normal_(0, 0.3)
        net = Unrolled(model, GEOM, stm=stm, fused=cfg.use_fused)
        loss = training_loss(net, b, cfg)
        loss.backward()
        out[bf16] = (float(loss.detach()), {n: p.grad for n, p in model.named_parameters()})
    (l32, g32), (l16, g16) = out[False], out[True]
    assert l16 == pytest.approx(l32, rel=2e-2)
    for n in g32:
        assert g16[n].dtype == torch.float32, n
        assert _rel(g16[n], g32[n]) < 1e-1, n


def test_bf16_fused_window_casts_the_weights_once_and_keeps_channels_last_maps(monkeypatch):
    monkeypatch.setenv(accel.FORCE_BF16_ENV, "1")
    _kernels_or_skip()
    calls, states = [], []
    real_prepare, real_step = fused.prepare, fused.gru_step

    def counting_prepare(model, dtype):
        calls.append(dtype)
        return real_prepare(model, dtype)

    def recording_step(model, x, state, prepared=None):
        y, new = real_step(model, x, state, prepared)
        states.append(new)
        return y, new

    monkeypatch.setattr(fused, "prepare", counting_prepare)
    monkeypatch.setattr(fused, "gru_step", recording_step)
    net = Unrolled(build_model("gru3dilconv_48", GEOM.shape), GEOM, fused=True)
    inputs = _data(T=6)[0].to(torch.bfloat16)
    net(inputs).float().sum().backward()
    assert calls == [torch.bfloat16]  # one cast of the master weights for the window's six frames
    assert len(states) == 6 and all(h.is_contiguous(memory_format=torch.channels_last) for st in states for h in st)
    assert all(p.grad.dtype == torch.float32 for p in net.model.parameters())


def test_train_config_picks_the_fused_path_for_bf16_by_default():
    from deeptracking.config import TrainConfig

    assert TrainConfig(bf16=True).use_fused and not TrainConfig().use_fused
    assert not TrainConfig(bf16=True, compile=True).use_fused  # compiled: the step torch.compile builds
    assert not TrainConfig(bf16=True, fused=False).use_fused  # --reference
    assert TrainConfig(fused=True).use_fused


def test_fused_path_is_used_only_for_convgru_stacks():
    assert fused.supports(build_model("gru3_16_a", GEOM.shape))
    assert not fused.supports(build_model("rnn16", GEOM.shape))
    assert not Unrolled(build_model("rnn16", GEOM.shape), GEOM, fused=True).fused
    assert Unrolled(build_model("gru3dilconv_16", GEOM.shape), GEOM, fused=True).fused


def test_fused_cell_refuses_mixed_dtypes():
    cell = build_model("gru3dilconv_16", GEOM.shape).cells[0]
    x = torch.zeros(1, 2, *GEOM.shape, dtype=torch.bfloat16)
    with pytest.raises(ValueError, match="one dtype"):
        fused.cell_forward(cell, x, torch.zeros(1, 16, *GEOM.shape))


def test_fused_cell_input_gradient_matches_autograd():
    # the first layer's input gradient is not needed in training, but a deeper cell's is: check it directly
    torch.manual_seed(0)
    cell = build_model("gru3dilconvbias_16", GEOM.shape).cells[1]
    x = torch.randn(2, 16, *GEOM.shape, requires_grad=True)
    h = torch.randn(2, 16, *GEOM.shape, requires_grad=True)
    up = torch.randn(2, 16, *GEOM.shape)
    (cell(x, h) * up).sum().backward()
    gx, gh = x.grad.clone(), h.grad.clone()
    x.grad = h.grad = None
    (fused.cell_forward(cell, x, h) * up).sum().backward()
    np.testing.assert_allclose(x.grad.numpy(), gx.numpy(), rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(h.grad.numpy(), gh.numpy(), rtol=1e-4, atol=1e-5)


def test_a_failing_fused_step_falls_back_to_the_reference_path_with_a_warning(monkeypatch):
    torch.manual_seed(0)
    model = build_model("gru3dilconv_16", GEOM.shape)
    inputs = _data()[0]
    expect = Unrolled(model, GEOM, fused=False)(inputs)

    def broken(*a, **k):
        raise RuntimeError("\"convolution_backward\" not implemented for 'BFloat16'\nmore detail")

    monkeypatch.setattr(fused, "gru_step", broken)
    net = Unrolled(model, GEOM, fused=True)
    with pytest.warns(RuntimeWarning, match="not implemented for 'BFloat16'.*reference autograd path"):
        got = net(inputs)
    assert not net.fused  # and it stays on the reference path, without warning again
    torch.testing.assert_close(got, expect)


# ------------------------------------------------------------------------------------------------
# The compiled step (torch.compile of the model's step; one inductor compilation per case, ~20 s cold)


@pytest.mark.parametrize("arch, stm, precision", [  # two compilations cover: bias maps or none, STM or none, both precisions
    ("gru3dilconvbias_16", True, "float32"),
    ("gru3dilconv_16", False, "bf16"),
])
def test_compiled_step_matches_reference(arch, stm, precision, monkeypatch):
    monkeypatch.setenv(accel.FORCE_BF16_ENV, "1")  # the bf16 numerics on any CPU
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)  # a fallback would make this test vacuous
        loss_c, g_c = _loss_and_grads(arch, stm, False, precision, compiled=True)
    loss_ref, g_ref = _loss_and_grads(arch, stm, False, precision)
    tol_loss, tol_grad = (1e-5, 1e-4) if precision == "float32" else (1e-2, 5e-2)
    assert loss_c == pytest.approx(loss_ref, rel=tol_loss)
    assert set(g_c) == set(g_ref)
    for n in g_ref:
        assert _rel(g_c[n], g_ref[n]) < tol_grad, n


def test_failed_compile_falls_back_to_the_eager_step_with_a_message(monkeypatch):
    def broken(fn, **kwargs):
        def call(*a, **k):
            raise RuntimeError("CppCompileError: no C++ compiler found\nmore lines")
        return call

    loss_ref, g_ref = _loss_and_grads("gru3dilconvbias_16", True, False, "float32")
    monkeypatch.setattr(torch, "compile", broken)
    with pytest.warns(RuntimeWarning, match="compiled training step failed .*no C\\+\\+ compiler found.*eager step"):
        loss_c, g_c = _loss_and_grads("gru3dilconvbias_16", True, False, "float32", compiled=True)
    assert loss_c == loss_ref
    for n in g_ref:
        assert torch.equal(g_c[n], g_ref[n]), n


def test_compiled_and_fused_are_alternatives():
    from deeptracking.config import TrainConfig

    with pytest.raises(ValueError, match="not both"):
        Unrolled(build_model("gru3dilconv_16", GEOM.shape), GEOM, fused=True, compiled=True)
    with pytest.raises(ValueError, match="fused and compile exclude each other"):  # the fields (train says --fused, --compile)
        TrainConfig(fused=True, compile=True).validate()


def test_validation_forwards_do_not_use_the_compiled_graph(monkeypatch):
    calls = []

    def counting(fn, **kwargs):
        def call(*a, **k):
            calls.append(1)
            return fn(*a, **k)
        return call

    monkeypatch.setattr(torch, "compile", counting)
    net = Unrolled(build_model("gru3dilconv_16", GEOM.shape), GEOM, compiled=True)
    inputs = _data(T=3)[0]
    with torch.no_grad():
        net(inputs)
    assert calls == []  # no-grad forwards (validation) take the eager step: no second compilation
    net(inputs)
    assert len(calls) == 3


# ------------------------------------------------------------------------------------------------
# bf16 only where the hardware computes it


def test_bf16_request_on_hardware_without_native_bf16_runs_float32_with_a_message(monkeypatch):
    monkeypatch.delenv(accel.FORCE_BF16_ENV, raising=False)
    monkeypatch.setattr(accel, "native_bf16", lambda device="cpu": False)
    with pytest.warns(RuntimeWarning, match="neither AMX nor AVX512-BF16.*training runs in float32"):
        assert accel.resolve_bf16(True, "cpu") is False
    assert accel.resolve_bf16(False, "cpu") is False
    monkeypatch.setenv(accel.FORCE_BF16_ENV, "1")
    assert accel.resolve_bf16(True, "cpu") is True
    monkeypatch.setattr(accel, "native_bf16", lambda device="cpu": True)
    monkeypatch.delenv(accel.FORCE_BF16_ENV)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert accel.resolve_bf16(True, "cpu") is True


def test_native_bf16_reads_the_cpu_probes(monkeypatch):
    monkeypatch.setattr(torch.cpu, "_is_amx_tile_supported", lambda: False, raising=False)
    monkeypatch.setattr(torch.cpu, "_is_avx512_bf16_supported", lambda: False, raising=False)
    assert accel.native_bf16("cpu") is False
    monkeypatch.setattr(torch.cpu, "_is_avx512_bf16_supported", lambda: True, raising=False)
    assert accel.native_bf16("cpu") is True
    assert set(accel.cpu_features()) >= {"capability", "amx_tile", "avx512_bf16"}


def test_reuse_freed_memory_sets_glibc_malloc_and_is_a_no_op_elsewhere(monkeypatch):
    import ctypes
    import platform

    if platform.system() == "Linux" and platform.libc_ver()[0] == "glibc":
        assert accel.reuse_freed_memory() is True

    def no_libc(*a, **k):
        raise OSError("no such library")

    monkeypatch.setattr(ctypes, "CDLL", no_libc)
    assert accel.reuse_freed_memory() is False
