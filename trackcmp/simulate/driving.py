"""The ``driving`` scenario: an ego vehicle with a roof lidar driving a grid of city streets.

World frame: a rectangular street grid, streets along x and y through the nodes
``(X[i], Y[j])``, blocks 60-100 m long.  Each street has one 3.5 m lane per direction (keep right),
a 2.2 m parking lane on each side (kerb 5.7 m from the centre line) and sidewalks up to the building
line at 9.5 m.  Blocks are lined with buildings of varied width, height and setback whose facades
are made of panels at slightly different depths with recesses, some with pillars, overhanging upper
storeys, balconies or awnings, steps and bins, and alleys between buildings; lamp posts, trees
(trunk and crown) and parked cars line the kerbs, so a scan always holds corners, poles and
facades at several depths (no featureless corridor).

The ego starts from rest, drives the network and picks a turn at every junction (never leaving the
grid), with a desired speed that wanders around ``mean_speed_mps`` and slows for curves, junctions
and traffic (about 8 m/s, 18-20 mph, on average).  Other cars and buses appear 30-110 m from the
ego, half of them on its way (oncoming, or arriving at its next junction from the side), drive
random routes and vanish when far; at junctions they go first come first served, none entering
while a vehicle on a crossing movement is inside, and give way to the ego.  Pedestrians walk around
the blocks on the sidewalks.

The sensor is a 32-ring lidar (HDL-32E-like: -30.67 to +10.67 deg, 1024 azimuths, 80 m, 10 Hz)
1.73 m above the ground at the centre of the ego vehicle, rolling and pitching slightly with the
body.  Each frame yields its full 3D cloud (in the tilted lidar frame) and, from the levelled
cloud, the 2D scan of the 0.6-1.5 m height band via :func:`trackcmp.raytrace.cloud_to_scan`, which
is ray-traced into the moving-vehicle grid as real lidar data would be.
"""

from __future__ import annotations

from typing import Iterator

import numpy as np

from .. import se2
from ..geometry import GridGeometry
from ..raytrace import cloud_to_scan, raytracer_for
from .agents import CLASS_SPECS, PATH_STEP_M, AgentPool, PathTable, fillet
from .config import DrivingConfig
from .scene import STATIC_ID_BASE, SimFrame, near_grid, static_objects
from .sensor import BeamCircle, MultiRingLidar, PlanarScanner
from .surface import visible_surface
from .world import Shapes, rasterise

LANE_OFFSET_M = 1.75
PARKING_OFFSET_M = 4.6
KERB_M = 5.7
LAMP_OFFSET_M = 6.0
BUILDING_LINE_M = 9.5
JUNCTION_M = KERB_M + 1.0  # stop line distance from a node
PED_LINES_M = tuple(np.round(np.linspace(6.5, 8.7, 6), 3))
HEADINGS = ((1, 0), (0, 1), (-1, 0), (0, -1))  # E N W S as unit steps in node indices


def _compatible(m1, m2) -> bool:
    """Whether two junction movements (heading in, heading out) can go at once."""
    (a_in, a_out), (b_in, b_out) = m1, m2
    if a_in == b_in:
        return True
    opposite = a_in == (-b_in[0], -b_in[1])
    a_left = a_out == (-a_in[1], a_in[0])
    b_left = b_out == (-b_in[1], b_in[0])
    return opposite and not a_left and not b_left


