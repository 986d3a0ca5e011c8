"""Varied worlds for a static 2D laser: a seeded generator of street scenes, sensors and traffic.

Every world is drawn from one integer seed (:func:`draw_world`, here) and is a plain, JSON-able
:class:`~.world_spec.World` (:mod:`.world_spec`): its layout (a four-way crossing, a T-junction, a straight street or a plaza), street
and sidewalk widths, building lines, setbacks, pillars and alleys, parked cars, street furniture,
the sensor's pose and height, the sensor model (range, field of view, beam step, noise) and the
traffic (rates and mix, pedestrians dominant in some worlds).  :class:`~.world_simulator.WorldSimulator` runs it: it
is the ``intersection`` simulator (:class:`.intersection.IntersectionSimulator`, whose frames,
agents, signals, ray casting and truth it reuses unchanged) with the generated scene and routes in
place of the fixed crossing; the sensor model and traffic rates reach it through an ordinary
:class:`IntersectionConfig`.

Layout frame: the main street runs along x through the origin, the side street (crossing and
T-junction; the T's stem points to +y) along y.  The whole layout is then rotated by
``World.rotation_rad`` into the world frame, so that streets do not line up with the grid's axes.
Traffic keeps to the right.  Each street's half-width to the kerb is its car lane, its cycle lane
(if any) and its parking lane (if any); the sidewalk runs from the kerb to the building line.

A 2D scanner sees only what crosses its scan plane: shapes lower than the sensor (benches, low
planters, bollards below a high sensor) are left out of the scene, and so out of the truth too.
Parked cars and street furniture are part of the static scene (they appear in the truth and the
grids, not in the per-frame objects, which list road users only).

Seeds: :data:`SEED_RANGES` gives disjoint ranges for training, validation and test worlds;
training streams (:func:`training_world_seed`) only ever draw from the training range, and
validation / test worlds are ``world_seed("val", i)`` / ``world_seed("test", i)``.

Units: metres, seconds, radians (degrees where a name says ``_deg``).

The parts, each a module of :mod:`trackcmp.simulate`:

* :mod:`.world_spec`       what a world is (:class:`World`, :class:`Street`) and the ranges it is drawn from (:class:`WorldRanges`);
* :mod:`.worlds`           drawing one from a seed (:func:`draw_world`; :func:`draw_driving` for the moving scenario) and the seed splits;
* :mod:`.world_layouts`    its static scene: buildings, kerb side, the sensor's place;
* :mod:`.world_traffic`    its routes, signals and pedestrians' walks;
* :mod:`.world_simulator`  its frames (:class:`WorldSimulator`);
* :mod:`.world_sequences`  evaluation sets of unseen worlds written as one sequence.

API::

    from trackcmp.simulate.world_simulator import WorldSimulator
    from trackcmp.simulate.worlds import draw_world, world_seed
    world = draw_world(world_seed("val", 0), frames=200)
    for frame in WorldSimulator(world).frames():
        frame.grid, frame.truth
"""

from __future__ import annotations

import numpy as np

from .config import DrivingConfig, IntersectionConfig, NoiseConfig
from .world_layouts import build_static, place_sensor
from .world_spec import FRAME_RATE_HZ, LAYOUTS, Street, World, WorldRanges, default_ranges

SEED_RANGES = {  # [start, stop) of the world seeds of each split; disjoint
    "train": (0, 1_000_000_000),
    "val": (1_000_000_000, 1_001_000_000),
    "test": (2_000_000_000, 2_001_000_000),
}


def world_seed(split: str, index: int) -> int:
    """The seed of world ``index`` of ``split`` ("train", "val" or "test")."""
    if split not in SEED_RANGES:
        raise ValueError(f"split must be one of {', '.join(SEED_RANGES)}; got {split!r}")
    lo, hi = SEED_RANGES[split]
    if not 0 <= index < hi - lo:
        raise ValueError(f"world index {index} lies outside the {hi - lo} worlds of the {split} split")
    return lo + int(index)


def split_of_seed(seed: int) -> str:
    """Which split a world seed belongs to; ValueError for a seed in none."""
    for name, (lo, hi) in SEED_RANGES.items():
        if lo <= seed < hi:
            return name
    raise ValueError(f"world seed {seed} lies in no split ({SEED_RANGES})")


def training_world_seed(stream_seed: int, index: int) -> int:
    """World seed of the ``index``-th world of training stream ``stream_seed``: a hash into the
    training range only, so that a training run never meets a validation or test world."""
    lo, hi = SEED_RANGES["train"]
    h = int(np.random.SeedSequence([int(stream_seed), int(index), 0x5EED]).generate_state(1, np.uint64)[0])
    return lo + h % (hi - lo)


# ------------------------------------------------------------------------------------------------
# A static world


