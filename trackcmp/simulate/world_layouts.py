"""The static scene of a varied world: buildings along the streets (setbacks, pillars, alleys, plaza
openings), the kerb side (parked cars, street furniture, trees), and a free place for the sensor.

Built in the layout frame (:mod:`.world_spec`), then turned into the world frame
(:func:`layout_to_world`); only what crosses the sensor's scan plane is kept.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .agents import CLASS_SPECS
from .world import BOX, Shapes
from .world_spec import ARM_M, Street, World


def layout_to_world(world: World, x, y):
    c, s = np.cos(world.rotation_rad), np.sin(world.rotation_rad)
    x, y = np.asarray(x, float), np.asarray(y, float)
    return c * x - s * y, s * x + c * y


def _shapes_to_world(world: World, shapes: Shapes) -> Shapes:
    x, y = layout_to_world(world, shapes.x, shapes.y)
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
    return _shapes_to_world(world, shapes)


def _inside(shapes: Shapes, x: float, y: float, margin: float) -> bool:
    """True when (x, y) lies within ``margin`` metres of any footprint."""
    dx, dy = shapes.x - x, shapes.y - y
    c, s = np.cos(shapes.yaw), np.sin(shapes.yaw)
    lx, ly = np.abs(c * dx + s * dy), np.abs(-s * dx + c * dy)
    box = (lx <= shapes.half_length + margin) & (ly <= shapes.half_width + margin)
    circ = np.hypot(dx, dy) <= shapes.half_length + margin
    return bool(np.any(np.where(shapes.kind == BOX, box, circ)))


def place_sensor(world: World, static: Shapes, rng: np.random.Generator) -> tuple[float, float, float]:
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
        wx, wy = layout_to_world(world, x, y)
        if not _inside(static, float(wx), float(wy), 0.4):
            yaw_w = float(np.arctan2(np.sin(yaw + world.rotation_rad), np.cos(yaw + world.rotation_rad)))
            return float(wx), float(wy), yaw_w
    raise RuntimeError(f"world {world.seed}: found no free place for the sensor")
