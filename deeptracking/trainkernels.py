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
from pathlib import Path

import torch

from .ckernels import MATH, open_library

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


def load() -> ctypes.CDLL | None:
    """The compiled kernels, or ``None`` where they cannot be built (see :func:`unavailable_reason`)."""
    global _loaded, _reason, _tried
    if not _tried:
        _tried = True
        signatures = {name: (argtypes, None) for name, argtypes in _SIGNATURES.items()}
        _loaded, _reason = open_library(SOURCE, "dt_train_version", VERSION, signatures, (MATH,))
    return _loaded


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
