"""Seeded, deterministic urban scene simulator with ground truth (``trackcmp simulate``).

Two scenarios:

* ``intersection`` (:mod:`.intersection`): a static Hokuyo UTM-30LX-like 2D laser (270 deg, 0.25 deg
  steps, 30 m, 8 Hz) at the corner of a busy signalised crossing; grid
  :meth:`GridGeometry.static_default` (101 x 101 at 0.2 m, sensor at the centre).
* ``driving`` (:mod:`.driving`): an ego vehicle with a 32-ring lidar (HDL-32E-like) driving a grid of
  city streets at about 20 mph, 10 Hz; grid :meth:`GridGeometry.moving_default` (91 x 91 at 0.2 m).
  The grid comes from the cloud's 0.6-1.5 m height band through
  :func:`trackcmp.raytrace.cloud_to_scan`, the same data path as real lidar data.

Beside them, :mod:`.worlds` draws varied static and driving worlds for training and unseen test worlds
(:mod:`.world_simulator` runs them, :mod:`.world_sequences` writes evaluation sets of them),
and :mod:`.discs` is the original DeepTracking's toy world (moving discs, any grid) for tests, smoke runs
and coarse-cell checks.  :mod:`.bounds` runs generated worlds again with fresh sensor noise to estimate
what a tracker that knew the world (or its map, or its traffic's present) could score.

Every frame carries the sensor's true world pose, the ray-traced grid of the (noisy) scan, the
unoccluded ground truth ``truth`` (every footprint and building rasterised in the sensor frame: a cell
is occupied when its square meets a footprint, so in a noise-free run every observed occupied cell is
occupied in the truth) and the objects within 5 m of the grid (OBJECT_DTYPE, world frame; parked cars
as class ``static`` with ids from 1,000,000,000; the ego itself is the sensor and is not an object).

Clouds (``--raw``, driving only) are float32 (P, 4) x y z intensity in the *sensor frame*: x forward,
y left, z up, origin at the lidar's optical centre (``sensor_height_m`` above the ground, so the ground
is at z = -1.73 m for a level sensor), intensity = the surface's reflectivity in [0, 1].  Nothing else
is stored per point.  This is what :mod:`kiss_icp` expects for odometry.  All points of a sweep are
taken at one instant (no motion skew: do not deskew).  The lidar rolls and pitches with the car body
by a fraction of a degree (``DrivingConfig.body_tilt_sd_deg``, 0 = level); the recorded pose is the
planar (x, y, yaw) pose of the vehicle, and the grid is cut from the levelled cloud.  The lidar's
(roll, pitch) per frame is stored beside the clouds (``lidar_tilt.npy``, radians; see
:func:`trackcmp.simulate.sensor.tilt_rotation`), so that the sequence reader gives the lidar's true
6-DoF pose, the frame the clouds are in, as the reference for odometry.  With 32 rings KISS-ICP
drifts in pitch and height on these streets (its point-to-point objective is biased nose-up by the
ring-sampled facades, even on a map built at the true poses) while its planar pose stays within
about 1%; 64 rings remove most of that, and so does leaving the 8 up-looking rings out of the
registration (``OdometryConfig(max_elevation_deg=1.0)``; benchmarks/RESULTS.md).  Raw 2D scans are ranges in
metres at ``scan_angles`` (inf = no return).

A scenario's config becomes a simulator, frames or a sequence in :mod:`.scenarios`; this package
hands its names on.

Determinism: all randomness comes from ``numpy.random.SeedSequence(seed)``, split into independent
streams for the world, the traffic, the ego and the sensor noise, so one seed gives a byte-identical
sequence, and a noise-free run shows the same traffic as a noisy one with the same seed.

API::

    from trackcmp.simulate import DrivingConfig, IntersectionConfig, iter_frames, simulate
    for frame in iter_frames(IntersectionConfig(frames=10, seed=1)):  # in memory, nothing written
        frame.grid, frame.truth, frame.objects
    simulate(DrivingConfig(frames=600), "drive.tcseq", raw=True)
"""

from __future__ import annotations

from .config import DrivingConfig, IntersectionConfig, NoiseConfig, ScenarioConfig
from .driving import DrivingSimulator
from .intersection import IntersectionSimulator
from .scenarios import LIDAR_TILT_FILE, iter_frames, make_simulator, simulate, simulate_driving, simulate_intersection
from .scene import SimFrame

__all__ = [
    "DrivingConfig", "IntersectionConfig", "NoiseConfig", "SimFrame", "DrivingSimulator", "IntersectionSimulator",
    "make_simulator", "iter_frames", "simulate", "simulate_intersection", "simulate_driving",
]
