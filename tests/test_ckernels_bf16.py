"""The bf16 step's C kernels (deeptracking/gru_bf16.c) against a torch emulation of the same roundings,
and against the float32 model; and the ``--bf16 auto`` choice."""

from dataclasses import replace

import pytest
import torch
from torch.nn import functional as F

from deeptracking import accel, ckernels
from deeptracking.fast import FastGRUStep
from deeptracking.models import DeepTrackingGRU, build_model, get_spec, init_state

kernels = ckernels.load()
native = kernels is not None and bool(kernels.dt_bf16_supported())
needs_bf16_kernels = pytest.mark.skipif(not native, reason="the bf16 C kernels need a compiler targeting AVX512-BF16")
cl = torch.channels_last
bf = torch.bfloat16


def _model(spec, shape, seed=1):
    torch.manual_seed(seed)
    m = DeepTrackingGRU(spec, shape).eval() if not isinstance(spec, str) else build_model(spec, shape).eval()
    with torch.no_grad():
        for n, p in m.named_parameters():
            p.add_(torch.randn_like(p) * (0.5 if n.endswith("_map") else 0.1))
    return m.to(memory_format=cl)


def _r(t):
    """Rounded to bf16 (nearest even) and back: what the kernels store."""
    return t.to(bf).float()


def emulated_step(model, x, state):
    """What gru_bf16.c computes, in float32 torch: bf16 convolution inputs, weights, bias maps (+ bias)
    and z; float32 accumulation, state and update; r h from the bf16 copy of h."""
    new, inp = [], _r(x)
    for cell, h in zip(model.cells, state):
        C, pad, d = cell.hidden_channels, cell.gates.padding, cell.dilation

        def conv(conv_in, conv, bias_map):
            y = F.conv2d(conv_in, _r(conv.weight), None, padding=pad, dilation=d)
            start = conv.bias.view(1, -1, 1, 1) if bias_map is None else _r(bias_map + conv.bias.view(1, -1, 1, 1))
            return y + start

        hb = _r(h)
        g = torch.sigmoid(conv(torch.cat([inp, hb], 1), cell.gates, cell.gates_map))
        z, r = _r(g[:, :C]), g[:, C:]
        c = torch.tanh(conv(torch.cat([inp, _r(r * hb)], 1), cell.candidate, cell.candidate_map))
        h_new = h + z * (c - h)
        new.append(h_new)
        inp = _r(h_new)
    dec = torch.cat(new, 1) if model.spec.decode == "all" else new[-1]
    y = F.conv2d(dec, model.decoder.weight, model.decoder.bias)
    if model.decoder_map is not None:
        y = y + model.decoder_map
    return y, new


@needs_bf16_kernels
@pytest.mark.parametrize("arch", ["gru3dilconvbias_48", "gru3dilconvbias_16", "gru3dilconv_48"])
@pytest.mark.parametrize("shape", [(9, 12), (13, 37)], ids=["one-block", "blocks-and-remainder"])
def test_bf16_kernel_step_equals_its_emulation_over_a_batch(arch, shape):
    m = _model(arch, shape)
    step = FastGRUStep(m, dtype=bf, kernels=True)
    assert step.kernels is not None
    torch.manual_seed(3)
    with torch.inference_mode():
        ref = [torch.randn(2, C, *shape) * 0.5 for C in m.state_channels]  # two images, non-zero states
        ours = [s.clone().contiguous(memory_format=cl) for s in ref]
        for t in range(5):
            x = (torch.rand(2, 2, *shape) > 0.5).float() if t < 3 else torch.zeros(2, 2, *shape)
            a, ref = emulated_step(m, x, ref)
            b, ours = step(x, ours)
            # the same roundings; only the summation order and the exp/reciprocal approximations
            # differ, and where they do a bf16 rounding may flip by one unit (0.4 %) and spread a
            # little through the next convolutions: rare small differences, never a misplaced pixel
            for got, want in [(b, a)] + list(zip(ours, ref)):
                err = (got - want).abs()
                assert err.max() < 2e-2 and err.mean() < 1e-4 and (err > 1e-3).float().mean() < 0.01


@needs_bf16_kernels
def test_bf16_kernel_step_follows_the_float32_model_over_a_long_stream():
    shape = (21, 19)
    m = _model("gru3dilconvbias_48", shape)
    step = FastGRUStep(m, dtype=bf)
    torch.manual_seed(4)
    with torch.inference_mode():
        s32, s16 = init_state(m, 1, memory_format=cl), init_state(m, 1, memory_format=cl)
        worst = 0.0
        for t in range(60):  # 40 shown, 20 blanked: a float32 state does not accumulate bf16 rounding
            x = ((torch.rand(1, 2, *shape) > 0.5).float() if t < 40 else torch.zeros(1, 2, *shape)).contiguous(memory_format=cl)
            a, s32 = m.step(x, s32)
            b, s16 = step(x, s16)
            worst = max(worst, (torch.sigmoid(b) - torch.sigmoid(a)).abs().max().item())
    assert all(s.dtype == torch.float32 for s in s16) and b.dtype == torch.float32
    assert worst < 0.03


