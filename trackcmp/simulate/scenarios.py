"""A scenario's config -> its simulator (:func:`make_simulator`), its frames in memory
(:func:`iter_frames`), or a sequence on disk (:func:`simulate`): the fixed scenarios
(``intersection``, ``driving``) and a varied world (:class:`~trackcmp.simulate.world_spec.World`) alike.
"""

from __future__ import annotations

from pathlib import Path
from typing import Iterator

import numpy as np
from tqdm import tqdm

from .. import __version__
from ..sequence import SequenceWriter
from .config import DrivingConfig, IntersectionConfig, ScenarioConfig
from .driving import DrivingSimulator
from .intersection import IntersectionSimulator
from .scene import SimFrame
from .world_simulator import WorldSimulator
from .world_spec import World


LIDAR_TILT_FILE = "lidar_tilt.npy"  # (frames, 2) roll, pitch in radians of the lidar, driving --raw sequences


def make_simulator(config: ScenarioConfig):
    """The simulator object for a scenario config (has ``geometry``, ``frame_rate_hz``, ``scan_angles``,
    ``sensor_info()`` and ``frames()``)."""
    if isinstance(config, IntersectionConfig):
        return IntersectionSimulator(config)
    if isinstance(config, DrivingConfig):
        return DrivingSimulator(config)
    if isinstance(config, World):
        return WorldSimulator(config)
    raise TypeError(f"config must be an IntersectionConfig or a DrivingConfig; got {type(config).__name__}")


def iter_frames(config: ScenarioConfig) -> Iterator[SimFrame]:
    """Simulate in memory: yields :class:`SimFrame` objects one by one, writing nothing."""
    return make_simulator(config).frames()


def simulate(config: ScenarioConfig, out_path, *, raw: bool = False, overwrite: bool = False,
             progress: bool = True) -> Path:
    """Simulate ``config.frames`` frames into a sequence at ``out_path`` (written atomically); returns the path.

    raw: also store the 2D scans (``scan_angles`` + ``scans``) and, for ``driving``, the 3D clouds.
    progress: show a tqdm progress bar on stderr.
    """
    sim = make_simulator(config)
    provenance = {
        "source": "trackcmp.simulate",
        "scenario": config.scenario,
        "seed": config.seed,
        "config": config.model_dump(mode="json"),
        "trackcmp_version": __version__,
    }
    is_3d = isinstance(config, DrivingConfig)
    writer = SequenceWriter(
        out_path, sim.geometry, frame_rate_hz=sim.frame_rate_hz, has_truth=True, has_objects=True,
        has_surface=True, has_static=True,
        scan_angles=sim.scan_angles if raw else None, store_clouds=raw and is_3d,
        sensor=sim.sensor_info(), provenance=provenance, overwrite=overwrite,
    )
    tilts = []
    with writer, tqdm(total=config.frames, desc=f"simulate {config.scenario}", unit="frame",
                      disable=not progress, leave=False) as bar:
        for f in sim.frames():
            writer.append(
                f.grid, f.time_s, pose=f.pose, truth=f.truth, objects=f.objects,
                scan=f.scan if raw else None, cloud=f.cloud if (raw and is_3d) else None,
                surface=f.surface, static=f.static,
            )
            if raw and is_3d:
                tilts.append(f.tilt)
            bar.update(1)
        if tilts:
            # The clouds are in the tilted lidar frame; the lidar's true 6-DoF pose is the planar pose
            # composed with this (roll, pitch), so odometry is scored against the frame its clouds are in.
            # Saved into the writer's partial directory so that it moves into place with the rest.
            np.save(writer.tmp / LIDAR_TILT_FILE, np.asarray(tilts, dtype=np.float64).reshape(-1, 2))
    return Path(out_path)


def simulate_intersection(config: IntersectionConfig | None = None, out_path="intersection.tcseq", **kwargs) -> Path:
    """:func:`simulate` the ``intersection`` scenario (default config: 2400 frames, 5 min at 8 Hz)."""
    return simulate(config or IntersectionConfig(), out_path, **kwargs)


def simulate_driving(config: DrivingConfig | None = None, out_path="driving.tcseq", **kwargs) -> Path:
    """:func:`simulate` the ``driving`` scenario (default config: 3000 frames, 5 min at 10 Hz)."""
    return simulate(config or DrivingConfig(), out_path, **kwargs)
