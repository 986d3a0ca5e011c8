"""Tiny trackers shared by the evaluator and report tests (plain Tracker-protocol objects)."""

from __future__ import annotations

import numpy as np


class ConstantTracker:
    """The same probability p in every cell."""

    def __init__(self, p=0.5, name=None):
        self.p, self.name = p, name or f"const{p}"

    def reset(self, geometry):
        self.shape = geometry.shape

    def step(self, frame, egomotion=None):
        return np.full(self.shape, self.p, np.float32)


class PersistenceTracker:
    """The last observed occupancy, unchanged through blanked frames (no motion compensation)."""

    def __init__(self, name="last"):
        self.name = name

    def reset(self, geometry):
        self.last = np.zeros(geometry.shape, np.float32)

    def step(self, frame, egomotion=None):
        if frame is not None:
            self.last = frame[1].astype(np.float32)
        return self.last


# The ideal KITTI rig: camera x = -lidar y, camera y = -lidar z, camera z = lidar x, then a translation.
TINY_CALIB = """P0: 700 0 600 0 0 700 180 0 0 0 1 0
P1: 700 0 600 -380 0 700 180 0 0 0 1 0
P2: 700 0 600 45 0 700 180 0.2 0 0 1 0.003
P3: 700 0 600 -340 0 700 180 2.2 0 0 1 0.003
R0_rect: 1 0 0 0 1 0 0 0 1
Tr_velo_to_cam: 0 -1 0 0.0 0 0 -1 -0.08 1 0 0 -0.27
Tr_imu_to_velo: 1 0 0 -0.8 0 1 0 0.3 0 0 1 -0.8
"""
