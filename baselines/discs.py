"""A scene of moving discs on coarse cells, after the original DeepTracking simulator (balls, 51 x 51 cells of 1 m).

:func:`disc_scene` rasterises ``n_discs`` discs (radius ``radius_m``) bouncing at constant speed
inside a square arena, seen by a 360 degree scanner at the centre of the grid: each beam returns
from the first occupied cell it enters, so a disc hides what lies behind it.  :func:`blanked_f1`
runs a tracker over it with the paper's protocol (``shown`` frames observed, then ``blanked``
frames predicted, repeated) and gives the F1 of each blanked frame against the real observation of
that frame on its visible cells.  It is how the cell-size-aware defaults of the Kalman tracker are
checked on a grid unlike the 0.2 m one they were tuned on (tests and ``benchmarks/bench_baselines.py``).
"""

from __future__ import annotations

import numpy as np

from trackcmp.geometry import GridGeometry


def disc_scene(
    frames: int = 200,
    n_discs: int = 6,
    seed: int = 0,
    cell_m: float = 1.0,
    size_cells: int = 51,
    radius_m: float = 1.5,
    speed_mps: tuple[float, float] = (2.0, 5.0),
    frame_rate_hz: float = 10.0,
) -> tuple[np.ndarray, np.ndarray, GridGeometry]:
    """(grids (N, 2, rows, cols) uint8 visibility/occupancy, truth (N, rows, cols) uint8, geometry)."""
    from trackcmp.raytrace import ScanRaytracer, azimuth_bins

    g = GridGeometry.centred(size_cells * cell_m, cell_m)
    rng = np.random.default_rng(seed)
    half = 0.5 * size_cells * cell_m - radius_m - cell_m
    keep_out = 2 * radius_m + 1.0  # discs do not start on the sensor
    pos = []
    while len(pos) < n_discs:
        p = rng.uniform(-half, half, 2)
        if np.hypot(*p) > keep_out:
            pos.append(p)
    pos = np.array(pos)
    heading = rng.uniform(-np.pi, np.pi, n_discs)
    speed = rng.uniform(*speed_mps, n_discs)
    vel = np.stack([np.cos(heading), np.sin(heading)], -1) * speed[:, None]
    dt = 1.0 / frame_rate_hz
    tracer = ScanRaytracer(azimuth_bins(int(round(2 * np.pi * size_cells))), g)
    cx = (np.arange(g.cols) - g.sensor_col) * cell_m  # sensor-frame x of each column (forward)
    cy = (np.arange(g.rows) - g.sensor_row) * cell_m  # y of each row (left)
    X, Y = np.meshgrid(cx, cy)
    grids = np.zeros((frames, 2) + g.shape, np.uint8)
    truth = np.zeros((frames,) + g.shape, np.uint8)
    for f in range(frames):
        occ = np.zeros(g.shape, bool)
        for p in pos:
            occ |= (X - p[0]) ** 2 + (Y - p[1]) ** 2 <= radius_m**2
        occ[g.sensor_row, g.sensor_col] = False
        truth[f] = occ
        hit = occ.ravel()[tracer.cell]
        ranges = np.full(tracer.angles.size, np.inf)
        np.minimum.at(ranges, tracer.beam[hit], tracer.t_entry[hit].astype(np.float64) + 0.02 * cell_m)
        grids[f] = tracer.trace(ranges, max_range_m=2.0 * size_cells * cell_m)
        pos += vel * dt
        for d in range(2):
            out = np.abs(pos[:, d]) > half
            vel[out, d] *= -1
            pos[:, d] = np.clip(pos[:, d], -half, half)
    return grids, truth, g


def blanked_f1(tracker, grids: np.ndarray, geometry: GridGeometry, shown: int = 10, blanked: int = 10) -> np.ndarray:
    """F1 (counts pooled over cycles) of blanked frames 1..``blanked`` against each frame's observation on its visible cells."""
    from trackcmp.metrics import batch_confusion, f1_from_counts

    tracker.reset(geometry)
    counts = np.zeros((blanked + 1, 4), np.int64)
    zero = np.zeros(3)
    for t, frame in enumerate(grids):
        k = t % (shown + blanked)
        k = 0 if k < shown else k - shown + 1
        pred = tracker.step(None if k else frame, None if t == 0 else zero)
        counts[k] += batch_confusion(pred, frame[1], frame[0])
    return f1_from_counts(counts[1:])
