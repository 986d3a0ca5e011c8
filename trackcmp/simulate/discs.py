"""Moving discs seen by a 2D scanner, after the original DeepTracking simulator (balls on 51 x 51 cells of 1 m).

The one toy world of the project, for tests, smoke runs of the learned trackers and the check that the
Kalman tracker's cell-size-aware defaults carry over to coarse grids; the paper's comparison uses the
urban scenarios of ``trackcmp simulate``.

``discs`` discs of ``radius_m`` move at constant velocity in the world and bounce inside a square arena
around the sensor (0.9 of the grid's half-width, so a disc may stick out of the grid).  A 360 degree
scanner with ``beams`` beams at the grid's sensor cell sees them by exact ray-circle intersection (a
disc hides what lies behind it), and :func:`trackcmp.raytrace.scan_to_grid` turns each scan into a
visibility / occupancy grid.  The truth (unoccluded occupancy) marks the cells whose centre lies in a
disc.  The sensor stays put, or drives along +x at ``sensor_speed_mps`` (then the egomotion is a
pure translation).  One ``seed`` gives the same world every time.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np

from trackcmp.geometry import GridGeometry
from trackcmp.raytrace import scan_to_grid
from trackcmp.sequence import SequenceWriter


def disc_ranges(origin, angles, centres, radius: float) -> np.ndarray:
    """Range (metres) along each beam from ``origin`` to the nearest disc; inf where none is hit."""
    d = np.stack([np.cos(angles), np.sin(angles)], axis=-1)  # (A, 2)
    rel = centres - origin  # (K, 2)
    b = d @ rel.T  # (A, K): projection of each centre on each beam
    c = np.sum(rel**2, axis=1)[None] - radius**2
    disc = b**2 - c
    with np.errstate(invalid="ignore"):
        t = b - np.sqrt(disc)
    t = np.where((disc >= 0) & (t > 0), t, np.inf)
    return t.min(axis=1) if t.shape[1] else np.full(len(angles), np.inf)


def disc_frames(
    geometry: GridGeometry,
    frames: int = 60,
    discs: int = 3,
    radius_m: float = 0.5,
    speed_mps: float | tuple[float, float] = 1.0,
    sensor_speed_mps: float = 0.0,
    frame_rate_hz: float = 8.0,
    beams: int = 360,
    seed: int = 0,
) -> Iterator[tuple[np.ndarray, np.ndarray, float, tuple[float, float, float]]]:
    """Yield ``frames`` frames of (grid (2, rows, cols) uint8, truth (rows, cols) uint8, time s, pose (x, y, yaw)).

    speed_mps: every disc's speed in m/s, or a (low, high) range each disc's speed is drawn from.
    """
    if frames < 0 or discs < 0 or beams < 1:
        raise ValueError(f"frames and discs must be >= 0 and beams >= 1; got {frames}, {discs}, {beams}")
    if not (radius_m > 0 and frame_rate_hz > 0):
        raise ValueError(f"radius_m and frame_rate_hz must be > 0; got {radius_m}, {frame_rate_hz}")
    rng = np.random.default_rng(seed)
    half = 0.5 * min(geometry.x_max_m - geometry.x_min_m, geometry.y_max_m - geometry.y_min_m)
    arena = half * 0.9
    pos = rng.uniform(-arena * 0.8, arena * 0.8, size=(discs, 2))
    pos[np.hypot(pos[:, 0], pos[:, 1]) < 2 * radius_m] += 3 * radius_m  # keep clear of the sensor
    ang = rng.uniform(0, 2 * np.pi, discs)
    speed = rng.uniform(*speed_mps, discs)[:, None] if np.ndim(speed_mps) else speed_mps
    vel = speed * np.stack([np.cos(ang), np.sin(ang)], axis=-1)
    angles = np.linspace(-np.pi, np.pi, beams, endpoint=False)
    dt = 1.0 / frame_rate_hz
    xs, ys = geometry.cell_centres()
    max_range = float(np.hypot(half, half)) + 1.0
    for f in range(frames):
        sensor = np.array([sensor_speed_mps * f * dt, 0.0])
        rel = pos - sensor  # disc centres in the sensor frame (the sensor does not turn)
        ranges = disc_ranges(np.zeros(2), angles, rel, radius_m)
        grid = scan_to_grid(angles, ranges, max_range, geometry)
        truth = np.zeros(geometry.shape, np.uint8)
        for c in rel:
            truth |= ((xs - c[0]) ** 2 + (ys - c[1]) ** 2 <= radius_m**2).astype(np.uint8)
        yield grid, truth, f * dt, (float(sensor[0]), float(sensor[1]), 0.0)
        # constant velocity, bouncing inside the arena around the sensor
        pos = pos + vel * dt
        for k in range(2):
            lo, hi = sensor[k] - arena, sensor[k] + arena
            out = (pos[:, k] < lo) | (pos[:, k] > hi)
            vel[out, k] *= -1
            pos[:, k] = np.clip(pos[:, k], lo, hi)


def write_discs_sequence(path, geometry: GridGeometry, frames: int = 60, *, frame_rate_hz: float = 8.0, seed: int = 0,
                         overwrite: bool = True, **scene) -> Path:
    """Write :func:`disc_frames` (``scene``: its other arguments) to ``path`` (a ``.tcseq`` directory) and return it."""
    provenance = {"generator": "trackcmp.simulate.discs.write_discs_sequence", "seed": seed}
    with SequenceWriter(path, geometry, frame_rate_hz=frame_rate_hz, has_truth=True, overwrite=overwrite,
                        provenance=provenance) as w:
        for grid, truth, time_s, pose in disc_frames(geometry, frames, frame_rate_hz=frame_rate_hz, seed=seed, **scene):
            w.append(grid, time_s=time_s, pose=pose, truth=truth)
    return Path(path)
