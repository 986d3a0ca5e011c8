"""The simulator of a varied world: the ``intersection`` simulator
(:class:`.intersection.IntersectionSimulator`, whose frames, agents, signals, ray casting and truth it
reuses unchanged) with the world's static scene (:mod:`.world_layouts`) and routes
(:mod:`.world_traffic`) in place of the fixed crossing.
"""

from __future__ import annotations

import numpy as np

from .agents import CLASS_SPECS
from .intersection import IntersectionSimulator
from .world import Shapes
from .world_layouts import build_static, layout_to_world
from .world_spec import World
from .world_traffic import pedestrian_route, signal_plan, vehicle_routes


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
        x, y = layout_to_world(self.world, poly[:, 0], poly[:, 1])
        st = []
        for p, g in stops:
            sx, sy = layout_to_world(self.world, p[0], p[1])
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
