"""The fused elementwise C kernels of the float32 ConvGRU step (``gru_kernels.c``), built on first use.

Why C: after its convolutions, a float32 step of gru3dilconvbias_48 spent about 1 ms of its
~4.4 ms in eight separate elementwise passes per layer (bias maps, sigmoid, r * h, tanh, the
update, two copies, the decoder), each streaming the maps through memory; the two fused
kernels of a layer do the same arithmetic in a third of the time (``benchmarks/bench_deeptracking.py``).

How: the source ships in the package and is compiled once per machine with the system C compiler
(``$CC``, else ``cc``) and OpenMP, into ``$TRACKCMP_CACHE/kernels`` (default ``~/.cache/trackcmp``),
keyed by the source, the flags, the compiler and the CPU; the build writes a temporary file and
renames it, so concurrent first uses are safe.  Loaded into a process that already holds torch's
``libgomp``, the kernels run in torch's own OpenMP threads.

:func:`load` returns ``None`` (and the step keeps its torch path, with the same numbers) where no
compiler or OpenMP is found, on a build failure, or when ``TRACKCMP_NO_C_KERNELS=1``;
:func:`unavailable_reason` says why.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import platform
import shutil
import subprocess
import tempfile
from pathlib import Path

import torch

SOURCE = Path(__file__).with_name("gru_kernels.c")
MATH = Path(__file__).with_name("gru_math.h")  # #included by every kernel source
INCLUDED = (Path(__file__).with_name("gru_bf16.c"), MATH)  # #included by SOURCE: part of the build's key
VERSION = 3  # dt_version() of the source this module speaks to

# -ffinite-math-only and -fno-signed-zeros let the compiler vectorise the clamps of exp (min/max);
# the kernels' inputs are convolutions of checked, finite frames.  No -ffast-math: in a shared
# library, GCC < 13 would link crtfastmath.o, which flushes denormals process-wide on load.
FLAG_SETS = (
    ["-O3", "-march=native", "-mprefer-vector-width=512"],
    ["-O3", "-march=native"],
    ["-O3"],
)
COMMON_FLAGS = ["-fno-math-errno", "-fno-trapping-math", "-ffinite-math-only", "-fno-signed-zeros",
                "-ffp-contract=fast", "-fopenmp", "-fPIC", "-shared"]

_L, _I, _P = ctypes.c_long, ctypes.c_int, ctypes.c_void_p
_SIGNATURES = {
    "dt_gru_gates": [_L, _L, _I, _P, _L, _P, _P, _L, _P, _L],
    "dt_gru_update": [_L, _L, _I, _P, _L, _P, _P, _L, _P, _L, _P, _L, _P, _L, _P, _P],
    "dt_copy2": [_L, _L, _I, _P, _L, _L, _L, _P, _L, _P, _L],
}
# The bf16 step (gru_bf16.c): present in every build, working only where dt_bf16_supported() is 1.
class BF16Layer(ctypes.Structure):
    """One layer's operands of ``dt_bf16_step`` (``dt_bf16_layer`` in gru_bf16.c, field for field)."""

    _fields_ = [(name, ctypes.c_long) for name in ("d", "ps", "wp", "ci", "C")] + [
        (name, ctypes.c_void_p) for name in ("B", "wg", "wc", "bg", "bc", "mg", "mc", "h", "wdec")]


_BF16_SIGNATURES = {
    "dt_bf16_step": ([_L, _I, _I, _I, ctypes.POINTER(BF16Layer), _P, _P, _L, _L, _L, _P], _I),
}

_loaded: ctypes.CDLL | None = None
_reason: str | None = None
_tried = False


def cache_dir() -> Path:
    return Path(os.environ.get("TRACKCMP_CACHE", Path.home() / ".cache" / "trackcmp")) / "kernels"


def _cpu_signature() -> str:
    """What -march=native depends on: the CPU's model and feature flags."""
    try:
        with open("/proc/cpuinfo") as f:
            lines = [ln for ln in f if ln.startswith(("model name", "flags", "Features", "CPU part"))]
        return "".join(sorted(set(lines)))
    except OSError:
        return platform.processor() + platform.machine()


def _compiler() -> str | None:
    cc = os.environ.get("CC") or "cc"
    return shutil.which(cc.split()[0]) and cc


