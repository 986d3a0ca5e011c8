"""The traffic of a varied world, in the layout frame: vehicle and cycle routes per approach and
turn, the signal plan over the groups this layout has, and pedestrians' walks over the sidewalks,
crosswalks and plaza entrances.
"""

from __future__ import annotations

import numpy as np

from .agents import fillet
from .intersection import FROM_EAST, FROM_NORTH, FROM_SOUTH, FROM_WEST, WALK, SignalPlan
from .world_layouts import plaza_entrances
from .world_spec import ARM_M, PED_ARM_M, Street, World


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
