"""Simulated range sensors: a planar laser scanner and a multi-ring 3D lidar, by vectorised ray casting.

Rays start at the sensor and are cast against :class:`~trackcmp.simulate.world.Shapes` given in the
sensor frame (x forward, y left, z up, origin at the sensor).  Beam azimuths are uniformly spaced,
``azimuth_i = first + i * step`` for i in 0..n-1, on a circle of ``round(2 pi / step)`` positions,
which lets every shape be paired only with the beams inside the angular sector it subtends
(its bounding circle seen from the sensor) instead of with every beam.  Entry/exit distances of a
ray with a box come from the slab test in the box's frame, with a circle from the quadratic.

The 3D lidar is the planar cast per azimuth followed by a per-ring test of heights: along a ray of
elevation e the height above the ground at horizontal distance d is ``h + d tan(e)``, so a prism of
height H is hit where that lies in [0, H] inside the footprint's [entry, exit] interval; walls and
roofs both come out of this.  The ground plane z = 0 ends every downward ray.  Shapes so tall that
every ring hits them end the search on that azimuth (occlusion culling), which keeps the per-ring
work to the few shapes in front of the first wall.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .world import BOX, Shapes


@dataclass(frozen=True)
class BeamCircle:
    """``count`` beams at ``first_rad + i * step_rad`` on a circle of ``positions`` equally spaced azimuths."""

    first_rad: float
    step_rad: float
    count: int

    def __post_init__(self):
        if not (self.step_rad > 0 and self.count >= 1):
            raise ValueError(f"a beam set needs a positive step and at least one beam; got {self.step_rad}, {self.count}")
        if abs(self.positions * self.step_rad - 2 * np.pi) > 1e-9:
            raise ValueError(f"the beam step ({np.degrees(self.step_rad):g} deg) must divide 360 deg")
        if self.count > self.positions:
            raise ValueError(f"{self.count} beams of {np.degrees(self.step_rad):g} deg exceed a full circle")

    @property
    def positions(self) -> int:
        return int(round(2 * np.pi / self.step_rad))

    @property
    def angles(self) -> np.ndarray:
        return self.first_rad + np.arange(self.count) * self.step_rad


def _sector_pairs(shapes: Shapes, beams: BeamCircle, max_range_m: float):
    """(shape index, beam index) for every beam that may meet each shape's bounding circle."""
    r = np.hypot(shapes.x, shapes.y)
    rho = shapes.bounding_radius
    reachable = r - rho <= max_range_m
    around = r <= rho  # the sensor sits inside the bounding circle: every beam
    theta = np.arctan2(shapes.y, shapes.x)
    alpha = np.arcsin(np.clip(rho / np.maximum(r, 1e-12), 0.0, 1.0))
    lo = np.ceil((theta - alpha - beams.first_rad) / beams.step_rad - 1e-9).astype(np.int64)
    hi = np.floor((theta + alpha - beams.first_rad) / beams.step_rad + 1e-9).astype(np.int64)
    n = beams.positions
    cnt = np.clip(hi - lo + 1, 0, n)
    cnt = np.where(around, n, cnt)
    lo = np.where(around, 0, lo)
    cnt = np.where(reachable, cnt, 0)
    owner = np.repeat(np.arange(r.size), cnt)
    start = np.cumsum(cnt) - cnt
    beam = (np.repeat(lo, cnt) + (np.arange(int(cnt.sum())) - np.repeat(start, cnt))) % n
    inside = beam < beams.count  # a partial field of view: the positions past the last beam are not beams
    return owner[inside], beam[inside]


