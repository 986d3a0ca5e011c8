"""The moving-object F1 (``metrics["moving"]``) and the "predicts nothing" flag, on hand-built grids.

A 9 x 9 grid of 1 m cells, the sensor in the centre cell (4, 4), seeing columns 0-6:

* a wall along row 8 (the simulator's static map; grown by one cell, rows 7-8 are static structure);
* a parked car (standing) whose footprint covers cells (1, 2) and (1, 3): grown by one cell, rows 0-2 x
  columns 1-4 are neither positive nor negative;
* a walker at 1.5 m/s on cell (6, 5), seen;
* a cyclist at 2 m/s on cell (5, 7), in the unseen columns: a positive all the same (tracking through
  occlusion is what the score is for).

Negatives: the 63 visible cells, less the 14 of rows 7-8, the 12 of the car's grown footprint and the
walker's cell = 36 observed-free cells; with the 2 positives, 38 cells are scored in each frame.
"""

from __future__ import annotations

import numpy as np
import pytest

from trackcmp.evaluation import EvaluationConfig, evaluate
from trackcmp.evaluation.results import verdict
from trackcmp.evaluation.runner import is_moving, standing_zone
from trackcmp.geometry import GridGeometry
from trackcmp.sequence import OBJECT_DTYPE, SURFACE_OBJECT, SURFACE_STATIC, Sequence, SequenceWriter

G = GridGeometry(rows=9, cols=9, resolution_m=1.0, sensor_row=4, sensor_col=4)
FRAMES = 6


def _objects() -> np.ndarray:
    o = np.zeros(3, OBJECT_DTYPE)
    o["id"], o["cls"] = [1, 2, 3], [0, 3, 2]
    # cell (r, c) has its centre at x = c - 4, y = r - 4 (metres, sensor frame = world frame here)
    o["x"], o["y"] = [-1.5, 1.0, 3.0], [-3.0, 2.0, 1.0]
    o["length"], o["width"] = [2.0, 0.6, 0.6], [0.8, 0.6, 0.6]
    o["vx"], o["vy"] = [0.0, 0.9, 2.0], [0.0, 1.2, 0.0]
    return o


def _scene(tmp_path):
    grids = np.zeros((FRAMES, 2) + G.shape, np.uint8)
    grids[:, 0, :, :7] = 1
    surface = np.zeros((FRAMES,) + G.shape, np.uint16)
    surface[:, 8, :] = SURFACE_STATIC
    surface[:, 1, 2:4] = SURFACE_OBJECT + 0
    surface[:, 6, 5] = SURFACE_OBJECT + 1
    surface[:, 5, 7] = SURFACE_OBJECT + 2
    grids[:, 1] = (surface > 0) & (grids[:, 0] > 0)
    static = np.zeros(G.shape, np.uint8)
    static[8, :] = 1
    path = tmp_path / "m.tcseq"
    with SequenceWriter(path, G, frame_rate_hz=8.0, has_truth=True, has_objects=True, has_surface=True, has_static=True) as w:
        for t in range(FRAMES):
            w.append(grids[t], t / 8.0, pose=(0, 0, 0), truth=(surface[t] > 0).astype(np.uint8), objects=_objects(),
                     surface=surface[t], static=static)
    return Sequence(path), grids, surface


class _Fixed:
    """Predicts the same grid at every step."""

    def __init__(self, name, grid):
        self.name, self.grid = name, grid.astype(np.float32)

    def reset(self, geometry):
        pass

    def step(self, frame, egomotion=None):
        return self.grid


def _run(seq, trackers, **kw):
    res, _ = evaluate(seq, {t.name: t for t in trackers}, EvaluationConfig(shown=3, hidden=3, bootstrap=0, **kw), progress=False)
    return res


def test_standing_zone_is_the_grown_footprint_of_what_does_not_move():
    zone = standing_zone([_objects(), _objects()[1:]], np.zeros((2, 3)), G, 0.5)
    expect = np.zeros((2,) + G.shape, bool)
    expect[0, 0:3, 1:5] = True  # the car's (1, 2)-(1, 3), grown by one cell; the walker and the cyclist move
    assert np.array_equal(zone, expect)  # in the second frame the car is gone
    assert is_moving(_objects(), 0.5).tolist() == [False, True, True]
    unknown = _objects()
    unknown["vx"][1] = np.nan
    assert is_moving(unknown, 0.5).tolist() == [False, False, True]  # unknown velocity: not moving