def draw_world(seed: int, frames: int = 200, ranges: WorldRanges | None = None, *, noise_free: bool = False) -> World:
    """The world of ``seed``: layout, sensor and traffic drawn from ``ranges`` (deterministic)."""
    r = ranges or default_ranges()
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x3011D]))
    u = lambda lo_hi: float(rng.uniform(*lo_hi))  # noqa: E731
    w = np.asarray(r.layout_weights, float)
    layout = LAYOUTS[int(rng.choice(len(LAYOUTS), p=w / w.sum()))]

    def street() -> Street:
        return Street(
            lane_m=u(r.lane_m), bike_m=u(r.bike_m) if rng.random() < r.bike_share else 0.0,
            parking_m=u(r.parking_m) if rng.random() < r.parking_share else 0.0, sidewalk_m=u(r.sidewalk_m),
        )

    main, side = street(), street()
    crowd = rng.random() < r.pedestrian_world_share or layout == "plaza"
    car_rate = u(r.car_rate_hz) * (0.15 if crowd else 1.0)
    if layout == "plaza":
        car_rate = 0.0
    noise = NoiseConfig.noise_free() if noise_free else NoiseConfig(range_noise_m=u(r.range_noise_m), dropout=u(r.dropout))
    sim = IntersectionConfig(
        frames=frames, seed=int(rng.integers(0, 2**31)), frame_rate_hz=FRAME_RATE_HZ, noise=noise,
        fov_deg=float(rng.choice(r.fov_deg)), step_deg=float(rng.choice(r.step_deg)), max_range_m=u(r.max_range_m),
        warmup_s=u(r.warmup_s), car_rate_hz=car_rate, bus_share=u(r.bus_share), cyclist_rate_hz=u(r.cyclist_rate_hz),
        pedestrian_rate_hz=u(r.crowd_rate_hz if crowd else r.pedestrian_rate_hz), green_s=u(r.green_s), walk_s=u(r.walk_s),
    )
    base = dict(
        seed=int(seed), layout=layout, rotation_rad=float(rng.uniform(-np.pi, np.pi)), main=main, side=side,
        plaza_half_m=(u(r.plaza_half_m), u(r.plaza_half_m)),
        midblock_crossing_m=float(rng.uniform(-12, 12)) if (layout == "straight" and rng.random() < 0.6) else None,
        setback_max_m=u(r.setback_max_m), pillar_share=float(rng.uniform(0, 0.8)), alley_share=float(rng.uniform(0, 0.3)),
        furniture_per_100m=u(r.furniture_per_100m), trees=bool(rng.random() < 0.5),
        sensor_height_m=u(r.sensor_height_m), sim=sim, sensor_x=0.0, sensor_y=0.0, sensor_yaw=0.0,
    )
    draft = World(**base)
    static = build_static(draft)
    x, y, yaw = place_sensor(draft, static, rng)
    return World(**{**base, "sensor_x": x, "sensor_y": y, "sensor_yaw": yaw})


# ------------------------------------------------------------------------------------------------
# The moving scenario, varied likewise

LIDAR_MODELS = {  # rings, elevation min / max (deg): common spinning lidars
    "vlp16": (16, -15.0, 15.0),
    "hdl32": (32, -30.67, 10.67),
    "os1-64": (64, -22.5, 22.5),
    "hdl64": (64, -24.9, 2.0),
}


def draw_driving(seed: int, frames: int = 200, *, noise_free: bool = False):
    """A varied :class:`DrivingConfig` for world ``seed`` (same seed ranges as the static worlds): the
    lidar model (rings, elevations, azimuths, height, range, noise), the ego's speed, the traffic
    (pedestrians dominant in some), the street grid's size and the body's tilt."""
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0xD417E]))
    name = str(rng.choice(list(LIDAR_MODELS)))
    rings, lo, hi = LIDAR_MODELS[name]
    crowd = rng.random() < 0.3
    noise = NoiseConfig.noise_free() if noise_free else NoiseConfig(
        range_noise_m=float(rng.uniform(0.005, 0.04)), dropout=float(rng.uniform(0.0, 0.04)))
    return DrivingConfig(
        frames=frames, seed=int(rng.integers(0, 2**31)), noise=noise, rings=rings,
        azimuths=int(rng.choice([512, 1024, 1024, 2048])), elevation_min_deg=lo, elevation_max_deg=hi,
        sensor_height_m=float(rng.uniform(1.5, 2.2)), max_range_m=float(rng.uniform(40.0, 120.0)),
        mean_speed_mps=float(rng.uniform(6.0, 14.0)), speed_sd_mps=float(rng.uniform(0.5, 2.5)),
        vehicles=int(rng.integers(3, 15) if crowd else rng.integers(10, 50)),
        pedestrians=int(rng.integers(80, 200) if crowd else rng.integers(10, 90)),
        blocks=int(rng.integers(4, 10)), warmup_s=float(rng.uniform(3.0, 8.0)),
        body_tilt_sd_deg=float(rng.uniform(0.0, 0.3)),
    )
