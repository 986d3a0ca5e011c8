"""What the hardware offers training and inference: native bf16, and a compiled training step.

bf16.  bfloat16 convolutions pay off only where the hardware computes in bf16: Intel AMX or
AVX512-BF16 on a CPU, or a CUDA GPU that supports it.  Elsewhere oneDNN emulates bf16 by
converting to float32 and back, which is *slower* than float32 (on a 2-core AVX-512 Xeon without
either: a 2048^3 bf16 matmul at 58 GFLOP/s against 232 float32, and a bf16 training step at 0.5x
the float32 one; benchmarks/RESULTS.md).  :func:`resolve_bf16` therefore turns a bf16 request into
float32 on such hardware, with a message saying why; ``TRACKCMP_FORCE_BF16=1`` keeps bf16 anyway
(for tests of the bf16 numerics on any machine).

Compiled step.  :class:`CompiledStep` runs a model's per-frame ``step`` through ``torch.compile``
(inductor), which fuses the elementwise work of the forward *and* of the backward (sigmoid, tanh,
lerp, the products of the gates) into generated C++ loops around the oneDNN convolutions: the
~25 % of a float32 training step that is elementwise.  The step, not the whole unrolled window, is
compiled: one small graph (about 20 s to compile on 2 cores, cached by inductor afterwards)
serves every frame and every window length.  Where compilation or the compiled call fails (no C++
compiler, an operator inductor lacks, an unsupported CPU), a RuntimeWarning says why and the
model's own eager step takes over, with the same numbers.
"""

from __future__ import annotations

import os
import warnings

import torch

FORCE_BF16_ENV = "TRACKCMP_FORCE_BF16"


def native_bf16(device: torch.device | str = "cpu") -> bool:
    """True where ``device`` computes bf16 natively (CPU: AMX tiles or AVX512-BF16; CUDA: bf16 support)."""
    device = torch.device(device)
    if device.type == "cuda":
        return bool(torch.cuda.is_available() and torch.cuda.is_bf16_supported())
    cpu = getattr(torch, "cpu", None)
    probes = ("_is_amx_tile_supported", "_is_avx512_bf16_supported")
    return any(bool(getattr(cpu, p, lambda: False)()) for p in probes)


def cpu_features() -> dict:
    """The CPU capabilities that decide the learned trackers' speed (for benchmark records)."""
    cpu = getattr(torch, "cpu", None)
    out = {"capability": torch.backends.cpu.get_cpu_capability()}
    for name in ("amx_tile", "avx512_bf16", "avx512", "vnni"):
        probe = getattr(cpu, f"_is_{name}_supported", None)
        out[name] = bool(probe()) if probe is not None else None
    return out


def resolve_bf16(requested: bool, device: torch.device | str = "cpu", *, what: str = "training") -> bool:
    """Whether to run in bf16: ``requested`` unless the hardware would only emulate it (then a
    RuntimeWarning says so and float32 is used); ``TRACKCMP_FORCE_BF16=1`` keeps the request."""
    if not requested or native_bf16(device) or os.environ.get(FORCE_BF16_ENV) == "1":
        return bool(requested)
    feats = cpu_features() if torch.device(device).type == "cpu" else {}
    where = (f"this CPU ({feats.get('capability')}) has neither AMX nor AVX512-BF16" if feats
             else f"{device} does not support bf16")
    warnings.warn(f"--bf16 asked for, but {where}: bf16 would be emulated and slower than float32, so "
                  f"{what} runs in float32 (set {FORCE_BF16_ENV}=1 to keep bf16)", RuntimeWarning, stacklevel=2)
    return False


class CompiledStep:
    """``model.step`` through ``torch.compile``, falling back to the eager step on any failure.

    Call it as the step: ``y, state = compiled(x, state)``.  Only training forwards (grad enabled)
    use the compiled graph; no-grad calls (validation) take the eager step, so that they trigger no
    second compilation.  ``active`` is False once it has fallen back (and ``reason`` says why).
    """

    def __init__(self, model: torch.nn.Module):
        self.model = model
        self.active = True
        self.reason: str | None = None
        try:
            self._compiled = torch.compile(model.step, dynamic=False)
        except Exception as e:  # noqa: BLE001 - torch.compile itself unavailable (e.g. an unsupported Python)
            self._fall_back(e)

    def _fall_back(self, e: BaseException) -> None:
        self.active = False
        first = (str(e).strip().splitlines() or [type(e).__name__])[0]
        self.reason = f"{type(e).__name__}: {first}"
        warnings.warn(f"the compiled training step failed ({self.reason}); training goes on with the eager step "
                      f"(same numbers, slower)", RuntimeWarning, stacklevel=3)

    def __call__(self, x: torch.Tensor, state):
        if self.active and torch.is_grad_enabled():
            try:
                return self._compiled(x, state)
            except Exception as e:  # noqa: BLE001 - inductor raises many kinds (BackendCompilerFailed, CppCompileError, ...)
                self._fall_back(e)
        return self.model.step(x, state)
