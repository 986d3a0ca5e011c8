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

Denormals.  Back-propagated through a window's 40 frames, a recurrent net's gradients shrink by
the gates' derivatives at every frame, and a few per cent of them fall below float32's smallest
normal (1.2e-38) into subnormals.  x86 cores compute on subnormals through a microcode assist, and
one subnormal lane slows a whole vector instruction: a float32 training step on the static worlds
took 1.7-4.7x as long with them on this CPU (benchmarks/RESULTS.md; the states, and so the filter,
hold none).  :func:`flush_denormals` sets the CPU to flush them to zero (FTZ/DAZ), as TensorFlow
does by default, and training turns it on; values that small change nothing a model learns (the
losses and gradient norms of those runs were equal to every digit printed).
"""

from __future__ import annotations

import ctypes
import ctypes.util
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


PRECISIONS = ("auto", "on", "off")


def resolve_precision(mode: bool | str, device: torch.device | str = "cpu", *, what: str = "training") -> bool:
    """Whether to run in bf16 for a ``--bf16`` choice: ``auto`` (the commands' default) where the hardware
    computes bf16 natively and float32 elsewhere, without a warning; ``on`` (or True) as
    :func:`resolve_bf16` (float32 with a warning where bf16 would be emulated); ``off`` (or False) float32."""
    if isinstance(mode, bool):
        return resolve_bf16(mode, device, what=what)
    if mode not in PRECISIONS:
        raise ValueError(f"bf16 must be auto, on or off; got {mode!r}")
    if mode == "auto":
        return native_bf16(device) or (torch.device(device).type == "cpu" and os.environ.get(FORCE_BF16_ENV) == "1")
    return resolve_bf16(mode == "on", device, what=what)


def precision_line(bf16: bool, device: torch.device | str = "cpu", what: str = "training") -> str:
    """The line a command prints at its start: which precision it runs in, and why."""
    device = torch.device(device)
    if device.type == "cpu":
        f = cpu_features()
        hw = "AMX" if f.get("amx_tile") else "AVX512-BF16" if f.get("avx512_bf16") else None
        where = f"this CPU has {hw}" if hw else "this CPU has neither AMX nor AVX512-BF16: bf16 would be emulated"
    else:
        where = f"{device} {'supports' if native_bf16(device) else 'lacks'} bf16"
    if bf16:
        return f"{what} in bf16 ({where}; --bf16 off for float32)"
    return f"{what} in float32 ({where}{'; --bf16 on for bf16' if hw and device.type == 'cpu' else ''})"


def flush_denormals(enabled: bool = True) -> bool:
    """Flush subnormal floats to zero on the CPU (x86 FTZ/DAZ, ARM FZ), for speed (see the module
    docstring), in this thread and in torch's intra-op worker threads; ``enabled=False`` computes on
    them again.  Returns whether the CPU supports the flag.  It stays as set for the rest of the process.

    The flag is per thread.  A thread inherits it from the thread that starts it, so workers started
    later flush too; torch's OpenMP workers, though, start at its first parallel operation and may
    already run.  Where torch uses GNU OpenMP (its Linux wheels bundle libgomp) the flag is therefore
    also set inside one parallel region of the GNU OpenMP runtime torch has loaded, whose team is
    torch's; elsewhere only threads started from here on get it.
    """
    if not torch.set_flush_denormal(bool(enabled)):
        return False
    if torch.get_num_threads() > 1:
        _flush_in_openmp_team(bool(enabled))
    return True


_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3  # glibc's mallopt parameters (malloc.h)


def reuse_freed_memory(mmap_threshold: int = 32 << 20, trim_threshold: int = 1 << 30) -> bool:
    """Have glibc's malloc serve blocks up to ``mmap_threshold`` bytes from its heap and keep up to
    ``trim_threshold`` bytes of freed heap, instead of mapping fresh pages for every large tensor
    and unmapping them when it is freed.  Returns whether it could (glibc only; a no-op elsewhere).

    Why: a training step allocates its activations and gradients afresh, a few MB a map (a bf16
    4 x 32 x 101 x 101 map is 2.6 MB), above glibc's default 128 kB mapping threshold, which adapts
    upwards only so far; each then arrives as new zero pages that the CPU faults in and fills
    (2026-12-25, the fused bf16 step of gru3dilconv_48 on 4 x 20 frames: 3,000-27,000 minor page
    faults a step and ~20 % more CPU time than with the heap reused, ~0.56 against ~0.68 s a step).
    Process-wide, like :func:`flush_denormals`; training turns it on.  The heap then holds on to its
    peak (what the step needs anyway).
    """
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    return bool(mallopt(_M_MMAP_THRESHOLD, int(mmap_threshold))) and bool(mallopt(_M_TRIM_THRESHOLD, int(trim_threshold)))


def _flush_in_openmp_team(enabled: bool) -> bool:
    """Set the flush flag in every thread of torch's GNU OpenMP team (True if it could)."""
    gomp_path = _loaded_library("libgomp")
    if gomp_path is None:
        return False
    try:
        gomp = ctypes.CDLL(gomp_path)  # already loaded by torch: the same runtime, the same thread pool
        region = ctypes.CFUNCTYPE(None, ctypes.c_void_p)
        body = region(lambda _data: torch.set_flush_denormal(enabled) and None)  # runs once in each team thread
        gomp.GOMP_parallel.argtypes = [region, ctypes.c_void_p, ctypes.c_uint, ctypes.c_uint]
        gomp.GOMP_parallel.restype = None
        gomp.GOMP_parallel(body, None, torch.get_num_threads(), 0)
        return True
    except (OSError, AttributeError):  # no such entry point: only threads started later get the flag
        return False


def _loaded_library(stem: str) -> str | None:
    """Path of a shared library of that name already mapped into this process (Linux), else None."""
    try:
        with open("/proc/self/maps") as maps:
            for line in maps:
                path = line.split(maxsplit=5)[-1].strip()
                if os.path.basename(path).startswith(stem) and ".so" in path:
                    return path
    except OSError:
        pass
    return None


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
