"""Road users: cars, buses, cyclists and pedestrians moving along paths with car-following.

Every agent moves along a *path* (a polyline resampled every :data:`PATH_STEP_M` metres, with a
heading and an allowed speed per sample), parameterised by its arc length ``s``.  Its speed follows
the Intelligent Driver Model (Treiber et al. 2000): accelerate towards a desired speed, brake for
the nearest obstacle ahead, which is either another agent in the corridor ahead or a closed
*stop point* on its path (a red light, an occupied junction, a kerb before a crossing).  Speeds on
curves are capped by a lateral-acceleration limit, looked ahead so that agents slow before a turn.

Everything is vectorised over agents; a scene holds at most a few hundred.

Units: metres, seconds, radians; positions in the world frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import se2
from ..sequence import OBJECT_CLASSES, OBJECT_DTYPE
from .world import Shapes

PATH_STEP_M = 0.1
MAX_STOPS = 4  # stop points per path


@dataclass(frozen=True)
class ClassSpec:
    """Size, height and driving style of one class of road user (ranges are drawn uniformly per agent).

    length_m / width_m: footprint (a pedestrian is a circle of diameter ``length_m``);
    desired_speed: m/s; accel / decel: comfortable IDM acceleration and braking, m/s^2;
    min_gap_m: standstill gap; headway_s: time gap to the leader.
    """

    name: str
    length_m: tuple[float, float]
    width_m: tuple[float, float]
    height_m: tuple[float, float]
    desired_speed: tuple[float, float]
    accel: float
    decel: float
    min_gap_m: float
    headway_s: float
    reflectivity: tuple[float, float]
    circle: bool = False

    @property
    def cls_index(self) -> int:
        return OBJECT_CLASSES.index(self.name)


CLASS_SPECS = {
    "car": ClassSpec("car", (4.0, 4.9), (1.7, 1.95), (1.4, 1.65), (10.0, 13.0), 2.0, 3.0, 2.0, 1.2, (0.4, 0.9)),
    "bus": ClassSpec("bus", (10.5, 12.5), (2.5, 2.55), (2.9, 3.2), (8.5, 11.0), 1.2, 2.5, 3.0, 1.5, (0.5, 0.8)),
    "cyclist": ClassSpec("cyclist", (1.65, 1.9), (0.55, 0.7), (1.6, 1.85), (4.0, 6.5), 1.0, 2.0, 1.0, 1.0, (0.3, 0.6)),
    "pedestrian": ClassSpec("pedestrian", (0.45, 0.6), (0.45, 0.6), (1.55, 1.9), (1.1, 1.7), 0.8, 1.5, 0.4, 0.5,
                            (0.2, 0.5), circle=True),
}


def fillet(points, radius: float, arc_step_m: float = 0.25) -> np.ndarray:
    """A polyline whose interior corners are replaced by circular arcs of ``radius`` metres.

    The radius shrinks where two corners are too close for it, so the result stays tangent-continuous.
    """
    p = np.asarray(points, dtype=float)
    if len(p) < 3 or radius <= 0:
        return p
    out = [p[0]]
    for k in range(1, len(p) - 1):
        a, b, c = out[-1], p[k], p[k + 1]
        u, w = b - a, c - b
        lu, lw = np.hypot(*u), np.hypot(*w)
        if lu < 1e-9 or lw < 1e-9:
            continue
        u, w = u / lu, w / lw
        turn = np.arctan2(u[0] * w[1] - u[1] * w[0], u @ w)
        if abs(turn) < 1e-6:
            out.append(b)
            continue
        tlen = min(radius * np.tan(abs(turn) / 2), 0.5 * lu if k > 1 else lu, 0.5 * lw if k < len(p) - 2 else lw)
        r = tlen / np.tan(abs(turn) / 2)
        start = b - u * tlen
        normal = np.array([-u[1], u[0]]) * np.sign(turn)
        centre = start + normal * r
        n = max(2, int(np.ceil(abs(turn) * r / arc_step_m)) + 1)
        phi0 = np.arctan2(*(start - centre)[::-1])
        phis = phi0 + np.linspace(0, turn, n)
        out.extend(centre + r * np.stack([np.cos(phis), np.sin(phis)], axis=1))
    out.append(p[-1])
    return np.asarray(out)


class PathTable:
    """All paths of a scene, resampled every :data:`PATH_STEP_M` metres into shared flat arrays.

    Each path also carries up to :data:`MAX_STOPS` stop points: arc lengths where an agent may have
    to wait, each with an integer *group* the scenario opens and closes (a signal phase, a junction).
    """

    def __init__(self):
        self.start = np.zeros(0, np.int64)
        self.count = np.zeros(0, np.int64)
        self.length = np.zeros(0)
        self.stop_s = np.zeros((0, MAX_STOPS))
        self.stop_group = np.zeros((0, MAX_STOPS), np.int64)
        self._buffer = np.zeros((4096, 4))  # grows geometrically: paths are added while a scene runs
        self._used = 0
        self._keys: dict = {}

    def __len__(self) -> int:
        return self.start.size

    def lookup(self, key):
        return self._keys.get(key)

    def add(self, polyline, *, lateral_accel: float = 2.0, decel: float = 1.5, speed_cap: float = 30.0,
            stops=(), key=None) -> int:
        """Add a path through the points of ``polyline`` (M, 2); returns its id.

        stops: (point (x, y), group) pairs; each point is projected onto the path.
        lateral_accel: m/s^2 allowed on curves (speed <= sqrt(a / curvature)); decel: m/s^2 used to slow
        down ahead of a curve.
        """
        if key is not None and key in self._keys:
            return self._keys[key]
        p = np.asarray(polyline, dtype=float)
        seg = np.hypot(*np.diff(p, axis=0).T)
        p = p[np.concatenate([[True], seg > 1e-9])]
        if len(p) < 2:
            raise ValueError("a path needs two distinct points")
        cum = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(p, axis=0).T))])
        n = int(np.floor(cum[-1] / PATH_STEP_M)) + 1
        s = np.arange(n) * PATH_STEP_M
        x, y = np.interp(s, cum, p[:, 0]), np.interp(s, cum, p[:, 1])
        gx, gy = np.gradient(x), np.gradient(y)
        yaw = np.unwrap(np.arctan2(gy, gx))
        curvature = np.abs(np.gradient(yaw)) / PATH_STEP_M
        v_lim = np.minimum(np.sqrt(lateral_accel / np.maximum(curvature, 1e-9)), speed_cap)
        # Look ahead: v(s)^2 <= v_lim(s')^2 + 2 decel (s' - s) for every s' >= s.
        q = v_lim**2 + 2 * decel * s
        v_allow = np.sqrt(np.maximum(np.minimum.accumulate(q[::-1])[::-1] - 2 * decel * s, 0.0))
        stop_s = np.full(MAX_STOPS, np.inf)
        stop_group = np.full(MAX_STOPS, -1, np.int64)
        if len(stops) > MAX_STOPS:
            raise ValueError(f"a path holds at most {MAX_STOPS} stop points")
        for k, (pt, group) in enumerate(stops):
            i = int(np.argmin(np.hypot(x - pt[0], y - pt[1])))
            stop_s[k], stop_group[k] = s[i], group
        pid = len(self)
        if self._used + n > len(self._buffer):
            grown = np.zeros((max(2 * len(self._buffer), self._used + n), 4))
            grown[: self._used] = self._buffer[: self._used]
            self._buffer = grown
        self._buffer[self._used: self._used + n] = np.stack([x, y, yaw, v_allow], axis=1)
        self.start = np.append(self.start, self._used)
        self._used += n
        self.count = np.append(self.count, n)
        self.length = np.append(self.length, s[-1])
        self.stop_s = np.vstack([self.stop_s, stop_s[None]])
        self.stop_group = np.vstack([self.stop_group, stop_group[None]])
        if key is not None:
            self._keys[key] = pid
        return pid

    @property
    def flat(self) -> np.ndarray:
        """(samples, 4) x, y, yaw, allowed speed of all paths; path p at ``start[p]:start[p] + count[p]``."""
        return self._buffer[: self._used]

    def sample(self, path: np.ndarray, s: np.ndarray):
        """(x, y, yaw, allowed speed) at arc lengths ``s`` on paths ``path``, linearly interpolated."""
        f = self.flat
        u = np.clip(s, 0.0, self.length[path]) / PATH_STEP_M
        i0 = np.minimum(np.floor(u).astype(np.int64), self.count[path] - 1)
        i1 = np.minimum(i0 + 1, self.count[path] - 1)
        frac = (u - i0)[:, None]
        a, b = f[self.start[path] + i0], f[self.start[path] + i1]
        out = a + (b - a) * frac
        return out[:, 0], out[:, 1], out[:, 2], np.minimum(a[:, 3], b[:, 3])

    def point(self, pid: int, s: float) -> np.ndarray:
        x, y, yaw, _ = self.sample(np.array([pid]), np.array([s]))
        return np.array([x[0], y[0], yaw[0]])


_FIELDS = ("id", "cls", "path", "s", "v", "length", "width", "height", "v0", "accel", "decel", "min_gap",
           "headway", "reflectivity", "circle", "stop_offset", "lateral", "lateral_v")
MAX_SIDESTEP_M = 0.8  # how far a pedestrian steps aside from its path
SIDESTEP_SPEED = 0.5  # m/s


class AgentPool:
    """The agents of a scene as parallel arrays, stepped together.

    Per agent: ``id`` (unique, never reused), class index ``cls``, ``path`` and arc length ``s``
    (metres, the footprint centre), speed ``v`` (m/s), footprint and height (metres), IDM parameters.
    """

    def __init__(self, paths: PathTable):
        self.paths = paths
        self.next_id = 0
        i, f = np.int64, np.float64
        dtypes = {"id": i, "cls": i, "path": i, "circle": bool}
        for name in _FIELDS:
            setattr(self, name, np.zeros(0, dtypes.get(name, f)))
        self.desired_scale = np.zeros(0)  # scenario-controlled factor on v0 (the ego's varying speed)
        self._pose_cache = None

    def __len__(self) -> int:
        return self.id.size

    def spawn(self, spec: ClassSpec, path: int, s: float, rng: np.random.Generator, *, speed: float | None = None,
              stop_offset_m: float = 0.0) -> int:
        """Add one agent of class ``spec`` on ``path`` at arc length ``s``; returns its id.

        stop_offset_m: this agent waits so far short of each stop point (people spread out at a kerb).
        """
        u = lambda r: float(rng.uniform(*r))  # noqa: E731
        length = u(spec.length_m)
        width = length if spec.circle else u(spec.width_m)
        v0 = u(spec.desired_speed)
        values = dict(
            id=self.next_id, cls=spec.cls_index, path=path, s=s, v=v0 if speed is None else speed, length=length,
            width=width, height=u(spec.height_m), v0=v0, accel=spec.accel, decel=spec.decel,
            min_gap=spec.min_gap_m, headway=spec.headway_s, reflectivity=u(spec.reflectivity), circle=spec.circle,
            stop_offset=stop_offset_m, lateral=0.0, lateral_v=0.0,
        )
        for name in _FIELDS:
            arr = getattr(self, name)
            setattr(self, name, np.append(arr, np.asarray(values[name], dtype=arr.dtype)))
        self.desired_scale = np.append(self.desired_scale, 1.0)
        self.next_id += 1
        self._pose_cache = None
        return self.id[-1]

    def keep(self, mask) -> None:
        for name in _FIELDS + ("desired_scale",):
            setattr(self, name, getattr(self, name)[mask])
        self._pose_cache = None

    def poses(self):
        """(x, y, yaw, allowed speed) of every agent (pedestrians include their sidestep)."""
        if self._pose_cache is None:
            x, y, yaw, v = self.paths.sample(self.path, self.s)
            if np.any(self.lateral):
                x = x - np.sin(yaw) * self.lateral
                y = y + np.cos(yaw) * self.lateral
            self._pose_cache = (x, y, yaw, v)
        return self._pose_cache

    def clear_ahead(self, x: float, y: float, radius: float) -> bool:
        """True when no agent's centre lies within ``radius`` metres of (x, y) (room to spawn)."""
        if len(self) == 0:
            return True
        px, py, _, _ = self.poses()
        return bool(np.all(np.hypot(px - x, py - y) > radius))

    def clear_lane(self, x: float, y: float, yaw: float, ahead_m: float, behind_m: float, half_width_m: float) -> bool:
        """True when no agent's centre lies in the strip from ``behind_m`` behind to ``ahead_m`` ahead of
        (x, y) along heading ``yaw``, within ``half_width_m`` of its axis (room to spawn in a lane)."""
        if len(self) == 0:
            return True
        px, py, _, _ = self.poses()
        c, s = np.cos(yaw), np.sin(yaw)
        along = c * (px - x) + s * (py - y)
        across = -s * (px - x) + c * (py - y)
        return not bool(np.any((along > -behind_m) & (along < ahead_m) & (np.abs(across) < half_width_m)))

    def leader_gaps(self):
        """Gap (metres, bumper to bumper) to, and speed along the heading of, the obstacle ahead of each agent.

        An agent j is an obstacle for i when its footprint overlaps the corridor ahead of i (i's width
        plus a margin) and it moves the same way (heading within 60 degrees), or it crosses i's way and
        is a pedestrian, or i is not also in j's corridor (or has the higher id: the lower id goes first).  Oncoming agents
        are ignored, and pedestrians mind only pedestrians walking their way.
        """
        n = len(self)
        gap = np.full(n, np.inf)
        vlead = np.zeros(n)
        if n < 2:
            return gap, vlead
        x, y, yaw, _ = self.poses()
        c, s = np.cos(yaw), np.sin(yaw)
        rx, ry = x[None, :] - x[:, None], y[None, :] - y[:, None]  # [i, j]: j relative to i
        along = c[:, None] * rx + s[:, None] * ry
        lateral = -s[:, None] * rx + c[:, None] * ry
        cos_rel = c[:, None] * c[None, :] + s[:, None] * s[None, :]
        sin_rel = np.abs(c[:, None] * s[None, :] - s[:, None] * c[None, :])
        # j's half extents along and across i's heading
        half_across = 0.5 * (np.abs(cos_rel) * self.width[None, :] + sin_rel * self.length[None, :])
        half_along = 0.5 * (np.abs(cos_rel) * self.length[None, :] + sin_rel * self.width[None, :])
        margin = np.where(self.circle, 0.1, 0.3)[:, None]
        in_corridor = (along > 0) & (along < 60.0) & (np.abs(lateral) < 0.5 * self.width[:, None] + half_across + margin)
        same_way = cos_rel > 0.5
        crossing = np.abs(cos_rel) <= 0.5
        mutual = in_corridor & in_corridor.T
        ids = self.id
        ped = self.circle
        # Everyone gives way to a pedestrian crossing in front (people do not yield to vehicles).
        yields = crossing & in_corridor & (ped[None, :] | ~mutual | (ids[:, None] > ids[None, :]))
        obstacle = in_corridor & (same_way | yields)
        obstacle &= ~ped[:, None] | (ped[None, :] & same_way)
        np.fill_diagonal(obstacle, False)
        g = np.where(obstacle, along - 0.5 * self.length[:, None] - half_along, np.inf)
        j = np.argmin(g, axis=1)
        rows = np.arange(n)
        gap = g[rows, j]
        vlead = self.v[j] * cos_rel[rows, j]
        return gap, vlead

    def step(self, dt: float, stop_closed: np.ndarray | None = None) -> None:
        """Advance every agent by ``dt`` seconds.

        stop_closed: (n, MAX_STOPS) bool, which of each agent's stop points are closed now; an agent
        brakes for a closed stop point ahead of its front only when it can still stop comfortably
        (so it runs a light that just turned amber rather than braking hard).
        """
        n = len(self)
        if n == 0:
            return
        _, _, _, v_allow = self.poses()
        gap, vlead = self.leader_gaps()
        lead_gap, lead_v = gap.copy(), vlead.copy()
        half = 0.5 * self.length
        if stop_closed is not None:
            stop_s = self.paths.stop_s[self.path]
            to_stop = stop_s - (self.s + half + self.stop_offset)[:, None]
            can_stop = to_stop >= self.v[:, None] ** 2 / (2 * 2.0 * self.decel[:, None]) - 0.5
            binding = stop_closed & (to_stop > -0.5) & can_stop
            stop_gap = np.where(binding, np.maximum(to_stop, 0.0), np.inf).min(axis=1)
            use_stop = stop_gap < gap
            vlead = np.where(use_stop, 0.0, vlead)
            gap = np.minimum(gap, stop_gap)
        v0 = np.maximum(np.minimum(self.v0 * self.desired_scale, v_allow), 0.3)
        v = self.v
        free = 1.0 - (v / v0) ** 4
        dv = v - vlead
        s_star = self.min_gap + np.maximum(v * self.headway + v * dv / (2 * np.sqrt(self.accel * self.decel)), 0.0)
        with np.errstate(divide="ignore", invalid="ignore"):
            interaction = np.where(np.isfinite(gap), (s_star / np.maximum(gap, 0.05)) ** 2, 0.0)
        acc = np.clip(self.accel * (free - interaction), -8.0, self.accel)
        v_new = np.maximum(v + acc * dt, 0.0)
        advance = 0.5 * (v + v_new) * dt
        # Never drive into the obstacle ahead.
        advance = np.minimum(advance, np.maximum(gap - 0.05, 0.0))
        self.v = np.where(advance <= 0, 0.0, v_new)
        self.s = self.s + advance
        self._sidestep(dt, lead_gap, lead_v)
        self._pose_cache = None

    def _sidestep(self, dt: float, lead_gap: np.ndarray, lead_v: np.ndarray) -> None:
        """Pedestrians step aside: away from anyone they overlap, and out from behind someone standing
        in their way (so a waiting crowd spreads out instead of queueing in single file); walking
        freely, they drift back to their path."""
        ped = np.flatnonzero(self.circle)
        self.lateral_v = np.zeros(len(self))
        if ped.size == 0:
            return
        x, y, yaw, _ = self.poses()
        x, y, yaw = x[ped], y[ped], yaw[ped]
        nx, ny = -np.sin(yaw), np.cos(yaw)  # left normal of each person's heading
        push = np.zeros(ped.size)
        if ped.size > 1:
            dx, dy = x[:, None] - x[None, :], y[:, None] - y[None, :]
            radius = 0.5 * self.length[ped]
            close = np.hypot(dx, dy) < radius[:, None] + radius[None, :] + 0.1
            np.fill_diagonal(close, False)
            side = dx * nx[:, None] + dy * ny[:, None]  # where i stands relative to j, across i's heading
            ids = self.id[ped]
            tie = np.where(ids[:, None] > ids[None, :], 1.0, -1.0)
            push = np.sum(np.where(close, np.where(np.abs(side) > 1e-3, np.sign(side), tie), 0.0), axis=1)
        blocked = (lead_gap[ped] < 0.6) & (lead_v[ped] < 0.3) & (self.v[ped] < 0.3) & (push == 0)
        push = np.where(blocked, np.where(self.id[ped] % 2 == 0, 1.0, -1.0), np.sign(push))
        lat = self.lateral[ped]
        free = (push == 0) & (self.v[ped] > 0.5)
        rate = np.where(push != 0, push * SIDESTEP_SPEED, np.where(free, -np.sign(lat) * 0.2, 0.0))
        new = np.clip(lat + rate * dt, -MAX_SIDESTEP_M, MAX_SIDESTEP_M)
        new = np.where(free & (np.abs(new) < 0.02), 0.0, new)
        self.lateral_v[ped] = (new - lat) / dt
        self.lateral[ped] = new

    def shapes(self) -> Shapes:
        """Footprint prisms of all agents (world frame)."""
        x, y, yaw, _ = self.poses()
        kind = self.circle.astype(np.int8)
        return Shapes(kind, x, y, yaw, 0.5 * self.length, 0.5 * self.width, self.height.copy(), self.reflectivity.copy(),
                      np.zeros(len(self)))

    def objects(self, mask=None) -> np.ndarray:
        """Ground-truth objects (OBJECT_DTYPE, world frame) of the agents selected by ``mask``."""
        x, y, yaw, _ = self.poses()
        if mask is None:
            mask = np.ones(len(self), bool)
        out = np.zeros(int(np.count_nonzero(mask)), OBJECT_DTYPE)
        out["id"], out["cls"] = self.id[mask], self.cls[mask]
        out["x"], out["y"], out["yaw"] = x[mask], y[mask], se2.wrap_angle(yaw[mask])
        c, s, lv = np.cos(yaw[mask]), np.sin(yaw[mask]), self.lateral_v[mask]
        out["vx"] = self.v[mask] * c - lv * s
        out["vy"] = self.v[mask] * s + lv * c
        out["length"], out["width"] = self.length[mask], self.width[mask]
        return out