def _build(cc: str, source: Path, included: tuple = (), stem: str | None = None) -> Path:
    """The library of ``source`` (and the files it #includes, part of the cache key) for the first
    flag set that compiles: a cached one if any flag set was built before on this machine, else
    compiled now.  (Its own temp file per build, not trackcmp.atomic's fixed ``.partial`` name: two
    processes may compile at once.)"""
    stem = stem or source.stem
    src = b"\0".join(p.read_bytes() for p in (source, *included))
    version = subprocess.run([*cc.split(), "--version"], capture_output=True, text=True, timeout=30).stdout
    common = b"\0".join([src, version.encode(), _cpu_signature().encode(), torch.__version__.encode()])
    candidates = []
    for flags in FLAG_SETS:
        args = flags + COMMON_FLAGS
        key = hashlib.sha256(common + b"\0" + " ".join(args).encode()).hexdigest()[:16]
        candidates.append((flags, args, cache_dir() / f"{stem}-{key}.so"))
    for _, _, out in candidates:
        if out.exists():
            return out
    errors = []
    for flags, args, out in candidates:
        out.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=out.name + ".", suffix=".tmp", dir=out.parent)
        os.close(fd)
        try:
            r = subprocess.run([*cc.split(), *args, str(source), "-o", tmp], capture_output=True, text=True, timeout=120)
            if r.returncode == 0:
                os.replace(tmp, out)
                return out
            errors.append(f"{' '.join(flags)}: {r.stderr.strip()[-300:]}")
        finally:
            if os.path.exists(tmp):
                os.unlink(tmp)
    raise RuntimeError(f"could not compile {source.name}: " + " | ".join(errors))


def open_library(source: Path, version_symbol: str, version: int, signatures: dict, included: tuple = ()):
    """``(library, None)``, or ``(None, why)`` where it cannot be built or loaded: the kernels are
    switched off (``TRACKCMP_NO_C_KERNELS=1``), no compiler, a failed build, another interface
    version.  signatures: ``{function: (argtypes, restype)}``.  Shared by this module and
    :mod:`deeptracking.trainkernels`."""
    if os.environ.get("TRACKCMP_NO_C_KERNELS", "") not in ("", "0"):
        return None, "disabled by TRACKCMP_NO_C_KERNELS"
    if platform.system() not in ("Linux", "Darwin"):
        return None, f"not built on {platform.system()}"
    cc = _compiler()
    if not cc:
        return None, "no C compiler (set CC, or install gcc/clang)"
    try:
        lib = ctypes.CDLL(str(_build(cc, source, included)))
        probe = getattr(lib, version_symbol)
        probe.restype = ctypes.c_int
        if probe() != version:
            raise RuntimeError(f"kernel version {probe()} != {version}")
        for name, (argtypes, restype) in signatures.items():
            fn = getattr(lib, name)
            fn.argtypes = argtypes
            fn.restype = restype
    except (OSError, RuntimeError, subprocess.SubprocessError) as e:
        return None, str(e)
    return lib, None


def load() -> ctypes.CDLL | None:
    """The compiled kernels, or ``None`` where they cannot be built (see :func:`unavailable_reason`)."""
    global _loaded, _reason, _tried
    if not _tried:
        _tried = True
        signatures = {name: (argtypes, None) for name, argtypes in _SIGNATURES.items()}
        signatures |= {"dt_bf16_supported": ([], ctypes.c_int), **_BF16_SIGNATURES}
        _loaded, _reason = open_library(SOURCE, "dt_version", VERSION, signatures, INCLUDED)
    return _loaded


def unavailable_reason() -> str | None:
    """Why :func:`load` returned ``None`` (``None`` if it has not been called or succeeded)."""
    return _reason


def pixel_stride(t: torch.Tensor) -> int:
    """Floats between consecutive pixels of a channels-last float32 CPU view whose pixels are evenly
    spaced across rows and images (every buffer of the fast step); raises otherwise, since the
    kernels address pixel p at ``t.data_ptr() + p * stride``."""
    B, C, H, W = t.shape
    s = t.stride()
    if t.dtype != torch.float32 or t.device.type != "cpu" or s[1] != 1 or s[2] != W * s[3] or (B > 1 and s[0] != H * s[2]):
        raise ValueError(f"not an evenly spaced channels-last float32 CPU view: shape {tuple(t.shape)}, strides {s}, {t.dtype}")
    return s[3]
