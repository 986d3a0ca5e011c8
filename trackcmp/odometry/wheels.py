"""Simulated wheel odometry: noise and bias on true pose increments, for recordings that have none.

The corrected CARMEN logs carry SLAM-corrected poses only (their odometry fields repeat them), and the
simulator knows the true motion, so wheel odometry is made from the true increments
``d = inv(T_{t-1}) @ T_t`` (robot frame), each perturbed independently (seeded):

* forward:  ``dx * (1 + scale_error) + N(0, sigma_xy_per_m * |d| + sigma_xy_m)``
* sideways: ``dy + N(0, sigma_xy_per_m * |d| + sigma_xy_m)``
* yaw:      ``dyaw * (1 + yaw_scale_error) + yaw_bias_rad_per_m * |d| + N(0, sigma_yaw_per_rad * |dyaw| + sigma_yaw_per_m * |d| + sigma_yaw_rad)``

The defaults (:class:`WheelNoise`) are sized so that on the CARMEN keyframe logs (steps of about 1 m /
up to 45 deg) the wheels' short-relation error matches the raw ACES log's own (0.037 m, 0.85 deg on
relations up to 2 s, issue 16; simulated on the corrected ACES log, seeds 0-4: 0.038 m, 0.91 deg):
a 2 % scale error, 3 cm/m + 1.5 cm translation noise and 0.5 deg/m + 2 %-of-turn + 0.3 deg yaw
noise, with a 0.2 deg/m yaw bias (uneven wheels).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np


@dataclass
class WheelNoise:
    """Noise model of simulated wheel odometry (see the module docstring); metres, radians."""

    scale_error: float = 0.02
    yaw_scale_error: float = 0.01
    yaw_bias_rad_per_m: float = float(np.radians(0.2))
    sigma_xy_m: float = 0.015
    sigma_xy_per_m: float = 0.03
    sigma_yaw_rad: float = float(np.radians(0.3))
    sigma_yaw_per_m: float = float(np.radians(0.5))
    sigma_yaw_per_rad: float = 0.02

    def to_dict(self) -> dict:
        return asdict(self)


def simulate_wheel_odometry(poses_se2, noise: WheelNoise | None = None, seed: int = 0) -> np.ndarray:
    """(N, 3) odometry poses (x, y, yaw) integrated from noisy increments of (N, 3) true planar poses;
    the first pose equals the first true pose."""
    noise = noise or WheelNoise()
    p = np.asarray(poses_se2, float)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"poses must be (N, 3) x, y, yaw; got {p.shape}")
    rng = np.random.default_rng(seed)
    out = np.zeros_like(p)
    out[0] = p[0]
    for k in range(1, len(p)):
        c, s = np.cos(p[k - 1, 2]), np.sin(p[k - 1, 2])
        gx, gy = p[k, 0] - p[k - 1, 0], p[k, 1] - p[k - 1, 1]
        dx, dy = c * gx + s * gy, -s * gx + c * gy
        dth = np.angle(np.exp(1j * (p[k, 2] - p[k - 1, 2])))
        dist = np.hypot(dx, dy)
        sxy = noise.sigma_xy_per_m * dist + noise.sigma_xy_m
        ox = dx * (1 + noise.scale_error) + rng.normal(0, sxy)
        oy = dy + rng.normal(0, sxy)
        oth = (dth * (1 + noise.yaw_scale_error) + noise.yaw_bias_rad_per_m * dist
               + rng.normal(0, noise.sigma_yaw_per_rad * abs(dth) + noise.sigma_yaw_per_m * dist + noise.sigma_yaw_rad))
        c, s = np.cos(out[k - 1, 2]), np.sin(out[k - 1, 2])
        out[k] = [out[k - 1, 0] + c * ox - s * oy, out[k - 1, 1] + s * ox + c * oy, np.angle(np.exp(1j * (out[k - 1, 2] + oth)))]
    return out
