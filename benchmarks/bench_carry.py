"""How far a tracker carries a moving object through blanked frames, by the object's speed.

The bounds (``bench_ceiling.py``) say that on the unseen test worlds the trackers lose the moving objects
within a few blanked frames.  This probe isolates that: one object drives along a straight street past a
static 2D laser (360 deg in 0.25 deg beams, 30 m, noise-free; building lines 7 m either side), at a set
speed, along the lane 3 m from the sensor, passing it at the window's last shown frame.  Each tracker is
shown 10 frames and then blanked; at each blanked frame +h the prediction is scored in the lane (the
cells within 2 m of the lane's centre line, where only the object is):

* ``F1``: F1 at 0.5 against the scan at +h (its visible cells in the lane), as the evaluator scores;
* ``lag``: how far (metres, along the lane) the centroid of the cells predicted occupied (p >= 0.5) lies
  behind the object's true centre; ``-`` where no cell is predicted occupied (the object is lost).

``moved-scan`` is the reference that knows the true motion: the last shown scan's lane cells shifted by
the object's true displacement (what a perfect constant-velocity tracker that draws the last seen
surface would predict; its F1 falls only as the laser sees the object from a new angle).

    python benchmarks/bench_carry.py -t deeptracking=deeptracking/checkpoints/worlds_gru3dilconv_48.pt -t kalman -t persistence

The street is empty but for the object: a probe of one mechanism, not a score of the trackers; the
test worlds (``bench_generalisation.py``) are that.
"""

from __future__ import annotations

import argparse

import numpy as np

from trackcmp.evaluation.registry import build_tracker
from trackcmp.geometry import GridGeometry
from trackcmp.raytrace import scan_to_grid

FRAME_RATE_HZ = 8.0
SHOWN, HIDDEN = 10, 10
LANE_Y_M = -3.0
BUILDING_Y_M = 7.0
MAX_RANGE_M = 30.0
# (name, speed m/s, length m, width m): a walker, a cyclist and a car from walking pace to urban speed
OBJECTS = [("pedestrian", 1.4, 0.55, 0.55), ("cyclist", 5.0, 1.8, 0.6), ("car", 3.0, 4.5, 1.8),
           ("car", 6.0, 4.5, 1.8), ("car", 9.0, 4.5, 1.8), ("car", 12.0, 4.5, 1.8)]
BEAMS_RAD = np.deg2rad(np.arange(-180.0, 180.0, 0.25))


def _ray_box(cx: float, cy: float, length: float, width: float) -> np.ndarray:
    """Range (m) of every beam to an axis-aligned box, inf where it misses (slab method)."""
    d = np.stack([np.cos(BEAMS_RAD), np.sin(BEAMS_RAD)], 1)
    lo, hi = np.array([cx - length / 2, cy - width / 2]), np.array([cx + length / 2, cy + width / 2])
    with np.errstate(divide="ignore", invalid="ignore"):
        t1, t2 = lo / d, hi / d
    near = np.nanmax(np.minimum(t1, t2), 1)
    far = np.nanmin(np.maximum(t1, t2), 1)
    return np.where((far >= near) & (near > 0), near, np.inf)


def _ray_buildings() -> np.ndarray:
    """Range (m) of every beam to the two building lines y = +-BUILDING_Y_M."""
    s = np.sin(BEAMS_RAD)
    with np.errstate(divide="ignore"):
        return np.where(np.abs(s) > 1e-9, BUILDING_Y_M / np.abs(s), np.inf)


def street(speed_mps: float, length_m: float, width_m: float, geometry: GridGeometry) -> tuple[np.ndarray, np.ndarray]:
    """Grids (frames, 2, rows, cols) of the object's drive and its centre x (m) per frame; it passes x = 0
    at the last shown frame."""
    t = (np.arange(SHOWN + HIDDEN) - (SHOWN - 1)) / FRAME_RATE_HZ
    centre_x = speed_mps * t
    walls = _ray_buildings()
    grids = np.stack([scan_to_grid(BEAMS_RAD, np.minimum(walls, _ray_box(x, LANE_Y_M, length_m, width_m)), MAX_RANGE_M, geometry)
                      for x in centre_x])
    return grids, centre_x


