"""Varied worlds for a static 2D laser: a seeded generator of street scenes, sensors and traffic.

Every world is drawn from one integer seed (:func:`draw_world`) and is a plain, JSON-able
:class:`World`: its layout (a four-way crossing, a T-junction, a straight street or a plaza), street
and sidewalk widths, building lines, setbacks, pillars and alleys, parked cars, street furniture,
the sensor's pose and height, the sensor model (range, field of view, beam step, noise) and the
traffic (rates and mix, pedestrians dominant in some worlds).  :class:`WorldSimulator` runs it: it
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

API::

    from trackcmp.simulate.worlds import draw_world, world_seed, WorldSimulator
    world = draw_world(world_seed("val", 0), frames=200)
    for frame in WorldSimulator(world).frames():
        frame.grid, frame.truth
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from .agents import CLASS_SPECS, fillet
from .config import IntersectionConfig, NoiseConfig
from .intersection import FROM_EAST, FROM_NORTH, FROM_SOUTH, FROM_WEST, WALK, IntersectionSimulator, SignalPlan
from .world import BOX, Shapes

LAYOUTS = ("crossing", "tee", "straight", "plaza")
SEED_RANGES = {  # [start, stop) of the world seeds of each split; disjoint
    "train": (0, 1_000_000_000),
    "val": (1_000_000_000, 1_001_000_000),
    "test": (2_000_000_000, 2_001_000_000),
}
ARM_M = 70.0  # vehicles enter and leave this far from the centre
PED_ARM_M = 35.0  # pedestrians enter and leave this far along a sidewalk
FRAME_RATE_HZ = 8.0  # the static models' schedule (10 shown, 10 blanked) assumes 8 Hz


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
# What a world is


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Street(_Strict):
    """One street's cross-section (metres): car lane per direction, cycle lane (0: none), parking
    lane (0: none), sidewalk from the kerb to the building line."""

    lane_m: float = Field(3.25, ge=2.5, le=4.5)
    bike_m: float = Field(1.5, ge=0.0, le=2.5)
    parking_m: float = Field(0.0, ge=0.0, le=3.0)
    sidewalk_m: float = Field(3.5, ge=1.8, le=12.0)

    @property
    def kerb_m(self) -> float:
        return self.lane_m + self.bike_m + self.parking_m

    @property
    def building_line_m(self) -> float:
        return self.kerb_m + self.sidewalk_m

    @property
    def car_offset_m(self) -> float:
        return self.lane_m / 2

    @property
    def bike_offset_m(self) -> float:
        return self.lane_m + self.bike_m / 2 if self.bike_m > 0 else self.lane_m - 0.5

    def ped_band(self) -> tuple[float, float]:
        """Offsets from the centre line along which people walk: clear of kerb-side furniture and
        of the facade, close enough to the kerb to lie in the crosswalks at a junction."""
        lo = self.kerb_m + 0.9
        hi = max(lo, min(self.building_line_m - 0.9, self.kerb_m + 2.8))
        return lo, hi


class World(_Strict):
    """One generated world (everything :class:`WorldSimulator` needs; see the module docstring).

    sensor_x/y/yaw: the sensor's pose in the world frame; sensor_height_m: of its scan plane above
    the ground.  sim: frames, seed (of the traffic and noise streams), sensor model and traffic rates.
    """

    seed: int
    layout: Literal["crossing", "tee", "straight", "plaza"]
    rotation_rad: float
    main: Street
    side: Street
    plaza_half_m: tuple[float, float] = (15.0, 12.0)
    midblock_crossing_m: float | None = None  # straight: x of a signalised crosswalk, or none
    setback_max_m: float = Field(0.7, ge=0.0, le=5.0)
    pillar_share: float = Field(0.5, ge=0.0, le=1.0)
    alley_share: float = Field(0.15, ge=0.0, le=1.0)
    parked_gap_m: tuple[float, float] = (0.6, 6.0)
    furniture_per_100m: float = Field(8.0, ge=0.0, le=100.0)
    trees: bool = True
    sensor_x: float
    sensor_y: float
    sensor_yaw: float
    sensor_height_m: float = Field(0.8, ge=0.1, le=3.0)
    sim: IntersectionConfig

    @property
    def sensor_pose(self) -> np.ndarray:
        return np.array([self.sensor_x, self.sensor_y, self.sensor_yaw])

    @property
    def scenario(self) -> str:
        return "world"

    @property
    def frames(self) -> int:
        return self.sim.frames

    def describe(self) -> str:
        c = self.sim
        return (
            f"world {self.seed}: {self.layout}, main street kerb {self.main.kerb_m:.1f} m / building line "
            f"{self.main.building_line_m:.1f} m, sensor h {self.sensor_height_m:.2f} m, fov {c.fov_deg:g} deg "
            f"step {c.step_deg:g} deg range {c.max_range_m:.0f} m, noise {c.noise.range_noise_m:.3f} m / "
            f"dropout {c.noise.dropout:.3f}, cars {c.car_rate_hz:.3f} Hz, cyclists {c.cyclist_rate_hz:.3f} Hz, "
            f"pedestrians {c.pedestrian_rate_hz:.2f} Hz"
        )


class WorldRanges(_Strict):
    """The distributions worlds are drawn from (uniform within each range, unless said otherwise).

    pedestrian_world_share: the share of worlds where pedestrians dominate (few vehicles, many people).
    """

    layout_weights: tuple[float, float, float, float] = (0.35, 0.25, 0.25, 0.15)  # crossing, tee, straight, plaza
    lane_m: tuple[float, float] = (2.75, 3.75)
    bike_share: float = 0.6
    bike_m: tuple[float, float] = (1.2, 1.8)
    parking_share: float = 0.5
    parking_m: tuple[float, float] = (2.0, 2.5)
    sidewalk_m: tuple[float, float] = (2.2, 6.5)
    plaza_half_m: tuple[float, float] = (8.0, 22.0)
    setback_max_m: tuple[float, float] = (0.0, 2.0)
    furniture_per_100m: tuple[float, float] = (0.0, 20.0)
    sensor_height_m: tuple[float, float] = (0.3, 1.2)
    fov_deg: tuple[float, ...] = (180.0, 240.0, 270.0, 270.0, 360.0)
    step_deg: tuple[float, ...] = (0.2, 0.25, 0.25, 0.5, 1.0)
    max_range_m: tuple[float, float] = (12.0, 40.0)
    range_noise_m: tuple[float, float] = (0.0, 0.04)
    dropout: tuple[float, float] = (0.0, 0.03)
    pedestrian_world_share: float = 0.3
    car_rate_hz: tuple[float, float] = (0.02, 0.15)
    bus_share: tuple[float, float] = (0.0, 0.15)
    cyclist_rate_hz: tuple[float, float] = (0.0, 0.12)
    pedestrian_rate_hz: tuple[float, float] = (0.1, 1.2)
    crowd_rate_hz: tuple[float, float] = (1.0, 3.0)  # pedestrians in a pedestrian-dominant world
    green_s: tuple[float, float] = (8.0, 25.0)
    walk_s: tuple[float, float] = (8.0, 20.0)
    warmup_s: tuple[float, float] = (20.0, 40.0)

    @model_validator(mode="after")
    def _check(self):
        for name, value in self:
            if name.endswith(("_m", "_hz", "_s")) or name in ("bus_share", "furniture_per_100m"):
                if len(value) != 2 or value[0] > value[1] or value[0] < 0:
                    raise ValueError(f"{name} must be a range [low, high] with 0 <= low <= high; got {list(value)}")
        for name in ("bike_share", "parking_share", "pedestrian_world_share"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name} must lie in [0, 1]; got {getattr(self, name)}")
        if not self.fov_deg or not self.step_deg:
            raise ValueError("fov_deg and step_deg must each list at least one value to draw from")
        w = np.asarray(self.layout_weights, float)
        if (w < 0).any() or w.sum() <= 0:
            raise ValueError(f"layout_weights must be non-negative and not all 0; got {list(self.layout_weights)}")
        # Every corner of the ranges must make a simulator config (its own bounds: rates, range, beam step).
        for pick in (0, 1):
            for fov in self.fov_deg:
                for step in self.step_deg:
                    IntersectionConfig(
                        fov_deg=fov, step_deg=step, max_range_m=self.max_range_m[pick], warmup_s=self.warmup_s[pick],
                        noise=NoiseConfig(range_noise_m=self.range_noise_m[pick], dropout=self.dropout[pick]),
                        car_rate_hz=self.car_rate_hz[pick], bus_share=self.bus_share[pick],
                        cyclist_rate_hz=self.cyclist_rate_hz[pick],
                        pedestrian_rate_hz=max(self.pedestrian_rate_hz[pick], self.crowd_rate_hz[pick]),
                        green_s=self.green_s[pick], walk_s=self.walk_s[pick])
        return self


def world_ranges_from_spec(spec: str) -> WorldRanges:
    """The :class:`WorldRanges` of ``spec``: a JSON object of the fields to change from the defaults
    (``'{"car_rate_hz": [0.06, 0.45]}'``), or the path of a file holding one.  ValueError, naming the
    field, for anything else (an unknown field, a reversed range, a value the simulator refuses)."""
    from pathlib import Path

    from ..errors import model_from_json

    text = str(spec).strip()
    if text.startswith("{"):
        return model_from_json(WorldRanges, text, "world ranges", "spec", root=None)
    path = Path(text).expanduser()
    if not path.is_file():
        raise ValueError(f"world ranges: {spec!r} is neither a JSON object nor a file")
    return model_from_json(WorldRanges, path.read_bytes(), f"world ranges {path}", "spec", root=None)


@functools.cache
def _default_ranges() -> WorldRanges:
    return WorldRanges()  # made once: its check builds a simulator config for every corner (0.6 ms)


def draw_world(seed: int, frames: int = 200, ranges: WorldRanges | None = None, *, noise_free: bool = False) -> World:
    """The world of ``seed``: layout, sensor and traffic drawn from ``ranges`` (deterministic)."""
    r = ranges or _default_ranges()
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
    x, y, yaw = _place_sensor(draft, static, rng)
    return World(**{**base, "sensor_x": x, "sensor_y": y, "sensor_yaw": yaw})


# ------------------------------------------------------------------------------------------------
# The static scene (layout frame, then rotated)


def _rotate(world: World, x, y):
    c, s = np.cos(world.rotation_rad), np.sin(world.rotation_rad)
    x, y = np.asarray(x, float), np.asarray(y, float)
    return c * x - s * y, s * x + c * y


def _to_world(world: World, shapes: Shapes) -> Shapes:
    x, y = _rotate(world, shapes.x, shapes.y)
    return Shapes(shapes.kind, x, y, shapes.yaw + world.rotation_rad, shapes.half_length, shapes.half_width,
                  shapes.height, shapes.reflectivity, shapes.base)


@dataclass
class _Facade:
    """A run of buildings: along ``axis`` ("x" or "y") from ``t0`` to ``t1`` (signed, metres), the facade at
    ``line`` across it, the buildings extending away by ``outward`` (+1 or -1)."""

    axis: str
    line: float
    outward: int
    t0: float
    t1: float
    gaps: list = field(default_factory=list)  # (t_lo, t_hi) kept open (plaza entrances)


def _facades(world: World) -> list[_Facade]:
    m, s = world.main.building_line_m, world.side.building_line_m
    far = ARM_M + 10
    if world.layout == "straight":
        return [_Facade("x", m, 1, -far, far), _Facade("x", -m, -1, -far, far)]
    if world.layout == "crossing":
        out = []
        for sx in (-1, 1):
            for sy in (-1, 1):
                out.append(_Facade("x", sy * m, sy, sx * s, sx * far))
                out.append(_Facade("y", sx * s, sx, sy * m, sy * far))
        return out
    if world.layout == "tee":
        out = [_Facade("x", -m, -1, -far, far)]
        for sx in (-1, 1):
            out.append(_Facade("x", m, 1, sx * s, sx * far))
            out.append(_Facade("y", sx * s, sx, m, far))
        return out
    px, py = world.plaza_half_m
    rng = np.random.default_rng(np.random.SeedSequence([world.seed, 0x9A2A]))
    out = []
    for axis, line, half in (("x", py, px), ("x", -py, px), ("y", px, py), ("y", -px, py)):
        gap_at = float(rng.uniform(-half + 3, half - 3)) if half > 4 else 0.0
        width = float(rng.uniform(3.0, 7.0))
        out.append(_Facade(axis, line, 1 if line > 0 else -1, -half - 20, half + 20, [(gap_at - width / 2, gap_at + width / 2)]))
    return out


def plaza_entrances(world: World) -> list[tuple[np.ndarray, np.ndarray]]:
    """(point in the entrance, unit vector pointing out of the plaza), layout frame, one per side."""
    out = []
    for f in _facades(world):
        for lo, hi in f.gaps:
            t = 0.5 * (lo + hi)
            p = np.array([t, f.line]) if f.axis == "x" else np.array([f.line, t])
            n = np.array([0.0, f.outward]) if f.axis == "x" else np.array([float(f.outward), 0.0])
            out.append((p, n))
    return out


def _buildings(world: World, rng: np.random.Generator) -> Shapes:
    parts = []
    for f in _facades(world):
        direction = 1.0 if f.t1 >= f.t0 else -1.0
        t, end = f.t0, f.t1
        while (end - t) * direction > 0:
            w = float(rng.uniform(6.0, 16.0))
            a = t + direction * w / 2
            lo, hi = min(t, t + direction * w), max(t, t + direction * w)
            blocked = any(hi > g0 - 0.5 and lo < g1 + 0.5 for g0, g1 in f.gaps)
            if blocked:  # leave the entrance open: a narrower step past it
                t += direction * 1.0
                continue
            back = float(rng.uniform(0.0, world.setback_max_m))
            depth = float(rng.uniform(10.0, 18.0))
            h = float(rng.uniform(4.0, 20.0))
            d = f.line + f.outward * (back + depth / 2)
            cx, cy = (a, d) if f.axis == "x" else (d, a)
            L, W = (w, depth) if f.axis == "x" else (depth, w)
            parts.append(Shapes.boxes([cx], [cy], [0.0], L, W, h, float(rng.uniform(0.2, 0.8))))
            if rng.random() < world.pillar_share:  # pillars standing proud of a set-back facade
                n = int(w // 3.0)
                if n >= 2:
                    p = t + direction * np.linspace(0.5, w - 0.5, n)
                    q = f.line + f.outward * (back - 0.1)
                    px, py = (p, np.full(n, q)) if f.axis == "x" else (np.full(n, q), p)
                    size = float(rng.uniform(0.3, 0.6))
                    parts.append(Shapes.boxes(px, py, 0.0, size, size, 4.0, 0.6))
            t += direction * (w + (float(rng.uniform(1.5, 4.0)) if rng.random() < world.alley_share else 0.0))
    return Shapes.concat(parts)


def _street_runs(world: World):
    """Sidewalk runs (axis, side sign, street, t ranges) where furniture and parked cars may stand, with
    the junction kept clear."""
    m, s = world.main, world.side
    clear_m = s.building_line_m + 2.0  # keep the junction and its crosswalks clear
    clear_s = m.building_line_m + 2.0
    runs = []
    if world.layout == "plaza":
        return runs
    for sy in (-1, 1):
        if world.layout == "straight" or (world.layout == "tee" and sy < 0):
            spans = [(-ARM_M, ARM_M)]
            if world.midblock_crossing_m is not None:
                c = world.midblock_crossing_m
                spans = [(-ARM_M, c - 4.0), (c + 4.0, ARM_M)]
        else:
            spans = [(-ARM_M, -clear_m), (clear_m, ARM_M)]
        runs.append(("x", sy, m, spans))
    if world.layout in ("crossing", "tee"):
        for sx in (-1, 1):
            spans = [(clear_s, ARM_M)] + ([(-ARM_M, -clear_s)] if world.layout == "crossing" else [])
            runs.append(("y", sx, s, spans))
    return runs


def _kerbside(world: World, rng: np.random.Generator) -> Shapes:
    """Parked cars in the parking lanes, lamp posts and trees at the kerb, and furniture on the sidewalks."""
    parts = []
    spec = CLASS_SPECS["car"]
    for axis, sign, st, spans in _street_runs(world):
        def place(t, q):
            return (t, sign * q) if axis == "x" else (sign * q, t)

        for lo, hi in spans:
            # parked cars, nose to tail with gaps
            if st.parking_m > 0:
                t = lo + float(rng.uniform(0, 5))
                while True:
                    length = float(rng.uniform(*spec.length_m))
                    if t + length > hi:
                        break
                    if rng.random() < 0.85:
                        x, y = place(t + length / 2, st.lane_m + st.bike_m + st.parking_m / 2)
                        yaw = 0.0 if axis == "x" else np.pi / 2
                        parts.append(Shapes.boxes([x], [y], [yaw], length, float(rng.uniform(*spec.width_m)),
                                                  float(rng.uniform(1.4, 1.9)), float(rng.uniform(0.3, 0.9))))
                    t += length + float(rng.uniform(*world.parked_gap_m))
            # lamp posts (and trees) along the kerb
            t = lo + float(rng.uniform(2, 12))
            step = float(rng.uniform(14, 30))
            while t < hi:
                x, y = place(t, st.kerb_m + 0.4)
                parts.append(Shapes.circles([x], [y], 0.1, 6.0, 0.7))
                if world.trees and t + step / 2 < hi:
                    x, y = place(t + step / 2, st.kerb_m + 0.5)
                    parts.append(Shapes.circles([x], [y], float(rng.uniform(0.12, 0.3)), 6.0, 0.4))
                t += step
            # furniture: bollards, bins, benches, planters, cycle stands
            n = rng.poisson(world.furniture_per_100m * (hi - lo) / 100.0)
            for t in rng.uniform(lo, hi, n):
                kind = rng.choice(["bollards", "bin", "bench", "planter", "stand"])
                near_kerb = rng.random() < 0.6
                q = st.kerb_m + 0.45 if near_kerb else st.building_line_m - 0.5
                x, y = place(float(t), q)
                yaw = 0.0 if axis == "x" else np.pi / 2
                if kind == "bollards":
                    k = int(rng.integers(2, 6))
                    tt = float(t) + np.arange(k) * 1.4
                    pts = [place(v, st.kerb_m + 0.3) for v in tt]
                    parts.append(Shapes.circles([p[0] for p in pts], [p[1] for p in pts], 0.1, float(rng.uniform(0.8, 1.1)), 0.5))
                elif kind == "bin":
                    parts.append(Shapes.circles([x], [y], 0.28, 1.0, 0.4))
                elif kind == "bench":
                    parts.append(Shapes.boxes([x], [y], [yaw], 1.8, 0.5, 0.45, 0.4))
                elif kind == "planter":
                    parts.append(Shapes.boxes([x], [y], [yaw], float(rng.uniform(1.0, 2.0)), 0.7, float(rng.uniform(0.5, 1.0)), 0.3))
                else:
                    parts.append(Shapes.boxes([x], [y], [yaw], 2.0, 0.1, 0.85, 0.7))
    if world.layout in ("crossing", "tee"):  # signal poles at the kerb corners
        corners = [(sx, sy) for sx in (-1, 1) for sy in (-1, 1) if world.layout == "crossing" or sy > 0]
        xs = [sx * (world.side.kerb_m + 0.35) for sx, _ in corners]
        ys = [sy * (world.main.kerb_m + 0.35) for _, sy in corners]
        parts.append(Shapes.circles(xs, ys, 0.12, 4.5, 0.7))
    if world.layout == "plaza":  # trees, benches, planters and pillars scattered across the square
        px, py = world.plaza_half_m
        n = rng.poisson(world.furniture_per_100m * (px * py) / 50.0)
        for _ in range(n):
            x, y = float(rng.uniform(-px + 1, px - 1)), float(rng.uniform(-py + 1, py - 1))
            kind = rng.choice(["tree", "bench", "planter", "pillar", "bollard"])
            if kind == "tree":
                parts.append(Shapes.circles([x], [y], float(rng.uniform(0.15, 0.35)), 6.0, 0.4))
            elif kind == "bench":
                parts.append(Shapes.boxes([x], [y], [float(rng.uniform(0, np.pi))], 1.8, 0.5, 0.45, 0.4))
            elif kind == "planter":
                parts.append(Shapes.boxes([x], [y], [float(rng.uniform(0, np.pi))], 1.5, 1.5, float(rng.uniform(0.5, 1.0)), 0.3))
            elif kind == "pillar":
                parts.append(Shapes.boxes([x], [y], [0.0], 0.6, 0.6, 5.0, 0.6))
            else:
                parts.append(Shapes.circles([x], [y], 0.1, 1.0, 0.5))
    return Shapes.concat(parts)


def build_static(world: World) -> Shapes:
    """The world's static scene in the world frame, only what crosses the sensor's scan plane."""
    rng = np.random.default_rng(np.random.SeedSequence([world.seed, 0x57A7]))
    shapes = Shapes.concat([_buildings(world, rng), _kerbside(world, rng)])
    h = world.sensor_height_m
    shapes = shapes.select((shapes.height > h) & (shapes.base <= h))
    return _to_world(world, shapes)


def _inside(shapes: Shapes, x: float, y: float, margin: float) -> bool:
    """True when (x, y) lies within ``margin`` metres of any footprint."""
    dx, dy = shapes.x - x, shapes.y - y
    c, s = np.cos(shapes.yaw), np.sin(shapes.yaw)
    lx, ly = np.abs(c * dx + s * dy), np.abs(-s * dx + c * dy)
    box = (lx <= shapes.half_length + margin) & (ly <= shapes.half_width + margin)
    circ = np.hypot(dx, dy) <= shapes.half_length + margin
    return bool(np.any(np.where(shapes.kind == BOX, box, circ)))


def _place_sensor(world: World, static: Shapes, rng: np.random.Generator) -> tuple[float, float, float]:
    """A sensor pose (world frame) on a sidewalk, at a corner or in the plaza, clear of every shape."""
    m, s = world.main, world.side

    def kerbside(st: Street) -> float:
        # On a pole at the kerb or on the facade: out of the people's way (their walks keep to the band
        # between, see Street.ped_band).
        return float(rng.uniform(0.15, 0.5) if rng.random() < 0.7 else st.sidewalk_m - rng.uniform(0.25, 0.5))

    for _ in range(200):
        if world.layout == "plaza":
            px, py = world.plaza_half_m
            x, y = rng.uniform(-px + 1.0, px - 1.0), rng.uniform(-py + 1.0, py - 1.0)
            yaw = rng.uniform(-np.pi, np.pi)
        elif world.layout in ("crossing", "tee") and rng.random() < 0.5:
            sx = rng.choice([-1, 1])
            sy = rng.choice([-1, 1]) if world.layout == "crossing" else 1
            x = sx * (s.kerb_m + kerbside(s))
            y = sy * (m.kerb_m + kerbside(m))
            yaw = np.arctan2(-y, -x) + rng.uniform(-0.8, 0.8)  # looking into the junction
        else:
            sy = rng.choice([-1, 1])
            x = rng.uniform(-25.0, 25.0)
            y = sy * (m.kerb_m + kerbside(m))
            yaw = -sy * np.pi / 2 + rng.uniform(-1.0, 1.0)  # looking across the street
            side_street_here = world.layout == "crossing" or (world.layout == "tee" and sy > 0)
            if side_street_here and abs(x) < s.building_line_m + 0.5:
                continue  # that stretch of "sidewalk" is the side street's carriageway
        wx, wy = _rotate(world, x, y)
        if not _inside(static, float(wx), float(wy), 0.4):
            yaw_w = float(np.arctan2(np.sin(yaw + world.rotation_rad), np.cos(yaw + world.rotation_rad)))
            return float(wx), float(wy), yaw_w
    raise RuntimeError(f"world {world.seed}: found no free place for the sensor")


# ------------------------------------------------------------------------------------------------
# Routes and signals (layout frame)

HEADINGS = {"N": np.array([0.0, 1.0]), "S": np.array([0.0, -1.0]), "E": np.array([1.0, 0.0]), "W": np.array([-1.0, 0.0])}
GROUP_OF_HEADING = {"N": FROM_SOUTH, "S": FROM_NORTH, "E": FROM_WEST, "W": FROM_EAST}
TURN_OF = {("E", "N"): "left", ("E", "S"): "right", ("W", "S"): "left", ("W", "N"): "right",
           ("N", "W"): "left", ("N", "E"): "right", ("S", "E"): "left", ("S", "W"): "right"}


def _right(d):
    return np.array([d[1], -d[0]])


class PhasePlan(SignalPlan):
    """A fixed-time signal cycle over the groups that exist (:class:`.intersection.SignalPlan`'s lookup
    over phases of this layout's own)."""

    def __init__(self, groups_in_turn: list[set], green_s: float, walk_s: float, walk: bool):
        amber, clear = 3.0, 1.0
        self.phases = []
        for groups in groups_in_turn:
            self.phases += [(green_s, groups), (amber + clear, set())]
        if walk:
            start = max(walk_s - 4.0, 1.0)
            self.phases += [(start, {WALK}), (walk_s - start + 2.0, set())]
        if not self.phases:
            self.phases = [(1.0, set())]
        self.ends = np.cumsum([d for d, _ in self.phases])
        self.cycle = float(self.ends[-1])


def _street_of(heading: str, world: World) -> Street:
    return world.main if heading in "EW" else world.side


def vehicle_routes(world: World) -> list[tuple[str, str, str, np.ndarray, list]]:
    """(entry heading, lane "car"/"bike", turn, polyline, stops) of every vehicle route, layout frame."""
    lay = world.layout
    if lay == "plaza":
        return []
    entries = {"crossing": "NSEW", "tee": "EWS", "straight": "EW"}[lay]
    exits = {"crossing": "NSEW", "tee": "EWN", "straight": "EW"}[lay]
    routes = []
    for h in entries:
        d = HEADINGS[h]
        st_in = _street_of(h, world)
        for out in exits:
            if out == {"N": "S", "S": "N", "E": "W", "W": "E"}[h]:
                continue  # no U-turns
            turn = "straight" if out == h else TURN_OF[(h, out)]
            d_out = HEADINGS[out]
            st_out = _street_of(out, world)
            for lane in ("car", "bike"):
                o_in = st_in.car_offset_m if lane == "car" else st_in.bike_offset_m
                o_out = st_out.car_offset_m if lane == "car" else st_out.bike_offset_m
                start = -d * ARM_M + _right(d) * o_in
                end = d_out * ARM_M + _right(d_out) * o_out
                if turn == "straight":
                    pts = [start, end]
                    radius = 0.0
                else:
                    pts = [start, _right(d) * o_in + _right(d_out) * o_out, end]
                    if turn == "right":
                        room = min(st_in.kerb_m - o_in, st_out.kerb_m - o_out)
                        radius = max(0.5, min(6.0, 1.9 * room))
                    else:
                        radius = min(9.5, 1.5 * (o_in + o_out) + 4.6)
                stops = []
                if lay in ("crossing", "tee"):
                    other = world.side if h in "EW" else world.main
                    dist = other.kerb_m + 3.75 - (0.3 if lane == "bike" else 0.0)
                    stops.append((-d * dist + _right(d) * o_in, GROUP_OF_HEADING[h]))
                elif world.midblock_crossing_m is not None:
                    c = world.midblock_crossing_m
                    x = c - d[0] * 3.5  # d is +-x on a straight street
                    stops.append((np.array([x, 0.0]) + _right(d) * o_in, GROUP_OF_HEADING[h]))
                routes.append((h, lane, turn, fillet(pts, radius), stops))
    return routes


def signal_plan(world: World) -> PhasePlan:
    c = world.sim
    if world.layout == "crossing":
        groups = [{FROM_SOUTH}, {FROM_WEST}, {FROM_NORTH}, {FROM_EAST}]
    elif world.layout == "tee":  # split phasing: a left turn into the stem never meets oncoming traffic
        groups = [{FROM_WEST}, {FROM_EAST}, {FROM_NORTH}]
    elif world.layout == "straight" and world.midblock_crossing_m is not None:
        groups = [{FROM_WEST, FROM_EAST}]
    else:
        return PhasePlan([{FROM_WEST, FROM_EAST, FROM_NORTH, FROM_SOUTH}], 30.0, c.walk_s, walk=False)
    return PhasePlan(groups, c.green_s, c.walk_s, walk=True)


def _walk_graph(world: World, qm: float, qs: float):
    """Nodes (name -> point), edges (a, b, crossing kerb point or None) and far nodes of the sidewalk
    network for people walking ``qm`` / ``qs`` metres from the main / side street's centre line."""
    m, s = world.main, world.side
    nodes, edges, far = {}, [], []
    if world.layout == "crossing":
        for sx in (-1, 1):
            for sy in (-1, 1):
                c = f"C{sx}{sy}"
                nodes[c] = np.array([sx * qs, sy * qm])
                nodes[f"Fm{sx}{sy}"] = np.array([sx * PED_ARM_M, sy * qm])
                nodes[f"Fs{sx}{sy}"] = np.array([sx * qs, sy * PED_ARM_M])
                far += [f"Fm{sx}{sy}", f"Fs{sx}{sy}"]
                edges += [(f"Fm{sx}{sy}", c, None), (f"Fs{sx}{sy}", c, None)]
        for sx in (-1, 1):
            for sy in (-1, 1):
                edges.append((f"C{sx}{sy}", f"C{-sx}{sy}", ("x", s.kerb_m + 0.3)))  # across the side street
                edges.append((f"C{sx}{sy}", f"C{sx}{-sy}", ("y", m.kerb_m + 0.3)))  # across the main street
    elif world.layout == "tee":
        for sx in (-1, 1):
            c = f"C{sx}"
            nodes[c] = np.array([sx * qs, qm])
            nodes[f"S{sx}"] = np.array([sx * qs, -qm])
            nodes[f"Fn{sx}"] = np.array([sx * PED_ARM_M, qm])
            nodes[f"Fs{sx}"] = np.array([sx * PED_ARM_M, -qm])
            nodes[f"Fa{sx}"] = np.array([sx * qs, PED_ARM_M])
            far += [f"Fn{sx}", f"Fs{sx}", f"Fa{sx}"]
            edges += [(f"Fn{sx}", c, None), (f"Fa{sx}", c, None), (f"Fs{sx}", f"S{sx}", None),
                      (c, f"S{sx}", ("y", m.kerb_m + 0.3))]
        edges += [("C-1", "C1", ("x", s.kerb_m + 0.3)), ("S-1", "S1", None)]
    else:  # straight
        xc = world.midblock_crossing_m
        for sy in (-1, 1):
            nodes[f"X{sy}"] = np.array([xc if xc is not None else 0.0, sy * qm])
            for sx in (-1, 1):
                nodes[f"F{sx}{sy}"] = np.array([sx * PED_ARM_M, sy * qm])
                far.append(f"F{sx}{sy}")
                edges.append((f"F{sx}{sy}", f"X{sy}", None))
        if xc is not None:
            edges.append(("X-1", "X1", ("y", m.kerb_m + 0.3)))
    return nodes, edges, far


def pedestrian_route(world: World, rng: np.random.Generator) -> tuple[np.ndarray, list]:
    """A random walk (polyline, stops) through the world's sidewalks and crossings, layout frame."""
    if world.layout == "plaza":
        ents = plaza_entrances(world)
        i, j = rng.choice(len(ents), 2, replace=False)
        (pa, na), (pb, nb) = ents[i], ents[j]
        px, py = world.plaza_half_m
        mid = np.array([rng.uniform(-px + 1, px - 1), rng.uniform(-py + 1, py - 1)])
        across = lambda n: np.array([-n[1], n[0]]) * rng.uniform(-1.0, 1.0)  # noqa: E731
        pts = [pa + na * 20 + across(na), pa + across(na), mid, pb + across(nb), pb + nb * 20 + across(nb)]
        return fillet(np.asarray(pts), 1.5), []
    lo_m, hi_m = world.main.ped_band()
    lo_s, hi_s = world.side.ped_band()
    qm, qs = float(rng.uniform(lo_m, hi_m)), float(rng.uniform(lo_s, hi_s))
    nodes, edges, far = _walk_graph(world, qm, qs)
    nbr: dict[str, list] = {}
    for a, b, cross in edges:
        nbr.setdefault(a, []).append((b, cross))
        nbr.setdefault(b, []).append((a, cross))
    for _ in range(50):
        node = str(rng.choice(far))
        path, stops, seen = [node], [], {node}
        while True:
            options = [(b, c) for b, c in nbr[node] if b not in seen and (c is None or len(stops) < 2)]
            if not options:
                break
            b, cross = options[int(rng.integers(len(options)))]
            if cross is not None:
                axis, kerb = cross
                p = nodes[node].copy()
                k = 0 if axis == "x" else 1
                p[k] = np.sign(p[k]) * kerb
                stops.append((p, WALK))
            path.append(b)
            seen.add(b)
            node = b
            if node in far:
                break
        if path[-1] in far and len(path) >= 3:
            return fillet(np.asarray([nodes[n] for n in path]), 0.8), stops
    raise RuntimeError(f"world {world.seed}: no pedestrian route found")


# ------------------------------------------------------------------------------------------------
# The simulator


class WorldSimulator(IntersectionSimulator):
    """Frames of one generated world (see the module docstring); frames(), agents, ray casting and the
    truth are the intersection simulator's."""

    def __init__(self, world: World):
        self.world = world
        self._static = build_static(world)
        super().__init__(world.sim)
        self.signals = signal_plan(world)
        self._routes = [(h, lane, self._route_path(k, poly, stops)) for k, (h, lane, _, poly, stops) in
                        enumerate(vehicle_routes(world))]
        self._sources = sorted({(h, lane) for h, lane, _ in self._routes})
        self._pending = np.zeros(len(self._sources), np.int64)
        self._ped_routes = []  # a fixed repertoire of walks, drawn once

    def _sensor_pose(self) -> np.ndarray:
        return self.world.sensor_pose

    def _static_world(self) -> Shapes:
        return self._static

    def _route_path(self, key, poly, stops) -> int:
        x, y = _rotate(self.world, poly[:, 0], poly[:, 1])
        st = []
        for p, g in stops:
            sx, sy = _rotate(self.world, p[0], p[1])
            st.append((np.array([float(sx), float(sy)]), g))
        return self.paths.add(np.stack([x, y], axis=1), stops=st, key=("route", key))

    def sensor_info(self) -> dict:
        info = super().sensor_info()
        info.update(type="planar laser scanner, simulated (varied world)", height_m=self.world.sensor_height_m)
        return info

    def _pedestrian(self, rng: np.random.Generator) -> int:
        if len(self._ped_routes) < 40 or rng.random() < 0.05:
            poly, stops = pedestrian_route(self.world, rng)
            pid = self._route_path(("ped", len(self.paths)), poly, stops)
            self._ped_routes.append(pid)
            return pid
        return int(self._ped_routes[int(rng.integers(len(self._ped_routes)))])

    def _spawn(self, dt: float) -> None:
        cfg, rng = self.config, self.rng_traffic
        if self._sources:
            rates = [cfg.car_rate_hz if lane == "car" else cfg.cyclist_rate_hz for _, lane in self._sources]
            self._pending += rng.poisson(np.asarray(rates) * dt)
            np.minimum(self._pending, 3, out=self._pending)
        for k, (heading, lane) in enumerate(self._sources):
            if self._pending[k] == 0:
                continue
            choices = [pid for h, ln, pid in self._routes if h == heading and ln == lane]
            pid = int(choices[int(rng.integers(len(choices)))])
            x, y, yaw = self.paths.point(pid, 0.0)
            if not self.agents.clear_lane(x, y, yaw, 14.0 if lane == "car" else 4.0, 7.0, 1.2):
                continue
            if lane == "car":
                spec = CLASS_SPECS["bus" if rng.random() < cfg.bus_share else "car"]
            else:
                spec = CLASS_SPECS["cyclist"]
            self.agents.spawn(spec, pid, 0.0, rng)
            self._pending[k] -= 1
        if self.world.layout == "plaza" and rng.random() < cfg.cyclist_rate_hz * dt:
            pid = self._pedestrian(rng)
            x, y, _ = self.paths.point(pid, 0.0)
            if self.agents.clear_ahead(x, y, 2.0):
                self.agents.spawn(CLASS_SPECS["cyclist"], pid, 0.0, rng)
        self._ped_pending = min(self._ped_pending + int(rng.poisson(cfg.pedestrian_rate_hz * dt)), 6)
        while self._ped_pending > 0:
            pid = self._pedestrian(rng)
            x, y, _ = self.paths.point(pid, 0.0)
            self._ped_pending -= 1
            if self.agents.clear_ahead(x, y, 0.8):
                self.agents.spawn(CLASS_SPECS["pedestrian"], pid, 0.0, rng, stop_offset_m=float(rng.uniform(0.0, 2.5)))


def simulate_world(world: World, out_path, **kwargs):
    """Write a world's frames as a sequence (as :func:`trackcmp.simulate.simulate`)."""
    from . import simulate

    return simulate(world, out_path, **kwargs)


def first_of_each_layout(split: str, frames: int = 1, ranges: WorldRanges | None = None) -> list[int]:
    """Indices of the first world of each layout (in :data:`LAYOUTS` order) in ``split``: a test set that
    covers every layout, chosen by layout alone (every layout ``ranges`` can draw: those of weight > 0)."""
    r = ranges or _default_ranges()
    wanted = [k for k, weight in zip(LAYOUTS, r.layout_weights) if weight > 0]
    found: dict[str, int] = {}
    i = 0
    while len(found) < len(wanted):
        if i >= 10_000:
            raise ValueError(f"no world of layout {sorted(set(wanted) - set(found))} among the first 10,000 of {split}")
        lay = draw_world(world_seed(split, i), frames=frames, ranges=r).layout
        found.setdefault(lay, i)
        i += 1
    return [found[k] for k in wanted]


POOLED_DRIVES = 4  # drives in a pooled evaluation set by default


def pooled_world_indices(split: str, kind: str = "static", count: int | None = None, first: int = 0,
                         ranges: WorldRanges | None = None) -> list[int]:
    """The worlds of a pooled evaluation set in ``split``: ``count`` consecutive ones from ``first``, or by
    default the first world of each layout (static, drawn from ``ranges``) or the first
    :data:`POOLED_DRIVES` drives (driving)."""
    if count is None and kind == "static":
        return first_of_each_layout(split, ranges=ranges)
    return list(range(first, first + (POOLED_DRIVES if count is None else count)))


def write_worlds_sequence(out_path, split: str, indices, frames: int, *, overwrite: bool = False,
                          ranges: WorldRanges | None = None, progress: bool = False):
    """Worlds ``indices`` of ``split``, ``frames`` frames each, one after another in one sequence (for
    pooled evaluation on unseen worlds).

    Each world's frames start a new scene with the identity egomotion; make ``frames`` a multiple of the
    evaluation window (shown + hidden) so that no window spans two worlds.  The provenance lists every
    world (and the frames it occupies).
    """
    from tqdm import tqdm

    from .. import __version__
    from ..geometry import GridGeometry
    from ..sequence import SequenceWriter

    indices = [int(i) for i in indices]
    if not indices or frames < 1:
        raise ValueError(f"give at least one world and one frame; got worlds {indices}, {frames} frames")
    count = len(indices)
    worlds = [draw_world(world_seed(split, i), frames=frames, ranges=ranges) for i in indices]
    provenance = {
        "source": "trackcmp.simulate", "scenario": "worlds", "split": split, "frames_per_world": frames,
        "worlds": [{"seed": w.seed, "frames": [i * frames, (i + 1) * frames], "description": w.describe(),
                    "world": w.model_dump(mode="json")} for i, w in enumerate(worlds)],
        "trackcmp_version": __version__,
    }
    if ranges is not None:  # the distributions they were drawn from, where not the defaults
        provenance["ranges"] = ranges.model_dump(mode="json")
    sensor = {"type": "planar laser scanner, simulated (varied worlds)", "moving": False, "rate_hz": FRAME_RATE_HZ}
    # The static map and visible surfaces as simulate() stores them: without the map the evaluator would
    # estimate static structure over all the worlds at once, where one world's walls are another's street.
    writer = SequenceWriter(out_path, GridGeometry.static_default(), frame_rate_hz=FRAME_RATE_HZ, has_truth=True,
                            has_objects=True, has_surface=True, has_static=True, sensor=sensor, provenance=provenance,
                            overwrite=overwrite)
    dt = 1.0 / FRAME_RATE_HZ
    with writer, tqdm(total=count * frames, desc=f"simulate {count} {split} worlds", unit="frame", disable=not progress,
                      leave=False) as bar:
        for i, w in enumerate(worlds):
            for f in WorldSimulator(w).frames():
                writer.append(f.grid, (i * frames + f.index) * dt, pose=f.pose, egomotion=np.zeros(3), truth=f.truth,
                              objects=f.objects, surface=f.surface, static=f.static)
                bar.update(1)
    return out_path



def write_driving_worlds_sequence(out_path, split: str, indices, frames: int, *, overwrite: bool = False,
                                  progress: bool = False):
    """Varied drives ``indices`` of ``split`` (:func:`draw_driving`), ``frames`` frames each, one after
    another in one sequence (for pooled evaluation of the moving trackers on unseen drives).

    Each drive's first frame carries the identity egomotion (a new scene); within a drive the egomotion
    is the true one between consecutive lidar poses.  Make ``frames`` a multiple of the evaluation
    window so that no window spans two drives.  Truth, objects, visible surfaces and the static map
    are stored as :func:`trackcmp.simulate.simulate` stores them.
    """
    from tqdm import tqdm

    from .. import __version__, se2
    from ..geometry import GridGeometry
    from ..sequence import SequenceWriter
    from . import make_simulator

    indices = [int(i) for i in indices]
    if not indices or frames < 1:
        raise ValueError(f"give at least one drive and one frame; got drives {indices}, {frames} frames")
    configs = [draw_driving(world_seed(split, i), frames=frames) for i in indices]
    sims = [make_simulator(c) for c in configs]
    provenance = {
        "source": "trackcmp.simulate", "scenario": "driving-worlds", "split": split, "frames_per_world": frames,
        "worlds": [{"seed": world_seed(split, i), "frames": [k * frames, (k + 1) * frames], "config": c.model_dump(mode="json")}
                   for k, (i, c) in enumerate(zip(indices, configs))],
        "trackcmp_version": __version__,
    }
    rate = sims[0].frame_rate_hz
    writer = SequenceWriter(out_path, GridGeometry.moving_default(), frame_rate_hz=rate, has_truth=True, has_objects=True,
                            has_surface=True, has_static=True, sensor=sims[0].sensor_info(), provenance=provenance,
                            overwrite=overwrite)
    with writer, tqdm(total=len(sims) * frames, desc=f"simulate {len(sims)} {split} drives", unit="frame",
                      disable=not progress, leave=False) as bar:
        for k, sim in enumerate(sims):
            previous = None
            for f in sim.frames():
                ego = np.zeros(3) if previous is None else se2.egomotion_from_poses(np.stack([previous, f.pose]))[1]
                writer.append(f.grid, (k * frames + f.index) / rate, pose=f.pose, egomotion=ego, truth=f.truth,
                              objects=f.objects, surface=f.surface, static=f.static)
                previous = np.asarray(f.pose, dtype=np.float64)
                bar.update(1)
    return out_path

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
    from .config import DrivingConfig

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