class StreetGrid:
    """Node coordinates of the street grid and the static structure along its streets."""

    def __init__(self, blocks: int, rng: np.random.Generator):
        self.nx = self.ny = blocks + 1
        self.X = np.concatenate([[0.0], np.cumsum(rng.uniform(60.0, 100.0, blocks))])
        self.Y = np.concatenate([[0.0], np.cumsum(rng.uniform(60.0, 100.0, blocks))])
        parts = []
        for i in range(blocks):
            for j in range(blocks):
                parts.append(self._block(i, j, rng))
        self.parked = self._parked_cars(rng)
        poles = self._poles(rng)
        self.static = Shapes.concat(parts + [poles])
        self.all_static = Shapes.concat([self.static, self.parked])

    def node_xy(self, i: int, j: int) -> np.ndarray:
        return np.array([self.X[i], self.Y[j]])

    def valid(self, i: int, j: int) -> bool:
        return 0 <= i < self.nx and 0 <= j < self.ny

    def _block(self, i: int, j: int, rng) -> Shapes:
        """Buildings along the four faces of block (i, j).

        Each building is a box set back from the building line, fronted by facade panels 1.2-4 m wide
        at slightly different depths with recesses (doors, shop windows) between them, some only a
        storey high; pillars, entrance steps and bins stand in front of some.  So facades have corners
        every few metres at every height the lidar sees, which pins odometry along the street.
        """
        x0, x1 = self.X[i] + BUILDING_LINE_M, self.X[i + 1] - BUILDING_LINE_M
        y0, y1 = self.Y[j] + BUILDING_LINE_M, self.Y[j + 1] - BUILDING_LINE_M
        boxes, circles = [], []  # (x, y, yaw, length, width, height, reflectivity[, base]), (x, y, r, height, refl)
        raised = []  # boxes off the ground: (x, y, yaw, length, width, top, reflectivity, base)
        # Four faces: (origin, along unit, inward unit, face length, depth available)
        faces = [
            (np.array([x0, y0]), np.array([1.0, 0.0]), np.array([0.0, 1.0]), x1 - x0, y1 - y0),
            (np.array([x1, y0]), np.array([0.0, 1.0]), np.array([-1.0, 0.0]), y1 - y0, x1 - x0),
            (np.array([x1, y1]), np.array([-1.0, 0.0]), np.array([0.0, -1.0]), x1 - x0, y1 - y0),
            (np.array([x0, y1]), np.array([0.0, -1.0]), np.array([1.0, 0.0]), y1 - y0, x1 - x0),
        ]
        for origin, along, inward, length, room in faces:
            yaw = float(np.arctan2(along[1], along[0]))
            t = 0.0
            while t < length - 2.0:
                w = min(rng.uniform(8.0, 22.0), length - t)
                back = rng.uniform(0.0, 1.5) if rng.random() < 0.85 else rng.uniform(2.5, 5.0)
                depth = min(rng.uniform(8.0, 18.0), room / 2 - back)
                h = rng.uniform(5.0, 25.0)
                refl = rng.uniform(0.15, 0.85)
                at = lambda a, off: origin + along * a + inward * (back + off)  # noqa: E731
                if depth > 1.5:
                    c = at(t + w / 2, 0.6 + depth / 2)
                    boxes.append((c[0], c[1], yaw, w, depth, h, refl))
                    u = 0.0
                    while u < w - 0.3:
                        pw = min(rng.uniform(1.2, 4.0), w - u)
                        if rng.random() < 0.75:  # a panel; else a 0.6 m recess
                            proud = rng.uniform(0.0, 0.3)
                            ph = h if rng.random() < 0.6 else min(h, rng.uniform(2.5, 4.5))
                            c = at(t + u + pw / 2, 0.6 - (0.6 + proud) / 2)
                            boxes.append((c[0], c[1], yaw, pw, 0.6 + proud, ph, float(np.clip(refl + rng.normal(0, 0.1), 0, 1))))
                        u += pw
                if depth > 1.5 and h > 6.0 and w > 4.0:
                    # Horizontal edges at several heights (what pins a scan matcher's pitch and height):
                    # an overhanging upper storey, or balconies on every floor, and shop awnings.
                    if rng.random() < 0.3:
                        out = rng.uniform(0.6, 1.2)
                        base = rng.uniform(3.0, 4.5)
                        c = at(t + w / 2, -out / 2)
                        raised.append((c[0], c[1], yaw, w, out, h, refl, base))
                    elif rng.random() < 0.5:
                        for floor in np.arange(3.2, h - 1.0, 3.0):
                            for a in t + rng.uniform(1.5, w - 1.5, size=max(1, int(w // 6))):
                                c = at(a, -0.5)
                                raised.append((c[0], c[1], yaw, rng.uniform(2.0, 3.0), 1.0, floor + 0.25, 0.5, floor))
                    if rng.random() < 0.3:
                        a = t + rng.uniform(2.0, max(w - 2.0, 2.1))
                        c = at(a, -0.75)
                        raised.append((c[0], c[1], yaw, rng.uniform(3.0, 6.0), 1.5, 2.7, rng.uniform(0.3, 0.9), 2.4))
                if rng.random() < 0.3 and w > 6:  # pillars proud of the facade
                    for a in np.arange(1.0, w - 0.5, rng.uniform(2.5, 4.0)):
                        c = at(t + a, -0.5)
                        boxes.append((c[0], c[1], yaw, 0.45, 0.45, 5.0, 0.6))
                if rng.random() < 0.3:  # entrance steps (below the height band)
                    c = at(t + w / 2, -0.8)
                    boxes.append((c[0], c[1], yaw, 2.0, 1.0, 0.35, 0.4))
                if rng.random() < 0.3:  # a bin
                    c = at(t + rng.uniform(0.5, w - 0.5), -0.65)
                    circles.append((c[0], c[1], 0.3, 1.0, 0.3))
                t += w + (rng.uniform(2.0, 5.0) if rng.random() < 0.15 else 0.0)
        b = np.array(boxes, dtype=float).reshape(-1, 7)
        r = np.array(raised, dtype=float).reshape(-1, 8)
        c = np.array(circles, dtype=float).reshape(-1, 5)
        return Shapes.concat([Shapes.boxes(*b.T), Shapes.boxes(*r.T), Shapes.circles(*c.T)])

    def _street_sides(self):
        """Every street edge between adjacent nodes: (a, b, direction unit, left normal unit, length)."""
        for i in range(self.nx):
            for j in range(self.ny):
                a = self.node_xy(i, j)
                for di, dj in ((1, 0), (0, 1)):
                    if self.valid(i + di, j + dj):
                        b = self.node_xy(i + di, j + dj)
                        d = (b - a) / np.hypot(*(b - a))
                        yield a, b, d, np.array([-d[1], d[0]]), float(np.hypot(*(b - a)))

    def _parked_cars(self, rng) -> Shapes:
        xs, ys, yaws, ls, ws, hs, rs = [], [], [], [], [], [], []
        for a, b, d, n, length in self._street_sides():
            for side in (-1.0, 1.0):
                for t in np.arange(JUNCTION_M + 8.0, length - JUNCTION_M - 8.0, 6.3):
                    if rng.random() < 0.55:
                        p = a + d * (t + rng.uniform(-0.4, 0.4)) + n * side * (PARKING_OFFSET_M + rng.uniform(-0.15, 0.15))
                        xs.append(p[0]), ys.append(p[1])
                        yaws.append(np.arctan2(d[1], d[0]) + rng.uniform(-0.04, 0.04) + (np.pi if side < 0 else 0.0))
                        ls.append(rng.uniform(4.0, 4.9)), ws.append(rng.uniform(1.7, 1.9))
                        hs.append(rng.uniform(1.4, 1.65)), rs.append(rng.uniform(0.3, 0.9))
        return Shapes.boxes(np.array(xs), np.array(ys), np.array(yaws), np.array(ls), np.array(ws), np.array(hs), np.array(rs))

    def _poles(self, rng) -> Shapes:
        """Lamp posts and trees (trunk and crown) along the kerbs, sign poles near the corners."""
        xs, ys, rs, hs = [], [], [], []
        crowns = []  # (x, y, radius, top, reflectivity, base)
        for a, b, d, n, length in self._street_sides():
            for side in (-1.0, 1.0):
                for t in np.arange(JUNCTION_M + rng.uniform(3.0, 12.0), length - JUNCTION_M, rng.uniform(18.0, 30.0)):
                    p = a + d * t + n * side * LAMP_OFFSET_M
                    tree = rng.random() < 0.3
                    xs.append(p[0]), ys.append(p[1]), rs.append(rng.uniform(0.15, 0.3) if tree else 0.12)
                    hs.append(5.0 if tree else 6.5)
                    if tree:  # a crown over the kerb, clear of the driving lane and of buses
                        crowns.append((p[0], p[1], rng.uniform(1.5, 2.4), rng.uniform(5.5, 8.0), 0.35, rng.uniform(2.6, 3.4)))
                # a sign pole near the corner
                p = a + d * (JUNCTION_M + 1.0) + n * side * LAMP_OFFSET_M
                xs.append(p[0]), ys.append(p[1]), rs.append(0.06), hs.append(2.8)
        k = np.array(crowns, dtype=float).reshape(-1, 6)
        crown = Shapes.build(np.ones(len(k)), k[:, 0], k[:, 1], np.zeros(len(k)), k[:, 2], k[:, 2], k[:, 3], k[:, 4], k[:, 5])
        return Shapes.concat([Shapes.circles(np.array(xs), np.array(ys), np.array(rs), np.array(hs), 0.7), crown])


class DrivingSimulator:
    """Generates the frames of one ``driving`` run (see the module docstring)."""

    def __init__(self, config: DrivingConfig | None = None):
        self.config = cfg = config or DrivingConfig()
        seeds = np.random.SeedSequence(cfg.seed).spawn(5)
        self.rng_world, self.rng_traffic, self.rng_noise, self.rng_ego, self.rng_body = (
            np.random.default_rng(s) for s in seeds)
        self.geometry = GridGeometry.moving_default()
        self.frame_rate_hz = cfg.frame_rate_hz
        self.world = StreetGrid(cfg.blocks, self.rng_world)
        n = cfg.azimuths
        self.beams = BeamCircle(-np.pi + np.pi / n, 2 * np.pi / n, n)  # the centres of cloud_to_scan's bins
        elevations = np.radians(np.linspace(cfg.elevation_min_deg, cfg.elevation_max_deg, cfg.rings)) if cfg.rings > 1 \
            else np.radians([cfg.elevation_min_deg])
        self.lidar = MultiRingLidar(self.beams, elevations, cfg.sensor_height_m, cfg.max_range_m)
        self.scan_angles = self.beams.angles
        self.tracer = raytracer_for(self.scan_angles, self.geometry)
        g = self.geometry
        self.surface_scanner = PlanarScanner(self.beams, float(np.hypot(g.x_max_m - g.x_min_m, g.y_max_m - g.y_min_m)))
        self.paths = PathTable()
        self.agents = AgentPool(self.paths)
        self._box = {}  # path id -> (junction index, s at its entry, s at its exit, (heading in, heading out))
        self._next_node = {}  # path id -> node reached at its end, heading
        self._seg_node = {}  # path id -> the junction it passes
        p = self.world.parked
        self.parked_ids = STATIC_ID_BASE + np.arange(len(p))  # apart from the road users' ids
        self._speed_dev = 0.0
        self._wobble = np.zeros(2)  # roll, pitch road wobble, radians
        self._last_ego = None
        self._time = 0.0  # seconds of scene time stepped so far
        self._arrival = {}  # (agent id, junction) -> scene time it was expected at the junction
        # The ego starts in the middle of the grid heading east or north.
        i0, j0 = self.world.nx // 2, self.world.ny // 2
        heading = HEADINGS[int(self.rng_ego.integers(0, 2))]
        pid = self._segment((i0, j0), heading, self._choose_turn((i0, j0), heading, self.rng_ego))
        # It starts from rest, as a recording does (and as odometry expects from its first frames).
        self.ego_id = self.agents.spawn(CLASS_SPECS["car"], pid, 0.0, self.rng_ego, speed=0.0)
        self.agents.v0[-1] = cfg.mean_speed_mps
        self.agents.accel[-1] = 2.5  # a brisk driver: back to speed soon after junctions and turns
        self._populate(initial=True)

    # ---------------------------------------------------------------- network paths
    def _turns(self, node, heading):
        """Headings that leave ``node`` without a U-turn and stay on the grid."""
        i, j = node
        out = []
        for h in HEADINGS:
            if h == (-heading[0], -heading[1]):
                continue
            if self.world.valid(i + h[0], j + h[1]):
                out.append(h)
        return out

    def _choose_turn(self, node, heading, rng, straight_p: float = 0.4):
        options = self._turns(node, heading)
        if heading in options and len(options) > 1:
            p = np.array([straight_p if h == heading else (1 - straight_p) / (len(options) - 1) for h in options])
        else:
            p = np.full(len(options), 1.0 / len(options))
        return options[int(rng.choice(len(options), p=p))]

    def _segment(self, node, heading, out_heading) -> int:
        """Path from the middle of the street arriving at ``node`` along ``heading`` to the middle of the next."""
        key = (node, heading, out_heading)
        pid = self.paths.lookup(key)
        if pid is not None:
            return pid
        i, j = node
        c = self.world.node_xy(i, j)
        prev = self.world.node_xy(i - heading[0], j - heading[1]) if self.world.valid(i - heading[0], j - heading[1]) \
            else c - np.asarray(heading, float) * 80.0
        nxt = self.world.node_xy(i + out_heading[0], j + out_heading[1])
        d_in, d_out = np.asarray(heading, float), np.asarray(out_heading, float)
        r_in, r_out = np.array([d_in[1], -d_in[0]]), np.array([d_out[1], -d_out[0]])
        o = LANE_OFFSET_M
        start = 0.5 * (prev + c) + r_in * o
        end = 0.5 * (c + nxt) + r_out * o
        if out_heading == heading:
            pts = [start, end]
            radius = 0.0
        else:
            pts = [start, c + o * (r_in + r_out), end]
            right_turn = bool(np.allclose(d_out, r_in))
            radius = 7.5 if right_turn else 11.0
        entry = c - d_in * JUNCTION_M + r_in * o
        exit_ = c + d_out * JUNCTION_M + r_out * o
        pid = self.paths.add(fillet(pts, radius), lateral_accel=3.0, stops=[(entry, 0)], key=key)
        # Arc length where the path leaves the junction: the sample nearest the exit point.
        f = self.paths.flat[self.paths.start[pid]: self.paths.start[pid] + self.paths.count[pid]]
        s_exit = int(np.argmin(np.hypot(f[:, 0] - exit_[0], f[:, 1] - exit_[1]))) * PATH_STEP_M
        self._box[pid] = (i * self.world.ny + j, float(self.paths.stop_s[pid, 0]), s_exit, (heading, out_heading))
        self._next_node[pid] = ((i + out_heading[0], j + out_heading[1]), out_heading)
        self._seg_node[pid] = (i, j)
        return pid

    def _ped_segment(self, block, face: int, ccw: bool, q: float) -> int:
        """Walk on block ``block``'s sidewalk ring (``q`` metres from the street centre) from the middle of
        face ``face`` round the next corner to the middle of the next face."""
        key = ("ped", block, face, ccw, q)
        pid = self.paths.lookup(key)
        if pid is not None:
            return pid
        i, j = block
        x0, x1, y0, y1 = self.world.X[i] + q, self.world.X[i + 1] - q, self.world.Y[j] + q, self.world.Y[j + 1] - q
        corners = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])  # counter-clockwise; face k = corner k -> k+1
        if ccw:
            a, b, c = corners[face], corners[(face + 1) % 4], corners[(face + 2) % 4]
        else:
            a, b, c = corners[(face + 1) % 4], corners[face], corners[(face - 1) % 4]
        pts = [0.5 * (a + b), b, 0.5 * (b + c)]
        pid = self.paths.add(fillet(pts, 1.0), key=key)
        self._next_node[pid] = ("ped", block, (face + 1) % 4 if ccw else (face - 1) % 4, ccw, q)
        return pid

    # ---------------------------------------------------------------- traffic
    def _ego_xy(self):
        k = int(np.flatnonzero(self.agents.id == self.ego_id)[0])
        x, y, yaw, _ = self.agents.poses()
        return k, x[k], y[k], yaw[k]

    def _spawn_vehicle(self, rng, near_m: float, far_m: float, ex: float, ey: float) -> bool:
        """Try to add a car or bus 1.5 m into a lane between ``near_m`` and ``far_m`` of the ego.

        Half the tries aim at the ego's way: vehicles coming to its next junction from the other
        three directions (oncoming and crossing traffic) or coming towards it along the street
        after; the rest go anywhere on the grid.
        """
        w = self.world
        if rng.random() < 0.5:
            k = int(np.flatnonzero(self.agents.id == self.ego_id)[0])
            junction, (h_in, h_out) = self._seg_node[int(self.agents.path[k])], self._box[int(self.agents.path[k])][3]
            after, _ = self._next_node[int(self.agents.path[k])]
            options = [(junction, h) for h in HEADINGS if h != h_in]
            options.append((after, (-h_out[0], -h_out[1])))
            (i, j), heading = options[int(rng.integers(0, len(options)))]
            near_m = min(near_m, 30.0)
        else:
            (i, j), heading = (int(rng.integers(0, w.nx)), int(rng.integers(0, w.ny))), HEADINGS[int(rng.integers(0, 4))]
        if not (w.valid(i, j) and w.valid(i - heading[0], j - heading[1])):
            return False
        pid = self._segment((i, j), heading, self._choose_turn((i, j), heading, rng))
        s_enter = self._box[pid][1]
        s = float(rng.uniform(0.0, max(s_enter - 12.0, 0.0)))
        x, y, yaw = self.paths.point(pid, s)
        d = np.hypot(x - ex, y - ey)
        if not near_m <= d <= far_m:
            return False
        if not self.agents.clear_lane(x, y, yaw, 16.0, 16.0, 1.5):
            return False
        # Not into the ego's own lane ahead of it: a slow leader there would set the ego's pace all run.
        _, _, _, eyaw = self._ego_xy()
        along = np.cos(eyaw) * (x - ex) + np.sin(eyaw) * (y - ey)
        across = -np.sin(eyaw) * (x - ex) + np.cos(eyaw) * (y - ey)
        if np.cos(yaw - eyaw) > 0.7 and along > 0 and abs(across) < 3.0:
            return False
        spec = CLASS_SPECS["bus" if rng.random() < 0.08 else "car"]
        self.agents.spawn(spec, pid, s, rng, speed=float(rng.uniform(4.0, 8.0)))
        self.agents.v0[-1] = rng.uniform(9.5, 13.0) if spec.name == "car" else rng.uniform(8.0, 10.5)
        return True

    def _spawn_pedestrian(self, rng, near_m: float, far_m: float, ex: float, ey: float) -> bool:
        w = self.world
        # a block near the ego
        bi = int(np.clip(np.searchsorted(w.X, ex) - 1 + rng.integers(-1, 2), 0, w.nx - 2))
        bj = int(np.clip(np.searchsorted(w.Y, ey) - 1 + rng.integers(-1, 2), 0, w.ny - 2))
        pid = self._ped_segment((bi, bj), int(rng.integers(0, 4)), bool(rng.random() < 0.5), float(rng.choice(PED_LINES_M)))
        s = float(rng.uniform(0.0, self.paths.length[pid]))
        x, y, _ = self.paths.point(pid, s)
        if not near_m <= np.hypot(x - ex, y - ey) <= far_m or not self.agents.clear_ahead(x, y, 0.8):
            return False
        self.agents.spawn(CLASS_SPECS["pedestrian"], pid, s, rng)
        return True

    def _populate(self, initial: bool = False) -> None:
        cfg, rng, a = self.config, self.rng_traffic, self.agents
        k, ex, ey, _ = self._ego_xy()
        x, y, _, _ = a.poses()
        dist = np.hypot(x - ex, y - ey)
        is_ped = a.circle
        is_ego = a.id == self.ego_id
        far = (~is_ego) & (((~is_ped) & (dist > 140.0)) | (is_ped & (dist > 80.0)))
        if far.any():
            a.keep(~far)
            x, y, _, _ = a.poses()
            dist = np.hypot(x - ex, y - ey)
            is_ped, is_ego = a.circle, a.id == self.ego_id
        n_veh = int(np.count_nonzero((~is_ped) & (~is_ego) & (dist < 120.0)))
        n_ped = int(np.count_nonzero(is_ped & (dist < 60.0)))
        near_v, near_p = (12.0, 5.0) if initial else (45.0, 20.0)
        tries = 60 if initial else 3
        for _ in range(tries):
            if n_veh >= cfg.vehicles:
                break
            n_veh += self._spawn_vehicle(rng, near_v, 110.0, ex, ey)
        for _ in range(tries * 2):
            if n_ped >= cfg.pedestrians:
                break
            n_ped += self._spawn_pedestrian(rng, near_p, 60.0, ex, ey)

    def _junction_closed(self) -> np.ndarray:
        """(n, MAX_STOPS) closed flags: a vehicle may not enter a junction while a vehicle on a crossing
        movement is inside it or will reach it first; the ego, when close, counts as first.  Movements
        from the same approach, and opposite straight or right-turn movements, do not cross."""
        a = self.agents
        n = len(a)
        closed = np.zeros((n, self.paths.stop_s.shape[1]), bool)
        if n == 0:
            return closed
        inside, approaching = {}, {}
        for k in range(n):
            if a.circle[k]:
                continue
            node, s_in, s_out, movement = self._box[int(a.path[k])]
            front, back = a.s[k] + 0.5 * a.length[k], a.s[k] - 0.5 * a.length[k]
            if front >= s_in and back <= s_out:
                inside.setdefault(node, []).append(movement)
            elif front < s_in and s_in - front < 30.0:
                # First come, first served: the time a vehicle came within reach of the junction
                # (ETA breaks ties), so one waiting at the line is not starved by a stream of arrivals.
                eta = (s_in - front) / max(a.v[k], 1.0)
                key = (int(a.id[k]), node)
                arrived = self._arrival.setdefault(key, self._time + eta)
                if a.id[k] == self.ego_id and eta < 4.0:
                    arrived = -np.inf  # the ego is on the priority road: traffic about to cross gives way to it
                approaching.setdefault(node, []).append((arrived, eta, int(a.id[k]), k, movement))
        for node, queue in approaching.items():
            queue.sort()
            granted = list(inside.get(node, []))
            for _, _, _, k, movement in queue:
                if all(_compatible(movement, m) for m in granted):
                    granted.append(movement)
                else:
                    closed[k, 0] = True
        return closed

    def _step(self, dt: float, hold_ego: bool = False) -> None:
        """Advance the scene by ``dt`` seconds; ``hold_ego`` keeps the ego parked at its start (warm-up)."""
        cfg, a = self.config, self.agents
        # The ego's desired speed: an Ornstein-Uhlenbeck wander (20 s correlation) around the mean.
        tau = 20.0
        self._speed_dev += -self._speed_dev * dt / tau + cfg.speed_sd_mps * np.sqrt(2 * dt / tau) * self.rng_ego.standard_normal()
        k = int(np.flatnonzero(a.id == self.ego_id)[0])
        target = float(np.clip(cfg.mean_speed_mps + self._speed_dev, 0.5 * cfg.mean_speed_mps, 1.3 * cfg.mean_speed_mps))
        a.desired_scale[k] = target / a.v0[k]
        s_ego = a.s[k]
        a.step(dt, self._junction_closed())
        if hold_ego:
            k = int(np.flatnonzero(a.id == self.ego_id)[0])
            a.s[k], a.v[k] = s_ego, 0.0
            a._pose_cache = None
        # Agents at the end of their segment carry on along the next one.
        done = np.flatnonzero(a.s >= self.paths.length[a.path])
        for k in done:
            pid = int(a.path[k])
            extra = a.s[k] - self.paths.length[pid]
            nxt = self._next_node[pid]
            if nxt[0] == "ped":
                new = self._ped_segment(*nxt[1:])
            else:
                node, heading = nxt
                ego = a.id[k] == self.ego_id
                rng = self.rng_ego if ego else self.rng_traffic
                new = self._segment(node, heading, self._choose_turn(node, heading, rng, 0.6 if ego else 0.4))
            a.path[k] = new
            a.s[k] = extra
        if done.size:
            a._pose_cache = None
        self._populate()
        self._time += dt
        if len(self._arrival) > 4 * len(a) + 100:  # forget vehicles that left or passed
            alive = set(a.id.tolist())
            self._arrival = {k: v for k, v in self._arrival.items() if k[0] in alive and v > self._time - 120.0}

    # ---------------------------------------------------------------- frames
    def sensor_info(self) -> dict:
        cfg = self.config
        return {
            "type": "multi-ring lidar (Velodyne HDL-32E-like) on an ego vehicle, simulated",
            "rings": cfg.rings, "azimuths": cfg.azimuths,
            "elevation_deg": [cfg.elevation_min_deg, cfg.elevation_max_deg], "sensor_height_m": cfg.sensor_height_m,
            "max_range_m": cfg.max_range_m, "rate_hz": cfg.frame_rate_hz, "band_m": list(cfg.band_m),
            "range_noise_m": cfg.noise.range_noise_m, "dropout": cfg.noise.dropout,
            "cloud_frame": "sensor: x forward, y left, z up, origin at the sensor; columns x y z intensity",
        }

    def other_agents(self) -> tuple[Shapes, np.ndarray]:
        """Every agent but the ego, now: footprint prisms (world frame) and objects (OBJECT_DTYPE, with
        their velocities), in the same order."""
        others = self.agents.id != self.ego_id
        return self.agents.shapes().select(others), self.agents.objects(others)

    def lidar_scan(self, agent_shapes: Shapes, pose, roll: float, pitch: float, rng: np.random.Generator):
        """The sweep from the ego ``pose`` (x, y, yaw; body tilted by ``roll`` / ``pitch`` rad) of the static
        world and ``agent_shapes`` (world frame), with sensor noise from ``rng``: (grid, ranges, cloud)."""
        cfg = self.config
        static_near = self.world.all_static.near(pose[0], pose[1], cfg.max_range_m)
        local = Shapes.concat([static_near, agent_shapes]).in_frame(pose)
        sweep = self.lidar.cast(local, roll_rad=roll, pitch_rad=pitch)
        cloud, level = self.lidar.points(sweep, cfg.noise.range_noise_m, cfg.noise.dropout, rng)
        if len(cloud):
            # The height band is cut from the levelled cloud, as an IMU-levelled pipeline would.
            _, ranges = cloud_to_scan(level, cfg.sensor_height_m, band_m=cfg.band_m, n_bins=cfg.azimuths,
                                      max_range_m=cfg.max_range_m)
        else:
            ranges = np.full(cfg.azimuths, np.inf)
        return self.tracer.trace(ranges, cfg.max_range_m), ranges, cloud

    def frames(self) -> Iterator[SimFrame]:
        """The run's frames, one by one (a simulator runs once: make a new one to run again)."""
        cfg = self.config
        dt = 1.0 / cfg.frame_rate_hz
        for _ in range(int(round(cfg.warmup_s / dt))):  # traffic gets going while the ego waits
            self._step(dt, hold_ego=True)
        static = self.world.all_static
        for f in range(cfg.frames):
            k, ex, ey, eyaw = self._ego_xy()
            pose = np.array([ex, ey, se2.wrap_angle(eyaw)])
            a = self.agents
            others = np.ones(len(a), bool)
            others[k] = False
            static_near = static.near(ex, ey, cfg.max_range_m)
            agent_shapes = a.shapes().select(others)
            roll, pitch = self._body_tilt(dt)
            grid, ranges, cloud = self.lidar_scan(agent_shapes, pose, roll, pitch, self.rng_noise)
            g = self.geometry
            reach = float(np.hypot(g.x_max_m - g.x_min_m, g.y_max_m - g.y_min_m))
            band = dict(min_height_m=cfg.band_m[0], max_base_m=cfg.band_m[1])
            static_local = static_near.in_frame(pose).near(0.0, 0.0, reach)
            agents_local = agent_shapes.in_frame(pose)
            static_map = rasterise(static_local, g, **band)
            truth = rasterise(agents_local.near(0.0, 0.0, reach), g, out=static_map.copy(), **band)
            x, y, _, _ = a.poses()
            sel = others & near_grid(x, y, pose, g, 5.0)
            # Visible-surface truth: a planar cast in the height band the grid is cut from.
            in_band = lambda s: s.select((s.height >= cfg.band_m[0]) & (s.base <= cfg.band_m[1]))  # noqa: E731
            keep = (agents_local.height >= cfg.band_m[0]) & (agents_local.base <= cfg.band_m[1])
            surface = visible_surface(g, self.surface_scanner, agents_local.select(keep), sel[others][keep],
                                      in_band(static_local))
            p = self.world.parked
            psel = near_grid(p.x, p.y, pose, g, 5.0)
            objects = np.concatenate([
                a.objects(sel),
                static_objects(self.parked_ids[psel], p.x[psel], p.y[psel], se2.wrap_angle(p.yaw[psel]),
                               2 * p.half_length[psel], 2 * p.half_width[psel]),
            ])
            yield SimFrame(f, f * dt, pose, grid, truth, objects, ranges, cloud, tilt=np.array([roll, pitch]),
                           surface=surface, static=static_map)
            self._step(dt)

    def _body_tilt(self, dt: float) -> tuple[float, float]:
        """The sensor's roll and pitch (radians) with the car body: squat and dive with the ego's
        acceleration (0.3 deg per m/s^2), lean out of curves (0.4 deg per m/s^2 of lateral acceleration)
        and a wobble from the road (sigma ``body_tilt_sd_deg``, 0.5 s correlation).  Zero sigma: level."""
        sd = np.radians(self.config.body_tilt_sd_deg)
        k, _, _, yaw = self._ego_xy()
        v = float(self.agents.v[k])
        if sd == 0:
            return 0.0, 0.0
        if self._last_ego is None:
            self._last_ego = (v, yaw)
        v0, yaw0 = self._last_ego
        self._last_ego = (v, yaw)
        accel, lateral = (v - v0) / dt, v * float(se2.wrap_angle(yaw - yaw0)) / dt
        tau = 0.5
        self._wobble += -self._wobble * dt / tau + sd * np.sqrt(2 * dt / tau) * self.rng_body.standard_normal(2)
        roll = np.radians(0.4) * lateral + self._wobble[0]
        pitch = -np.radians(0.3) * accel + self._wobble[1]
        return float(roll), float(pitch)