@needs_bf16_kernels
def test_a_state_not_its_own_is_loaded_into_the_bf16_buffers():
    """A fresh or warped state (the STM's) is copied into the float32 states and the bf16 gate inputs:
    handing back clones must give what handing back the step's own views gives."""
    shape = (9, 12)
    m = _model("gru3dilconvbias_48", shape)
    own, copied = FastGRUStep(m, dtype=bf), FastGRUStep(m, dtype=bf)
    torch.manual_seed(5)
    with torch.inference_mode():
        sa = [torch.randn(1, C, *shape).contiguous(memory_format=cl) for C in m.state_channels]
        sb = [s.clone() for s in sa]
        for _ in range(4):
            x = (torch.rand(1, 2, *shape) > 0.5).float()
            a, sa = own(x, sa)
            b, sb = copied(x, sb)
            sb = [s.clone() for s in sb]
            assert torch.equal(a, b)


@needs_bf16_kernels
def test_bf16_kernels_refuse_another_grid_and_leave_other_widths_to_torch():
    step = FastGRUStep(_model("gru3dilconvbias_48", (9, 12)), dtype=bf, kernels=True)
    state = [torch.zeros(1, 16, 10, 12)] * 3
    with torch.inference_mode(), pytest.raises(ValueError, match=r"\(B, 2, 9, 12\) expected; got \(1, 2, 10, 12\)"):
        step(torch.zeros(1, 2, 10, 12), state)
    odd = _model(replace(get_spec("gru3dilconvbias_48"), hidden=(5, 7, 3)), (9, 12))
    assert FastGRUStep(odd, dtype=bf).kernels is None  # the torch bf16 path
    with pytest.raises(RuntimeError, match="16 maps"):
        FastGRUStep(odd, dtype=bf, kernels=True)


def test_bf16_auto_picks_bf16_only_where_the_hardware_has_it(monkeypatch):
    monkeypatch.delenv(accel.FORCE_BF16_ENV, raising=False)
    monkeypatch.setattr(accel, "native_bf16", lambda device="cpu": True)
    assert accel.resolve_precision("auto") is True and accel.resolve_precision("off") is False
    monkeypatch.setattr(accel, "native_bf16", lambda device="cpu": False)
    assert accel.resolve_precision("auto") is False  # silently: auto is the default
    with pytest.warns(RuntimeWarning, match="emulated"):
        assert accel.resolve_precision("on") is False
    with pytest.raises(ValueError, match="auto, on or off"):
        accel.resolve_precision("yes")


def test_the_precision_line_says_what_runs_and_why(monkeypatch):
    monkeypatch.setattr(accel, "cpu_features", lambda: {"amx_tile": False, "avx512_bf16": True})
    assert accel.precision_line(True, "cpu") == "training in bf16 (this CPU has AVX512-BF16; --bf16 off for float32)"
    assert "float32" in accel.precision_line(False, "cpu") and "--bf16 on" in accel.precision_line(False, "cpu")
    monkeypatch.setattr(accel, "cpu_features", lambda: {"amx_tile": False, "avx512_bf16": False})
    assert "emulated" in accel.precision_line(False, "cpu", "the filter")


def test_learned_trackers_record_the_precision_they_ran_in(monkeypatch, tmp_path):
    """evaluate/compare --bf16 reaches the learned trackers; each tracker's info says which it ran in."""
    from deeptracking.checkpoint import save_checkpoint
    from trackcmp.evaluation import registry
    from trackcmp.geometry import GridGeometry

    geom = GridGeometry(rows=9, cols=12, resolution_m=0.5, sensor_row=4, sensor_col=6)
    m = build_model("gru3dilconv_16", geom.shape)
    path = tmp_path / "tiny.pt"
    save_checkpoint(path, {"architecture": "gru3dilconv_16", "stm": False, "geometry": geom.to_dict(),
                           "model": m.state_dict(), "step": 0})
    for mode, native_hw, want in [("auto", True, "bf16"), ("auto", False, "float32"), ("off", True, "float32")]:
        monkeypatch.setattr(accel, "native_bf16", lambda device="cpu", v=native_hw: v)
        _, tr, info = registry.build_tracker(f"deeptracking={path}", geom, bf16=mode)
        assert info["precision"] == want and tr.bf16 == (want == "bf16")
