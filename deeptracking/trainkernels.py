"""The fused elementwise C kernels of the bf16 ConvGRU training step (``gru_train_bf16.c``), built on first use.

Why: see the C source; the fused training path (:mod:`deeptracking.fused`) runs its bf16 cells
on channels-last maps through these five passes instead of about a dozen torch operations.

How: as :mod:`deeptracking.ckernels` (the same compiler, flags and cache, a library of its own):
compiled once per machine with the system C compiler and OpenMP, cached, loaded with ctypes.
:func:`load` returns ``None`` where they cannot be built, or when ``TRACKCMP_NO_C_KERNELS=1``
(then the fused path keeps its torch operations, with the same arithmetic);
:func:`unavailable_reason` says why.  The kernels are plain C (bf16 converted with integer
arithmetic), so they also run on CPUs without native bf16 (``TRACKCMP_FORCE_BF16=1``).
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import platform
import subprocess
import tempfile
from pathlib import Path

import torch

from .ckernels import COMMON_FLAGS, FLAG_SETS, _compiler, _cpu_signature, cache_dir

SOURCE = Path(__file__).with_name("gru_train_bf16.c")
VERSION = 4  # dt_train_version() of the source this module speaks to

_L, _I, _P = ctypes.c_long, ctypes.c_int, ctypes.c_void_p
_SIGNATURES = {
    "dt_train_fwd_gates": [_L, _L, _I, _I, _P, _L, _P, _P, _L, _P, _L, _P, _L],
    "dt_train_fwd_update": [_L, _L, _I, _P, _L, _P, _P, _L, _P, _L, _P, _L, _P, _L],
    "dt_train_bwd_update": [_L, _I, _P, _L, _P, _L, _P, _L, _P, _P, _P, _L, _P, _L, _P, _L, _P, _P, _P],
    "dt_train_bwd_reset": [_L, _I, _P, _L, _P, _L, _P, _L, _P, _P],
    "dt_train_bwd_state": [_L, _I, _P, _L, _P],
}

_loaded: ctypes.CDLL | None = None
_reason: str | None = None
_tried = False


def _build(cc: str) -> Path:
    src = SOURCE.read_bytes()
    version = subprocess.run([*cc.split(), "--version"], capture_output=True, text=True, timeout=30).stdout
    common = b"\0".join([src, version.encode(), _cpu_signature().encode(), torch.__version__.encode()])
    candidates = []
    for flags in FLAG_SETS:
        args = flags + COMMON_FLAGS
        key = hashlib.sha256(common + b"\0" + " ".join(args).encode()).hexdigest()[:16]
        candidates.append((flags, args, cache_dir() / f"gru_train_bf16-{key}.so"))
    for _, _, out in candidates:
        if out.exists():
            return out
    errors = []
    for flags, args, out in candidates:
        out.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=out.name + ".", suffix=".tmp", dir=out.parent)
        os.close(fd)
        try:
            r = subprocess.run([*cc.split(), *args, str(SOURCE), "-o", tmp], capture_output=True, text=True, timeout=120)
            if r.returncode == 0:
                os.replace(tmp, out)
                return out
            errors.append(f"{' '.join(flags)}: {r.stderr.strip()[-300:]}")
        finally:
            if os.path.exists(tmp):
                os.unlink(tmp)
    raise RuntimeError("could not compile gru_train_bf16.c: " + " | ".join(errors))


def load() -> ctypes.CDLL | None:
    """The compiled kernels, or ``None`` where they cannot be built (see :func:`unavailable_reason`)."""
    global _loaded, _reason, _tried
    if _tried:
        return _loaded
    _tried = True
    if os.environ.get("TRACKCMP_NO_C_KERNELS", "") not in ("", "0"):
        _reason = "disabled by TRACKCMP_NO_C_KERNELS"
        return None
    if platform.system() not in ("Linux", "Darwin"):
        _reason = f"not built on {platform.system()}"
        return None
    cc = _compiler()
    if not cc:
        _reason = "no C compiler (set CC, or install gcc/clang)"
        return None
    try:
        lib = ctypes.CDLL(str(_build(cc)))
        lib.dt_train_version.restype = ctypes.c_int
        if lib.dt_train_version() != VERSION:
            raise RuntimeError(f"kernel version {lib.dt_train_version()} != {VERSION}")
        for name, argtypes in _SIGNATURES.items():
            fn = getattr(lib, name)
            fn.argtypes = argtypes
            fn.restype = None
    except (OSError, RuntimeError, subprocess.SubprocessError) as e:
        _reason = str(e)
        return None
    _loaded = lib
    return lib


def unavailable_reason() -> str | None:
    """Why :func:`load` returned ``None`` (``None`` if it has not been called or succeeded)."""
    return _reason


def pixel_stride(t: torch.Tensor) -> int:
    """Elements between consecutive pixels of a channels-last bf16 CPU view whose pixels are evenly
    spaced across rows and images; raises otherwise (the kernels address pixel p at base + p * stride)."""
    B, C, H, W = t.shape
    s = t.stride()
    if (t.dtype != torch.bfloat16 or t.device.type != "cpu" or (C > 1 and s[1] != 1) or s[2] != W * s[3]
            or (B > 1 and s[0] != H * s[2])):
        raise ValueError(f"not an evenly spaced channels-last bf16 CPU view: shape {tuple(t.shape)}, strides {s}, {t.dtype}")
    return s[3]
