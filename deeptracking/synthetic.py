"""Toy sequences of moving discs, like the original DeepTracking's simulated data, on any grid.

For tests and smoke runs of the learned trackers, not for the paper's comparison (that uses
``trackcmp simulate``).  Discs of ``radius_m`` move at constant velocity in the world and bounce
inside a square arena; a 360 degree 2D scanner (ray-circle intersection, ``beams`` beams) sees
them, and :func:`trackcmp.raytrace.scan_to_grid` turns each scan into a visibility/occupancy grid.
The sensor stays put, or drives along +x at ``sensor_speed_mps`` (then the egomotion is a
translation).  Ground truth (unoccluded occupancy) is stored too.
"""

from __future__ import annotations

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


def write_discs_sequence(
    path,
    geometry: GridGeometry,
    frames: int = 60,
    discs: int = 3,
    radius_m: float = 0.5,
    speed_mps: float = 1.0,
    sensor_speed_mps: float = 0.0,
    frame_rate_hz: float = 8.0,
    beams: int = 360,
    seed: int = 0,
    overwrite: bool = True,
) -> Path:
    """Write a sequence of ``frames`` frames to ``path`` (a ``.tcseq`` directory) and return it."""
    rng = np.random.default_rng(seed)
    half = 0.5 * min(geometry.x_max_m - geometry.x_min_m, geometry.y_max_m - geometry.y_min_m)
    arena = half * 0.9
    pos = rng.uniform(-arena * 0.8, arena * 0.8, size=(discs, 2))
    pos[np.hypot(pos[:, 0], pos[:, 1]) < 2 * radius_m] += 3 * radius_m  # keep clear of the sensor
    ang = rng.uniform(0, 2 * np.pi, discs)
    vel = speed_mps * np.stack([np.cos(ang), np.sin(ang)], axis=-1)
    angles = np.linspace(-np.pi, np.pi, beams, endpoint=False)
    dt = 1.0 / frame_rate_hz
    xs, ys = geometry.cell_centres()
    max_range = float(np.hypot(half, half)) + 1.0
    with SequenceWriter(path, geometry, frame_rate_hz=frame_rate_hz, has_truth=True, overwrite=overwrite,
                        provenance={"generator": "deeptracking.synthetic.write_discs_sequence", "seed": seed}) as w:
        for f in range(frames):
            sensor = np.array([sensor_speed_mps * f * dt, 0.0])
            rel = pos - sensor  # disc centres in the sensor frame (the sensor does not turn)
            ranges = disc_ranges(np.zeros(2), angles, rel, radius_m)
            grid = scan_to_grid(angles, ranges, max_range, geometry)
            truth = np.zeros(geometry.shape, np.uint8)
            for c in rel:
                truth |= ((xs - c[0]) ** 2 + (ys - c[1]) ** 2 <= radius_m**2).astype(np.uint8)
            w.append(grid, time_s=f * dt, pose=(sensor[0], sensor[1], 0.0), truth=truth)
            # constant velocity, bouncing inside the arena around the sensor
            pos = pos + vel * dt
            for k in range(2):
                lo, hi = sensor[k] - arena, sensor[k] + arena
                out = (pos[:, k] < lo) | (pos[:, k] > hi)
                vel[out, k] *= -1
                pos[:, k] = np.clip(pos[:, k], lo, hi)
    return Path(path)
