"""Reference baselines through the same Tracker interface: how much does any tracker add?

* :class:`PersistenceTracker` -- every cell keeps the occupancy it had when it was last seen,
  carried (nearest-neighbour warped) into each new sensor frame by the egomotion.  Moving objects
  are left behind where they were last seen; cells never seen are free.
* :class:`StaticTracker` -- the static background map only (:mod:`baselines.background`):
  persistently occupied cells are predicted to stay, everything that moves is forgotten.

Both return the observation itself on the visible cells of an observed frame, as the Kalman
tracker does, so that the three differ only where they must predict.
"""

from __future__ import annotations

import numpy as np

from trackcmp.geometry import GridGeometry

from . import gridmap
from .background import StaticBackground
from .config import TrackerConfig


class PersistenceTracker:
    """Last observed occupancy of every cell, egomotion-compensated."""

    name = "persistence"

    def __init__(self, require_egomotion: bool = False):
        self.require_egomotion = require_egomotion
        self.geometry: GridGeometry | None = None

    def reset(self, geometry: GridGeometry) -> None:
        self.geometry = geometry
        self.warper = gridmap.GridWarp(geometry)
        self.memory = np.zeros(geometry.shape, np.float32)
        self.steps = 0

    def step(self, frame: np.ndarray | None, egomotion: np.ndarray | None = None) -> np.ndarray:
        if self.geometry is None:
            raise RuntimeError("PersistenceTracker: call reset(geometry) before step()")
        t = self.steps
        ego = gridmap.check_egomotion(egomotion, t, self.require_egomotion)
        obs = None if frame is None else gridmap.check_frame(frame, self.geometry, t)
        if t > 0:
            self.memory = self.warper.warp(self.memory, ego)
        if obs is not None:
            vis = obs[0] > 0
            self.memory[vis] = obs[1][vis]
        self.steps += 1
        return self.memory.copy()


class StaticTracker:
    """The static background only (see :class:`baselines.background.StaticBackground`)."""

    name = "static"

    def __init__(self, config: TrackerConfig | None = None, **overrides):
        base = config or TrackerConfig()
        self.config = TrackerConfig(**{**base.model_dump(), **overrides}) if overrides else base
        self.geometry: GridGeometry | None = None

    def reset(self, geometry: GridGeometry) -> None:
        c = self.config
        self.geometry = geometry
        self.background = StaticBackground(geometry, c.background_hit_fraction, c.background_min_observations, c.background_decay)
        self.pose = np.zeros(3)
        self.steps = 0

    def step(self, frame: np.ndarray | None, egomotion: np.ndarray | None = None) -> np.ndarray:
        if self.geometry is None:
            raise RuntimeError("StaticTracker: call reset(geometry) before step()")
        t = self.steps
        ego = gridmap.check_egomotion(egomotion, t, self.config.require_egomotion)
        obs = None if frame is None else gridmap.check_frame(frame, self.geometry, t)
        if t > 0:
            self.pose = gridmap.advance_pose(self.pose, ego)
        if obs is not None:
            self.background.update(self.pose, obs)
        out = self.background.mask(self.pose).astype(np.float32) * np.float32(self.config.background_probability)
        if obs is not None:
            vis = obs[0] > 0
            out[vis] = obs[1][vis]
        self.steps += 1
        return out