def _entry_exit(shapes: Shapes, owner: np.ndarray, cos_b: np.ndarray, sin_b: np.ndarray):
    """Distances (metres) along unit rays from the origin at which each ray enters and leaves its shape.

    Misses get entry = +inf.
    """
    x, y = shapes.x[owner], shapes.y[owner]
    t_in = np.full(owner.size, np.inf)
    t_out = np.full(owner.size, -np.inf)
    box = shapes.kind[owner] == BOX
    if box.any():
        i = np.flatnonzero(box)
        yaw = shapes.yaw[owner[i]]
        c, s = np.cos(yaw), np.sin(yaw)
        bx, by, dc, ds = x[i], y[i], cos_b[i], sin_b[i]
        # Ray in the box frame: origin o = R(-yaw)(0 - b), direction d = R(-yaw) dir.
        ox, oy = -(c * bx + s * by), -(-s * bx + c * by)
        dx, dy = c * dc + s * ds, -s * dc + c * ds
        dx = np.where(np.abs(dx) < 1e-12, 1e-12, dx)
        dy = np.where(np.abs(dy) < 1e-12, 1e-12, dy)
        hl, hw = shapes.half_length[owner[i]], shapes.half_width[owner[i]]
        ax, bx_ = (-hl - ox) / dx, (hl - ox) / dx
        ay, by_ = (-hw - oy) / dy, (hw - oy) / dy
        lo = np.maximum(np.minimum(ax, bx_), np.minimum(ay, by_))
        hi = np.minimum(np.maximum(ax, bx_), np.maximum(ay, by_))
        ok = (hi >= lo) & (hi >= 0)
        t_in[i] = np.where(ok, np.maximum(lo, 0.0), np.inf)
        t_out[i] = np.where(ok, hi, -np.inf)
    if not box.all():
        i = np.flatnonzero(~box)
        proj = x[i] * cos_b[i] + y[i] * sin_b[i]
        rad = shapes.half_length[owner[i]]
        disc = proj * proj - (x[i] ** 2 + y[i] ** 2) + rad * rad
        root = np.sqrt(np.maximum(disc, 0.0))
        ok = (disc >= 0) & (proj + root >= 0)
        t_in[i] = np.where(ok, np.maximum(proj - root, 0.0), np.inf)
        t_out[i] = np.where(ok, proj + root, -np.inf)
    return t_in, t_out


