"""The ``intersection`` scenario: a static 2D laser at the corner of a busy signalised crossing.

World frame: the crossing's centre is the origin, one street runs along x (east-west), the other
along y (north-south).  Each street has one car lane per direction (3.25 m) with a cycle lane
(1.5 m) on its right, so the kerb lies 4.75 m from the centre line; 3.5 m sidewalks lead to the
building line at 8.25 m, where facades with setbacks and pillars stand.  Crosswalks (3 m wide)
cross every arm just outside the junction; stop lines sit 8.5 m from the centre.

Traffic keeps to the right.  A fixed signal cycle with split phasing gives each approach in turn
its own green (straight, left and right from a single lane never conflict with one another), then
an all-way pedestrian phase in which people cross every arm (and, now and then, diagonally).  Cars, buses and cyclists arrive at
the far ends of the arms (Poisson arrivals), go straight or turn, queue at red lights, and leave at
the far end of their exit arm; pedestrians walk the sidewalks, wait at the kerb and cross.

The sensor (a Hokuyo UTM-30LX-like scanner: 270 deg, 0.25 deg steps, 30 m, 8 Hz) sits on a pole
at the south-west kerb corner looking across the junction, so queues on two approaches, two
crosswalks, the waiting crowds of its own corner and the junction's middle all fall in its
20 x 20 m grid, and hide each other.
"""

from __future__ import annotations

from typing import Iterator

import numpy as np

from ..geometry import GridGeometry
from ..raytrace import raytracer_for
from .agents import CLASS_SPECS, AgentPool, PathTable, fillet
from .config import IntersectionConfig
from .scene import SimFrame, near_grid
from .sensor import BeamCircle, PlanarScanner, apply_scan_noise
from .surface import object_slots, surface_from_hits
from .world import Shapes, rasterise

LANE_OFFSET_M = 1.625  # car lane centre from the street's centre line
BIKE_OFFSET_M = 4.0
KERB_M = 4.75
BUILDING_LINE_M = 8.25
STOP_LINE_M = 8.5
ARM_M = 70.0  # vehicles appear and vanish this far from the centre
PED_ARM_M = 35.0
SIDEWALK_LINES_M = tuple(np.round(np.linspace(5.7, 7.5, 8), 3))  # where people walk, from the centre line
CROSSING_LINES_M = tuple(np.round(np.linspace(5.6, 7.6, 6), 3))
SENSOR_POSE = np.array([-5.1, -5.1, np.pi / 4])

FROM_SOUTH, FROM_NORTH, FROM_WEST, FROM_EAST, WALK = range(5)  # signal groups
GROUP_OF_HEADING = {"N": FROM_SOUTH, "S": FROM_NORTH, "E": FROM_WEST, "W": FROM_EAST}
HEADINGS = {"N": np.array([0.0, 1.0]), "S": np.array([0.0, -1.0]), "E": np.array([1.0, 0.0]), "W": np.array([-1.0, 0.0])}


def _right(d):
    return np.array([d[1], -d[0]])


def _left(d):
    return np.array([-d[1], d[0]])


class SignalPlan:
    """A fixed-time signal cycle: a list of (duration s, open groups); amber and all-red close everything."""

    def __init__(self, cfg: IntersectionConfig):
        amber, clear = 3.0, 1.0
        walk_start = max(cfg.walk_s - 4.0, 1.0)  # people do not start crossing in the last 4 s
        self.phases = []
        for group in (FROM_SOUTH, FROM_WEST, FROM_NORTH, FROM_EAST):
            self.phases += [(cfg.green_s, {group}), (amber + clear, set())]
        self.phases += [(walk_start, {WALK}), (cfg.walk_s - walk_start + 2.0, set())]
        self.ends = np.cumsum([d for d, _ in self.phases])
        self.cycle = float(self.ends[-1])

    def open_groups(self, t: float) -> np.ndarray:
        """Bool per group (index -1 = no signal, always open) at time ``t`` seconds."""
        k = int(np.searchsorted(self.ends, t % self.cycle, side="right"))
        state = np.zeros(WALK + 2, bool)
        for g in self.phases[min(k, len(self.phases) - 1)][1]:
            state[g] = True
        state[-1] = True
        return state


