"""Evaluation sets of varied worlds: which worlds make one (:func:`first_of_each_layout`,
:func:`pooled_world_indices`) and their frames one after another in one sequence
(:func:`write_worlds_sequence` for the static worlds, :func:`write_driving_worlds_sequence` for the drives).
"""

from __future__ import annotations

import numpy as np
from tqdm import tqdm

from .. import __version__, se2
from ..geometry import GridGeometry
from ..sequence import SequenceWriter
from .scenarios import make_simulator, simulate
from .world_simulator import WorldSimulator
from .world_spec import FRAME_RATE_HZ, LAYOUTS, World, WorldRanges, default_ranges
from .worlds import draw_driving, draw_world, world_seed


def simulate_world(world: World, out_path, **kwargs):
    """Write a world's frames as a sequence (as :func:`trackcmp.simulate.simulate`)."""
    return simulate(world, out_path, **kwargs)


def first_of_each_layout(split: str, frames: int = 1, ranges: WorldRanges | None = None) -> list[int]:
    """Indices of the first world of each layout (in :data:`LAYOUTS` order) in ``split``: a test set that
    covers every layout, chosen by layout alone (every layout ``ranges`` can draw: those of weight > 0)."""
    r = ranges or default_ranges()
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
