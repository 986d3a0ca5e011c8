"""Ray-tracing speed: a 1081-beam 2D scan and a 120k-point lidar cloud into grids.

    python benchmarks/bench_grids.py [--repeats 200]

Targets (issue 2): scan -> 101 x 101 grid median <= 0.5 ms; 120k-point cloud -> grid median <= 10 ms.
The peer measured in the same run is the obvious vectorised implementation: sample every beam
densely (every quarter cell) and mark the cells the samples fall in.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from trackcmp.geometry import GridGeometry
from trackcmp.raytrace import cloud_to_grid, scan_to_grid


def median_ms(fn, repeats):
    fn()  # warm-up (builds cached tables)
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return 1e3 * float(np.median(ts)), 1e3 * float(np.percentile(ts, 90))


def dense_sampling_peer(angles, ranges, max_range, g):
    reach = np.minimum(np.where(np.isfinite(ranges), ranges, max_range), max_range)
    t = np.arange(0, 15.0, g.resolution_m / 4)
    tt = np.minimum(t[None, :], reach[:, None])
    x, y = tt * np.cos(angles)[:, None], tt * np.sin(angles)[:, None]
    row, col, inside = g.cell_of(x, y)
    out = np.zeros((2, g.rows, g.cols), np.uint8)
    out[0][row[inside], col[inside]] = 1
    ret = ranges <= max_range
    r2, c2, in2 = g.cell_of(ranges[ret] * np.cos(angles[ret]), ranges[ret] * np.sin(angles[ret]))
    out[1][r2[in2], c2[in2]] = 1
    return out


def synthetic_cloud(n, rng):
    """A plausible 64-ring-like cloud: ground, walls around, a few cars, heights -1.73..+2 m."""
    az = rng.uniform(-np.pi, np.pi, n)
    r = rng.uniform(2.0, 40.0, n)
    z = rng.uniform(-1.8, 2.0, n)
    return np.stack([r * np.cos(az), r * np.sin(az), z, rng.random(n)], axis=1).astype(np.float32)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=200)
    args = ap.parse_args()
    rng = np.random.default_rng(0)

    g = GridGeometry.static_default()
    angles = np.deg2rad(np.linspace(-135, 135, 1081))
    scans = [np.where(rng.random(1081) < 0.1, np.inf, rng.uniform(0.5, 35.0, 1081)) for _ in range(16)]
    k = iter(range(10**9))
    med, p90 = median_ms(lambda: scan_to_grid(angles, scans[next(k) % 16], 30.0, g), args.repeats)
    peer, _ = median_ms(lambda: dense_sampling_peer(angles, scans[next(k) % 16], 30.0, g), args.repeats)
    print(f"scan 1081 beams -> 101x101: median {med:.3f} ms (p90 {p90:.3f}); dense-sampling peer {peer:.3f} ms; ratio {med / peer:.2f}")

    gm = GridGeometry.moving_default()
    clouds = [synthetic_cloud(120_000, rng) for _ in range(4)]
    med_c, p90_c = median_ms(lambda: cloud_to_grid(clouds[next(k) % 4], 1.73, gm), max(20, args.repeats // 5))
    floor, _ = median_ms(lambda: np.hypot(clouds[0][:, 0], clouds[0][:, 1]), max(20, args.repeats // 5))
    print(f"cloud 120k points -> 91x91: median {med_c:.3f} ms (p90 {p90_c:.3f}); one hypot over the cloud {floor:.3f} ms; ratio {med_c / floor:.1f}")


if __name__ == "__main__":
    main()
