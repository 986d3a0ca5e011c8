"""Classical baselines: a detect -> associate -> Kalman-filter occupancy tracker and reference trackers.

Modules, one per stage: :mod:`.config` (typed parameters), :mod:`.background` (static map),
:mod:`.detection` (segmentation), :mod:`.association` (gating, Hungarian), :mod:`.kalman`
(filters), :mod:`.render` (tracks -> occupancy), :mod:`.tracker` (the Kalman occupancy tracker),
:mod:`.reference` (persistence, static), :mod:`.mot` (MOTA / MOTP / IDF1, KITTI devkit rules), :mod:`.run`
(running a tracker over a sequence), :mod:`.tune` (parameter search on a training split), :mod:`.kitti3d`
(AB3DMOT-style 3D box tracking of KITTI-format detections, in the lidar or the world frame),
:mod:`.boxes` (3D box IoU and distances), :mod:`.dogma` (a dynamic occupancy grid map: particle-carried dynamic
mass, grid-carried static and free mass).
"""

from __future__ import annotations

TRACKER_NAMES = ("kalman", "kalman-imm", "dogma", "persistence", "static")


def make_tracker(name: str, config=None, **overrides):
    """A tracker meeting :class:`trackcmp.tracker.Tracker` by name: one of :data:`TRACKER_NAMES`.

    config: a :class:`baselines.config.TrackerConfig` (or None for the defaults); overrides: its fields.
    For ``dogma``: a :class:`baselines.dogma.DogmaConfig` (a TrackerConfig gives only its frame period and
    ``require_egomotion``); overrides: DogmaConfig fields.
    """
    from .config import TrackerConfig
    from .reference import PersistenceTracker, StaticTracker
    from .tracker import KalmanOccupancyTracker

    if name == "kalman":
        return KalmanOccupancyTracker(config, **overrides)
    if name == "kalman-imm":
        return KalmanOccupancyTracker(config, **{**overrides, "motion_model": "imm"})
    if name == "dogma":
        from .dogma import DogmaConfig, DogmaTracker

        if config is not None and not isinstance(config, DogmaConfig):  # a Kalman config: only the data's timing carries over
            config = DogmaConfig(frame_period_s=config.frame_period_s, require_egomotion=config.require_egomotion)
        return DogmaTracker(config, **overrides)
    if name == "persistence":
        cfg = config or TrackerConfig()
        return PersistenceTracker(require_egomotion=overrides.get("require_egomotion", cfg.require_egomotion))
    if name == "static":
        return StaticTracker(config, **overrides)
    raise ValueError(f"unknown baseline tracker {name!r}; choose from {', '.join(TRACKER_NAMES)}")