def test_moving_f1_hand_counted(tmp_path):
    seq, grids, surface = _scene(tmp_path)
    perfect = (surface >= SURFACE_OBJECT)[0] | (surface[0] == SURFACE_STATIC)  # every object and the wall
    background = np.zeros(G.shape, bool)
    background[8, :] = True
    background[1, 2:4] = True  # the wall and the parked car: all that stands still
    stray = perfect.copy()
    stray[1, 1] = True  # next to the parked car: not scored
    stray[3, 0] = True  # observed free, off everything: a false positive
    res = _run(seq, [_Fixed("perfect", perfect), _Fixed("background", background), _Fixed("stray", stray)])
    assert res["headline"] == "moving"
    m = {n: res["trackers"][n]["metrics"]["moving"] for n in res["trackers"]}
    assert m["perfect"]["cells_scored"] == [38] * 6
    assert m["perfect"]["pooled"]["tp"] == [2] * 6 and m["perfect"]["pooled"]["fp"] == [0] * 6
    assert m["perfect"]["f1_mean"] == [1.0] * 6
    # what stands still scores nothing, by construction
    assert m["background"]["f1_mean"] == [0.0] * 6 and m["background"]["pooled"]["fp"] == [0] * 6
    # the cell beside the car counts neither way; the free cell is one false positive: F1 = 4 / 5
    assert m["stray"]["pooled"]["fp"] == [1] * 6
    assert m["stray"]["f1_mean"] == [pytest.approx(0.8)] * 6
    # the dynamic-cell score counts the parked car: the background tracker is rewarded there
    assert res["trackers"]["background"]["metrics"]["dynamic"]["f1_mean"][-1] > 0.5


def test_a_slower_moving_speed_makes_the_walker_standing(tmp_path):
    seq, _, surface = _scene(tmp_path)
    perfect = (surface >= SURFACE_OBJECT)[0]
    res = _run(seq, [_Fixed("perfect", perfect)], moving_speed_mps=1.8)
    m = res["trackers"]["perfect"]["metrics"]["moving"]
    # only the cyclist (2 m/s) moves; the walker's grown footprint (rows 5-7 x columns 4-6; row 7 is static
    # structure already) takes its own cell and 5 negatives out of the score
    assert m["pooled"]["tp"] == [1] * 6
    assert m["cells_scored"] == [38 - 1 - 5] * 6
    assert res["config"]["moving_speed_mps"] == 1.8


def test_a_tracker_that_predicts_nothing_is_flagged_and_never_ranked(tmp_path):
    seq, _, surface = _scene(tmp_path)
    walls = np.zeros(G.shape, bool)
    walls[8, :] = True
    walker = walls.copy()
    walker[6, 5] = True
    res = _run(seq, [_Fixed("zero", np.zeros(G.shape)), _Fixed("walls", walls), _Fixed("walker", walker)])
    assert res["trackers"]["zero"]["predicts_nothing"] is True
    assert res["trackers"]["walls"]["predicts_nothing"] is False
    lines = verdict(res)
    assert lines[0].startswith("verdict at +1, moving objects: walker")
    assert not any("zero" in line for line in lines[:-1])  # neither the leader nor the best of its family
    assert lines[-1] == "predicts nothing (no occupied cell at any blanked frame; not ranked): zero"
    # Alone with it, the others are still ranked; with nothing else scored there is no verdict.
    assert verdict({**res, "trackers": {"zero": res["trackers"]["zero"]}})[:-1] == []


def test_footprint_cells_match_the_per_object_raster():
    """The vectorised footprints are footprint_raster's, object by object, for random boxes on and off the grid."""
    from trackcmp.evaluation.masks import footprint_cells, footprint_raster

    g = GridGeometry(rows=31, cols=27, resolution_m=0.2, sensor_row=15, sensor_col=13)
    rng = np.random.default_rng(1)
    o = np.zeros(60, OBJECT_DTYPE)
    o["x"], o["y"] = rng.uniform(-5, 5, 60), rng.uniform(-5, 5, 60)
    o["yaw"] = rng.uniform(-np.pi, np.pi, 60)
    o["length"], o["width"] = rng.uniform(0.1, 5.0, 60), rng.uniform(0.1, 2.0, 60)
    pose = np.array([0.3, -0.4, 0.7])
    k, r, c = footprint_cells(o, pose, g)
    for i in range(len(o)):
        want = np.argwhere(footprint_raster(o[i : i + 1], pose, g)[1] >= 0)
        got = np.column_stack([r[k == i], c[k == i]])
        assert sorted(map(tuple, got)) == sorted(map(tuple, want)), i
    assert len(k) > 100  # most boxes land on the grid


def test_frames_without_a_moving_object_are_not_scored(tmp_path):
    """Where nothing moves (here: faster than 3 m/s) no frame is scored, for any tracker: a false alarm there
    would be F1 0 for one tracker and undefined for another that predicts nothing, ranking them on other frames."""
    seq, _, surface = _scene(tmp_path)
    free = np.zeros(G.shape, bool)
    free[3, 0] = True  # a false alarm in observed-free space
    res = _run(seq, [_Fixed("alarm", free), _Fixed("zero", np.zeros(G.shape))], moving_speed_mps=3.0)
    for n in ("alarm", "zero"):
        m = res["trackers"][n]["metrics"]["moving"]
        assert m["cells_scored"] == [0] * 6 and m["f1_mean"] == [None] * 6