def lane_mask(geometry: GridGeometry) -> tuple[np.ndarray, np.ndarray]:
    """Boolean (rows, cols) of the lane's cells, and every cell's x (m) (columns run along x, rows along y)."""
    r, c = np.mgrid[0:geometry.rows, 0:geometry.cols]
    x = (c - geometry.sensor_col) * geometry.resolution_m
    y = (r - geometry.sensor_row) * geometry.resolution_m
    return np.abs(y - LANE_Y_M) < 2.0, x


def score(p: np.ndarray, grid: np.ndarray, lane: np.ndarray, x_m: np.ndarray, true_x: float) -> tuple[float, float | None]:
    """(F1 in the lane against the scan, lag of the predicted centroid behind the true centre in m)."""
    seen, occupied = lane & (grid[0] > 0), grid[1] > 0
    pred = p >= 0.5
    tp = int((pred & occupied & seen).sum())
    fp = int((pred & ~occupied & seen).sum())
    fn = int((~pred & occupied & seen).sum())
    f1 = 2 * tp / max(2 * tp + fp + fn, 1)
    on = pred & lane
    return f1, (true_x - float(x_m[on].mean())) if on.any() else None


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("-t", "--tracker", action="append", default=[], help="tracker spec (as trackcmp evaluate -t)")
    ap.add_argument("--horizons", default="1,2,3,5,10", help="blanked frames to report")
    args = ap.parse_args()
    horizons = [int(h) for h in args.horizons.split(",")]
    geometry = GridGeometry.static_default()
    lane, x_m = lane_mask(geometry)
    # Check the geometry convention once: the lane's cells must hold the object's returns.
    grids0, _ = street(1.0, 4.5, 1.8, geometry)
    if not (grids0[SHOWN - 1, 1].astype(bool) & lane).any():
        raise SystemExit("the lane mask misses the object's returns: grid axes are not as this probe assumes")
    trackers = [build_tracker(spec, geometry, FRAME_RATE_HZ)[:2] for spec in args.tracker]
    head = " ".join(f"{'+' + str(h):>12s}" for h in horizons)
    print(f"lane F1 / lag (m) at blanked frame +h; '-' = nothing predicted in the lane\n{'object':10s} {'m/s':>5s} {'cells/frame':>11s} {'tracker':26s} {head}")
    for name, speed, length, width in OBJECTS:
        grids, centre_x = street(speed, length, width, geometry)
        rows = []
        # moved-scan: the last shown scan's lane returns shifted by the true displacement (whole cells)
        last = grids[SHOWN - 1, 1].astype(bool) & lane
        preds = []
        for h in horizons:
            shift = int(round(speed * h / FRAME_RATE_HZ / geometry.resolution_m))
            moved = np.zeros_like(last)
            if shift < last.shape[1]:
                moved[:, shift:] = last[:, : last.shape[1] - shift]
            preds.append(moved.astype(float))
        rows.append(("moved-scan", preds))
        for tname, tracker in trackers:
            tracker.reset(geometry)
            out = [tracker.step(grids[f] if f < SHOWN else None) for f in range(SHOWN + HIDDEN)]
            rows.append((tname, [out[SHOWN - 1 + h] for h in horizons]))
        for tname, preds in rows:
            cells = []
            for h, p in zip(horizons, preds):
                f1, lag = score(p, grids[SHOWN - 1 + h], lane, x_m, centre_x[SHOWN - 1 + h])
                cells.append(f"{f1:.2f} / {'-' if lag is None else f'{lag:+.1f}':>5s}")
            print(f"{name:10s} {speed:5.1f} {speed / FRAME_RATE_HZ / geometry.resolution_m:11.1f} {tname:26s} "
                  + " ".join(f"{c:>12s}" for c in cells), flush=True)


if __name__ == "__main__":
    main()