def _buildings(rng: np.random.Generator) -> Shapes:
    """Facades along both faces of the four corner blocks: boxes with setbacks, pillars in front."""
    parts = []
    for sx in (-1, 1):
        for sy in (-1, 1):
            for along_x in (True, False):
                t = BUILDING_LINE_M
                while t < ARM_M + 10:
                    w = rng.uniform(6.0, 16.0)
                    back = rng.uniform(0.0, 0.7)
                    depth = rng.uniform(10.0, 18.0)
                    h = rng.uniform(6.0, 20.0)
                    a, d = t + w / 2, BUILDING_LINE_M + back + depth / 2
                    cx, cy = (sx * a, sy * d) if along_x else (sx * d, sy * a)
                    L, W = (w, depth) if along_x else (depth, w)
                    parts.append(Shapes.boxes([cx], [cy], [0.0], L, W, h, rng.uniform(0.2, 0.8)))
                    if rng.random() < 0.5:  # pillars standing 0.3 m proud of the facade
                        n = int(w // 3.0)
                        if n >= 2:
                            p = t + np.linspace(0.5, w - 0.5, n)
                            q = BUILDING_LINE_M + back - 0.1
                            px, py = (sx * p, np.full(n, sy * q)) if along_x else (np.full(n, sx * q), sy * p)
                            parts.append(Shapes.boxes(px, py, 0.0, 0.4, 0.4, 4.0, 0.6))
                    t += w + (rng.uniform(1.5, 4.0) if rng.random() < 0.15 else 0.0)  # an alley now and then
    return Shapes.concat(parts)


def _poles(rng: np.random.Generator) -> Shapes:
    """Signal poles at the three other kerb corners and street lamps along the kerbs."""
    xs, ys, rs, hs = [], [], [], []
    for sx, sy in ((1, 1), (-1, 1), (1, -1)):
        xs.append(sx * 5.1), ys.append(sy * 5.1), rs.append(0.12), hs.append(4.5)
    for sx in (-1, 1):
        for sy in (-1, 1):
            for t in np.arange(16.0, ARM_M, 22.0) + rng.uniform(-2, 2):
                xs += [sx * t, sx * 5.05]
                ys += [sy * 5.05, sy * t]
                rs += [0.1, 0.1]
                hs += [6.0, 6.0]
    return Shapes.circles(np.array(xs), np.array(ys), np.array(rs), np.array(hs), 0.7)


class IntersectionSimulator:
    """Generates the frames of one ``intersection`` run (see the module docstring)."""

    def __init__(self, config: IntersectionConfig | None = None):
        self.config = cfg = config or IntersectionConfig()
        seeds = np.random.SeedSequence(cfg.seed).spawn(3)
        self.rng_world, self.rng_traffic, self.rng_noise = (np.random.default_rng(s) for s in seeds)
        self.geometry = GridGeometry.static_default()
        self.frame_rate_hz = cfg.frame_rate_hz
        self.pose = np.asarray(self._sensor_pose(), dtype=float)
        fov = np.radians(cfg.fov_deg)
        step = np.radians(cfg.step_deg)
        self.beams = BeamCircle(-fov / 2 if cfg.fov_deg < 360 else -np.pi, step, cfg.beams)
        self.scanner = PlanarScanner(self.beams, cfg.max_range_m)
        self.scan_angles = self.beams.angles
        self.signals = SignalPlan(cfg)
        self.static_world = self._static_world()
        # The sensor does not move: its view of the static world is computed once.
        self.static_local = self.static_world.in_frame(self.pose).near(0.0, 0.0, cfg.max_range_m)
        self.static_truth = rasterise(self.static_local, self.geometry)
        self.static_ranges = self.scanner.cast(self.static_local)
        self.paths = PathTable()
        self.agents = AgentPool(self.paths)
        self._vehicle_sources = []  # (heading key, lane kind)
        for h in HEADINGS:
            self._vehicle_sources += [(h, "car"), (h, "bike")]
        self._pending = np.zeros(len(self._vehicle_sources), np.int64)
        self._ped_pending = 0
        self.tracer = raytracer_for(self.scan_angles, self.geometry)

    # ---------------------------------------------------------------- scene (hooks for other layouts)
    def _sensor_pose(self) -> np.ndarray:
        """The sensor's fixed world pose (x m, y m, yaw rad); :mod:`.world_simulator` overrides it."""
        return SENSOR_POSE.copy()

    def _static_world(self) -> Shapes:
        """Everything that never moves, world frame; :mod:`.world_simulator` overrides it with a generated layout."""
        return Shapes.concat([_buildings(self.rng_world), _poles(self.rng_world)])

    # ---------------------------------------------------------------- paths
    def _vehicle_path(self, heading: str, turn: str, lane: str) -> int:
        key = ("veh", heading, turn, lane)
        pid = self.paths.lookup(key)
        if pid is not None:
            return pid
        d = HEADINGS[heading]
        o = LANE_OFFSET_M if lane == "car" else BIKE_OFFSET_M
        d_out = {"straight": d, "left": _left(d), "right": _right(d)}[turn]
        start = -d * ARM_M + _right(d) * o
        end = d_out * ARM_M + _right(d_out) * o
        if turn == "straight":
            pts = [start, end]
        else:
            pts = [start, o * (_right(d) + _right(d_out)), end]
        # A right turn's arc cuts the lane corner by radius * (sqrt(2) - 1): keep it off the kerb.
        radius = {"straight": 0.0, "right": 6.0 if lane == "car" else 1.5, "left": 9.5}[turn]
        group = GROUP_OF_HEADING[heading]
        stop = -d * (STOP_LINE_M - (0.3 if lane == "bike" else 0.0)) + _right(d) * o
        return self.paths.add(fillet(pts, radius), stops=[(stop, group)], key=key)

    def _pedestrian_path(self, rng: np.random.Generator) -> int:
        """A walk: in along a sidewalk to a corner, maybe across one or two arms, out along another."""
        sx, sy = rng.choice([-1, 1]), rng.choice([-1, 1])
        along_x = bool(rng.random() < 0.5)
        q = float(rng.choice(SIDEWALK_LINES_M))
        c = float(rng.choice(CROSSING_LINES_M))
        choice = rng.choice(["turn", "cross_ahead", "cross_side", "cross_ahead_turn", "diagonal"],
                            p=[0.2, 0.3, 0.3, 0.12, 0.08])
        key = ("ped", sx, sy, along_x, q, c, str(choice))
        pid = self.paths.lookup(key)
        if pid is not None:
            return pid
        # Work in a frame where the walk comes in along +x side sidewalk of quadrant (+, +), then mirror.
        kerb = KERB_M + 0.3
        pts = [(PED_ARM_M, q), (q, q)]
        stops = []
        if choice == "turn":
            pts += [(q, PED_ARM_M)]
        elif choice in ("cross_ahead", "cross_ahead_turn"):
            pts[-1] = (c, c) if q != c else (q, q)
            pts += [(kerb, c), (-kerb, c)]
            stops.append(((kerb, c), WALK))
            pts += [(-q, q), (-PED_ARM_M, q)] if choice == "cross_ahead" else [(-c, c), (-q, PED_ARM_M)]
        elif choice == "cross_side":
            pts[-1] = (c, q)
            pts += [(c, kerb), (c, -kerb), (c, -q), (PED_ARM_M, -q)]
            stops.append(((c, kerb), WALK))
        else:  # diagonal scramble
            pts[-1] = (c, c)
            pts += [(kerb, kerb), (-kerb, -kerb), (-q, -q), (-PED_ARM_M, -q)]
            stops.append(((kerb, kerb), WALK))
        p = np.asarray(pts, dtype=float)
        st = [np.asarray(s, dtype=float) for s, _ in stops]
        if not along_x:  # come in along the y arm instead: swap the axes
            p, st = p[:, ::-1], [s[::-1] for s in st]
        mirror = np.array([sx, sy], dtype=float)
        p, st = p * mirror, [s * mirror for s in st]
        return self.paths.add(fillet(p, 0.8), stops=[(s, g) for s, (_, g) in zip(st, stops)], key=key)

    # ---------------------------------------------------------------- dynamics
    def _spawn(self, dt: float) -> None:
        cfg, rng = self.config, self.rng_traffic
        rates = [cfg.car_rate_hz if lane == "car" else cfg.cyclist_rate_hz for _, lane in self._vehicle_sources]
        self._pending += rng.poisson(np.asarray(rates) * dt)
        np.minimum(self._pending, 3, out=self._pending)  # a blocked entry does not pile up forever
        for k, (heading, lane) in enumerate(self._vehicle_sources):
            if self._pending[k] == 0:
                continue
            start = -HEADINGS[heading] * ARM_M + _right(HEADINGS[heading]) * (LANE_OFFSET_M if lane == "car" else BIKE_OFFSET_M)
            yaw = float(np.arctan2(HEADINGS[heading][1], HEADINGS[heading][0]))
            if not self.agents.clear_lane(start[0], start[1], yaw, 14.0 if lane == "car" else 4.0, 7.0, 1.2):
                continue
            if lane == "car":
                spec = CLASS_SPECS["bus" if rng.random() < cfg.bus_share else "car"]
                turn = rng.choice(["straight", "left", "right"], p=[0.6, 0.2, 0.2])
                if spec.name == "bus" and turn == "left":
                    turn = "straight"
            else:
                spec = CLASS_SPECS["cyclist"]
                turn = rng.choice(["straight", "left", "right"], p=[0.7, 0.1, 0.2])
            self.agents.spawn(spec, self._vehicle_path(heading, str(turn), lane), 0.0, rng)
            self._pending[k] -= 1
        self._ped_pending = min(self._ped_pending + int(rng.poisson(cfg.pedestrian_rate_hz * dt)), 6)
        while self._ped_pending > 0:
            pid = self._pedestrian_path(rng)
            x, y, _ = self.paths.point(pid, 0.0)
            self._ped_pending -= 1
            if self.agents.clear_ahead(x, y, 0.8):
                self.agents.spawn(CLASS_SPECS["pedestrian"], pid, 0.0, rng, stop_offset_m=float(rng.uniform(0.0, 2.5)))

    def _step(self, t: float, dt: float) -> None:
        a = self.agents
        if len(a):
            open_now = self.signals.open_groups(t)
            closed = ~open_now[self.paths.stop_group[a.path]]
            a.step(dt, closed)
            a.keep(a.s < self.paths.length[a.path])
        self._spawn(dt)

    # ---------------------------------------------------------------- frames
    def sensor_info(self) -> dict:
        cfg = self.config
        return {
            "type": "planar laser scanner (Hokuyo UTM-30LX-like), simulated",
            "fov_deg": cfg.fov_deg, "step_deg": cfg.step_deg, "beams": cfg.beams, "max_range_m": cfg.max_range_m,
            "rate_hz": cfg.frame_rate_hz, "range_noise_m": cfg.noise.range_noise_m, "dropout": cfg.noise.dropout,
            "pose_in_world": self.pose.tolist(),
        }

    def frames(self) -> Iterator[SimFrame]:
        """The run's frames, one by one (a simulator runs once: make a new one to run again)."""
        cfg = self.config
        dt = 1.0 / cfg.frame_rate_hz
        warmup = int(round(cfg.warmup_s / dt))
        for i in range(warmup):  # the scene fills up before the first frame
            self._step((i - warmup) * dt, dt)
        noise = cfg.noise
        for k in range(cfg.frames):
            t = k * dt
            agents_world = self.agents.shapes()
            agents_local = agents_world.in_frame(self.pose)
            hits = self.scanner.cast_each(agents_local)  # each agent alone: the visible-surface truth
            true_ranges = self.static_ranges.copy()
            np.minimum.at(true_ranges, hits[1], hits[2])
            ranges = apply_scan_noise(true_ranges, noise.range_noise_m, noise.dropout, self.rng_noise)
            grid = self.tracer.trace(ranges, cfg.max_range_m)
            truth = rasterise(agents_local, self.geometry, out=self.static_truth.copy())
            x, y, _, _ = self.agents.poses()
            listed = near_grid(x, y, self.pose, self.geometry, 5.0)
            objects = self.agents.objects(listed)
            surface = surface_from_hits(self.geometry, self.scanner, hits, object_slots(listed), self.static_ranges)
            yield SimFrame(k, t, self.pose.copy(), grid, truth, objects, ranges, surface=surface, static=self.static_truth)
            self._step(t, dt)