class PlanarScanner:
    """A 2D laser scanner: ranges (metres) of the nearest footprint along each beam, ``inf`` for no return."""

    def __init__(self, beams: BeamCircle, max_range_m: float):
        if not (max_range_m > 0 and np.isfinite(max_range_m)):
            raise ValueError(f"max_range_m must be a positive finite number of metres; got {max_range_m}")
        self.beams = beams
        self.max_range_m = float(max_range_m)
        self.angles = beams.angles
        self._cos, self._sin = np.cos(self.angles), np.sin(self.angles)

    def cast(self, shapes: Shapes) -> np.ndarray:
        """True ranges (count,) float64 against shapes in the sensor frame.

        Shapes raised off the ground (base > 0: balconies, overhangs) pass over the scan plane.
        """
        ranges = np.full(self.beams.count, np.inf)
        owner, beam, t_in = self.cast_each(shapes)
        np.minimum.at(ranges, beam, t_in)
        return ranges

    def cast_each(self, shapes: Shapes) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Every shape cast *alone*: (owner, beam, range m) of each beam that would return from
        shape ``owner`` if no other shape stood in the way, within ``max_range_m``.

        A beam's range on a shape is where it enters it, so each shape hides its own far side
        (self-occlusion is kept).  Shapes raised off the ground (base > 0) pass over the scan plane;
        ``owner`` indexes ``shapes`` as given.
        """
        keep = np.flatnonzero(shapes.base <= 0)
        if keep.size < len(shapes):
            shapes = shapes.select(keep)
        empty = np.zeros(0, np.int64)
        if len(shapes) == 0:
            return empty, empty, np.zeros(0)
        owner, beam = _sector_pairs(shapes, self.beams, self.max_range_m)
        t_in, _ = _entry_exit(shapes, owner, self._cos[beam], self._sin[beam])
        hit = t_in <= self.max_range_m
        return keep[owner[hit]], beam[hit], t_in[hit]


def tilt_rotation(roll_rad: float, pitch_rad: float) -> np.ndarray:
    """3 x 3 rotation from a sensor frame tilted by ``roll`` (about x) then ``pitch`` (about y) to the level frame."""
    cr, sr, cp, sp = np.cos(roll_rad), np.sin(roll_rad), np.cos(pitch_rad), np.sin(pitch_rad)
    rx = np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])
    ry = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
    return ry @ rx


@dataclass
class Sweep:
    """One lidar revolution cast in the *level* frame (z up, origin at the sensor, heading of the sensor).

    dist: (beams, rings) horizontal distance of each ray's hit, metres (inf = no return);
    refl: reflectivity of the surface hit; tan: tangent of each ray's elevation in the level frame;
    rotation: sensor-to-level rotation (the sensor's roll and pitch).
    """

    dist: np.ndarray
    refl: np.ndarray
    tan: np.ndarray
    rotation: np.ndarray


class MultiRingLidar:
    """A spinning multi-ring lidar over a flat ground: one ray per (ring elevation, azimuth).

    elevations_rad: ring elevations in the sensor frame (radians, up positive); sensor_height_m:
    height of the optical centre above the ground.  The sensor may be tilted (roll, pitch) with the
    vehicle body: each ray is then cast along its nominal azimuth at the elevation it has in the
    level frame, so its hit is exact, and the points are rotated into the tilted sensor frame (where
    a ray off the tilt's plane thus deviates from its ring's elevation to second order in the tilt:
    0.012 deg at 2 deg of pitch).
    """

    def __init__(self, beams: BeamCircle, elevations_rad, sensor_height_m: float, max_range_m: float):
        self.beams = beams
        self.elevations = np.asarray(elevations_rad, dtype=float).reshape(-1)
        if self.elevations.size < 1:
            raise ValueError("a lidar needs at least one ring")
        if np.any(np.abs(self.elevations) >= np.radians(80.0)):
            raise ValueError("ring elevations must lie within (-80, 80) degrees")
        if not sensor_height_m > 0:
            raise ValueError(f"sensor_height_m must be positive; got {sensor_height_m}")
        if not (max_range_m > 0 and np.isfinite(max_range_m)):
            raise ValueError(f"max_range_m must be a positive finite number of metres; got {max_range_m}")
        self.sensor_height_m = float(sensor_height_m)
        self.max_range_m = float(max_range_m)
        az = beams.angles
        self._cos, self._sin = np.cos(az), np.sin(az)
        ce, se = np.cos(self.elevations), np.sin(self.elevations)
        # Unit ray directions in the sensor frame, (beams, rings, 3).
        self._dirs = np.stack([np.outer(self._cos, ce), np.outer(self._sin, ce), np.broadcast_to(se, (az.size, ce.size))], axis=-1)

    def level_tan(self, rotation: np.ndarray) -> np.ndarray:
        """tan(elevation) in the level frame of every ray, (beams, rings), for a sensor-to-level rotation."""
        z = np.clip(self._dirs @ rotation[2], -1.0, 1.0)
        tan = z / np.sqrt(1.0 - z * z)
        # Exactly level rays would divide by zero below; tilt them by a negligible amount.
        return np.where(np.abs(tan) < 1e-9, 1e-9, tan)

    def cast(self, shapes: Shapes, *, roll_rad: float = 0.0, pitch_rad: float = 0.0,
             ground_reflectivity: float = 0.15) -> Sweep:
        """Cast every ray against ``shapes`` (level frame: the sensor frame without its tilt) and the ground."""
        nb, nr = self.beams.count, self.elevations.size
        h = self.sensor_height_m
        rotation = tilt_rotation(roll_rad, pitch_rad)
        tan_all = self.level_tan(rotation)
        with np.errstate(divide="ignore"):
            dist = np.where(tan_all < 0, -h / tan_all, np.inf)  # the ground
        refl = np.full((nb, nr), ground_reflectivity)
        if len(shapes):
            owner, beam = _sector_pairs(shapes, self.beams, self.max_range_m)
            t_in, t_out = _entry_exit(shapes, owner, self._cos[beam], self._sin[beam])
            hit2d = np.isfinite(t_in) & (t_in <= self.max_range_m)
            owner, beam, t_in, t_out = owner[hit2d], beam[hit2d], t_in[hit2d], t_out[hit2d]
            height, base = shapes.height[owner], shapes.base[owner]
            # Occlusion culling: a shape that every ray of the azimuth meets at or before its entry ends it.
            full = (base <= 0) & (height >= h + t_in * max(float(tan_all.max()), 0.0))
            cutoff = np.full(nb, np.inf)
            np.minimum.at(cutoff, beam[full], t_in[full])
            keep = t_in <= cutoff[beam]
            owner, beam, t_in, t_out = owner[keep], beam[keep], t_in[keep], t_out[keep]
            height, base = height[keep], base[keep]
            # Per ray: the heights h + d tan(e) lie in [base, top] for d in [lower, upper].
            tan = tan_all[beam]
            up = tan > 0
            to_top, to_base = (height - h)[:, None] / tan, (base - h)[:, None] / tan
            lower = np.maximum(np.where(up, to_base, to_top), 0.0)
            upper = np.where(up, to_top, to_base)
            d = np.maximum(t_in[:, None], lower)
            d = np.where(d <= np.minimum(t_out[:, None], upper), d, np.inf)
            np.minimum.at(dist, beam, d)
            # Reflectivity of the surface that won each ray.
            won = np.isfinite(d) & (d == dist[beam])
            pr, ring = np.nonzero(won)
            refl[beam[pr], ring] = shapes.reflectivity[owner[pr]]
        dist[dist * np.sqrt(1.0 + tan_all**2) > self.max_range_m] = np.inf
        return Sweep(dist, refl, tan_all, rotation)

    def points(self, sweep: Sweep, range_noise_m: float = 0.0, dropout: float = 0.0,
               rng: np.random.Generator | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Clouds (P, 4) float32 x y z intensity of a sweep, with optional sensor noise:
        ``(sensor_frame, level_frame)``, the same points in the tilted sensor frame and levelled.

        Range noise is Gaussian along each ray (sigma ``range_noise_m`` metres of 3D range); each ray is
        lost with probability ``dropout``.  Noise is drawn for every ray, returned or not, so that the
        random stream does not depend on the scene.
        """
        secant = np.sqrt(1.0 + sweep.tan**2)
        rng3 = sweep.dist * secant  # 3D range
        if range_noise_m > 0 or dropout > 0:
            if rng is None:
                raise ValueError("sensor noise needs a random generator")
            noise = rng.standard_normal(rng3.shape) * range_noise_m
            lost = rng.random(rng3.shape) < dropout
            rng3 = np.where(lost, np.inf, np.maximum(rng3 + noise, 0.0))
        ok = np.isfinite(rng3) & (rng3 <= self.max_range_m) & (rng3 > 0)
        b, r = np.nonzero(ok)
        horiz = rng3[b, r] / secant[b, r]
        level = np.empty((b.size, 4))
        level[:, 0] = horiz * self._cos[b]
        level[:, 1] = horiz * self._sin[b]
        level[:, 2] = horiz * sweep.tan[b, r]
        level[:, 3] = sweep.refl[b, r]
        sensor = level.copy()
        if not np.allclose(sweep.rotation, np.eye(3)):
            sensor[:, :3] = level[:, :3] @ sweep.rotation  # p_sensor = R^T p_level, row-wise
        return sensor.astype(np.float32), level.astype(np.float32)


def apply_scan_noise(ranges: np.ndarray, range_noise_m: float, dropout: float, rng: np.random.Generator | None):
    """Gaussian range noise (sigma metres) on returns and per-beam dropout (no return = ``inf``).

    Draws for every beam so that the random stream does not depend on the scene.
    """
    if range_noise_m <= 0 and dropout <= 0:
        return ranges
    if rng is None:
        raise ValueError("sensor noise needs a random generator")
    noise = rng.standard_normal(ranges.shape) * range_noise_m
    lost = rng.random(ranges.shape) < dropout
    out = np.where(np.isfinite(ranges), np.maximum(ranges + noise, 0.0), np.inf)
    out[lost] = np.inf
    return out
