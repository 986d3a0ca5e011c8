"""The Spatial Transformer module (STM): carry the hidden state along with the sensor's egomotion.

Before each update, every hidden map of h_{t-1}, laid out on the grid of sensor frame t-1, is
resampled onto the grid of sensor frame t with the SE(2) egomotion ``T_{t,t-1} = (dx m, dy m,
dyaw rad)`` (see :mod:`trackcmp.se2`: a point of frame t-1 lies at ``p_t = R(dyaw) p_{t-1} + (dx,
dy)`` in frame t).  A static obstacle therefore stays put in the world while the grid moves.

``torch.nn.functional.affine_grid`` works in *normalised* coordinates: with
``align_corners=True``, u = -1 and u = +1 are the centres of the first and last column (and v
likewise for rows).  The sampler needs, for each output cell of frame t, where to read in frame
t-1, i.e. the inverse egomotion, conjugated into normalised coordinates::

    theta = N^-1  M^-1  T_{t,t-1}^-1  M  N

with ``N`` normalised -> (col, row) cells and ``M`` (col, row) cells -> (x, y) metres in the
sensor frame (``x = (col - sensor_col) * res``, ``y = (row - sensor_row) * res``, see
:mod:`trackcmp.geometry`).  Column = x = the sampler's first coordinate; row = y = its second.
Cells whose source lies outside the previous grid read zeros ("start empty").  Sampling is
bilinear.
"""

from __future__ import annotations

import numpy as np
import torch
from torch.nn import functional as F

from trackcmp import se2
from trackcmp.geometry import GridGeometry


def _check_geometry(geometry: GridGeometry) -> None:
    if not isinstance(geometry, GridGeometry):
        raise TypeError(f"geometry must be a trackcmp GridGeometry; got {type(geometry).__name__}")
    if geometry.rows < 2 or geometry.cols < 2:
        raise ValueError(f"the spatial transformer needs a grid of at least 2 x 2 cells; got {geometry.rows} x {geometry.cols}")


def check_egomotion(egomotion, batch: int | None = None) -> np.ndarray:
    """Egomotion as a float64 (B, 3) array of finite (dx m, dy m, dyaw rad); raises if it is not."""
    if egomotion is None:
        raise ValueError("the spatial transformer needs the egomotion T_{t,t-1} (dx m, dy m, dyaw rad); got None")
    e = np.asarray(egomotion.detach().cpu() if isinstance(egomotion, torch.Tensor) else egomotion, dtype=np.float64)
    if e.ndim == 1:
        e = e[None]
    if e.ndim != 2 or e.shape[1] != 3:
        raise ValueError(f"egomotion must be (dx m, dy m, dyaw rad) per sequence, shape (B, 3); got {e.shape}")
    if batch is not None and e.shape[0] != batch:
        raise ValueError(f"egomotion for {e.shape[0]} sequences given for a batch of {batch}")
    if not np.all(np.isfinite(e)):
        raise ValueError("egomotion holds NaN or infinite values")
    return e


def sampler_theta(egomotion, geometry: GridGeometry) -> np.ndarray:
    """(B, 2, 3) ``affine_grid`` matrices (align_corners=True) that warp frame t-1 maps into frame t."""
    _check_geometry(geometry)
    e = check_egomotion(egomotion)
    H, W, res = geometry.rows, geometry.cols, geometry.resolution_m
    # normalised (u, v) -> (col, row)
    N = np.array([[(W - 1) / 2.0, 0.0, (W - 1) / 2.0], [0.0, (H - 1) / 2.0, (H - 1) / 2.0], [0.0, 0.0, 1.0]])
    # (col, row) -> (x, y) metres
    M = np.array([[res, 0.0, -geometry.sensor_col * res], [0.0, res, -geometry.sensor_row * res], [0.0, 0.0, 1.0]])
    T_inv = se2.to_matrix(se2.inverse(e))  # (B, 3, 3): frame t -> frame t-1
    theta = np.linalg.inv(N) @ np.linalg.inv(M) @ T_inv @ M @ N
    return theta[:, :2, :]


def is_identity(egomotion) -> bool:
    """True when every egomotion is exactly (0, 0, 0): the warp would be a no-op."""
    e = check_egomotion(egomotion)
    return not np.any(e)


def warp_maps(maps: torch.Tensor, egomotion, geometry: GridGeometry, mode: str = "bilinear") -> torch.Tensor:
    """Resample (B, C, rows, cols) maps of frame t-1 into frame t; zeros where they come from outside."""
    if maps.ndim != 4 or maps.shape[-2:] != geometry.shape:
        raise ValueError(f"maps of shape (B, C, {geometry.rows}, {geometry.cols}) expected; got {tuple(maps.shape)}")
    e = check_egomotion(egomotion, maps.shape[0])
    if not np.any(e):
        return maps
    theta = torch.as_tensor(sampler_theta(e, geometry), dtype=torch.float32, device=maps.device)
    grid = F.affine_grid(theta, list(maps.shape), align_corners=True)
    out_dtype = maps.dtype
    # grid_sample in float32: bf16 sampling coordinates would be off by whole cells on a 101-cell grid.
    warped = F.grid_sample(maps.float(), grid, mode=mode, padding_mode="zeros", align_corners=True)
    return warped.to(out_dtype)


def warp_state(state: list[torch.Tensor], egomotion, geometry: GridGeometry) -> list[torch.Tensor]:
    """Warp every hidden map of every layer of h_{t-1} into frame t (one sampling grid for all)."""
    e = check_egomotion(egomotion, state[0].shape[0])
    if not np.any(e):
        return state
    sizes = [s.shape[1] for s in state]
    fmt = torch.channels_last if state[0].is_contiguous(memory_format=torch.channels_last) and state[0].shape[1] > 1 else torch.contiguous_format
    warped = warp_maps(torch.cat(state, dim=1), e, geometry)
    return [w.contiguous(memory_format=fmt) for w in torch.split(warped, sizes, dim=1)]


def chain_egomotion(egomotion: np.ndarray, source: int, target: int) -> np.ndarray:
    """T_{target,source} from per-frame egomotion (..., T, 3) where egomotion[..., t] = T_{t,t-1}."""
    if target < source:
        raise ValueError(f"target frame {target} comes before source frame {source}")
    e = np.asarray(egomotion, dtype=np.float64)
    T = np.zeros(e.shape[:-2] + (3,))
    for t in range(source + 1, target + 1):
        T = se2.compose(e[..., t, :], T)
    return T


def predictable_mask(
    source_visibility: torch.Tensor | None,
    egomotion_target_source,
    geometry: GridGeometry,
    batch: int | None = None,
    device=None,
) -> torch.Tensor:
    """Cells of a future frame that lay inside what the last shown frame covered (B, rows, cols) bool.

    source_visibility: (B, rows, cols) of the last shown frame: its visible cells, or None for
        its whole grid (the paper's field of view: what new space the motion uncovers is masked out).
    egomotion_target_source: (B, 3) T_{target,source} from that frame into the future one.
    """
    if source_visibility is None:
        if batch is None:
            raise ValueError("give source_visibility or the batch size")
        src = torch.ones(batch, 1, *geometry.shape, device=device)
    else:
        src = source_visibility.float().unsqueeze(1)
    warped = warp_maps(src, egomotion_target_source, geometry, mode="nearest")
    return warped[:, 0] > 0.5
