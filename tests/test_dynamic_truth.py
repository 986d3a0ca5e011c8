"""Dynamic-cell masks, visible-surface truth and hidden-object episodes, on hand-built data."""

from __future__ import annotations

import numpy as np
import pytest

from trackcmp.evaluation import EvaluationConfig, evaluate
from trackcmp.evaluation.background import estimate_static, grow, static_from_counts
from trackcmp.evaluation.episodes import HIDDEN, SEEN, ABSENT, EpisodeAccumulator, find_episodes_in, object_states
from trackcmp.geometry import GridGeometry
from trackcmp.sequence import OBJECT_DTYPE, SURFACE_OBJECT, SURFACE_OTHER, SURFACE_STATIC, Sequence, SequenceWriter
from trackcmp.simulate.sensor import BeamCircle, PlanarScanner
from trackcmp.simulate.surface import visible_surface
from trackcmp.simulate.world import Shapes

G = GridGeometry(rows=9, cols=9, resolution_m=1.0, sensor_row=4, sensor_col=4)


def _write(path, grids, poses=None, **kw):
    n = len(grids)
    with SequenceWriter(path, G, frame_rate_hz=8.0, overwrite=True, **{k: v is not None for k, v in
                                                                          (("has_static", kw.get("static")),)}) as w:
        for t in range(n):
            extra = {k: v[t] for k, v in kw.items() if v is not None}
            w.append(grids[t], t / 8.0, pose=(0.0, 0.0, 0.0) if poses is None else poses[t], **extra)
    return Sequence(path)


def test_dynamic_mask_static_sensor_wall_never_dynamic_crossing_cell_is(tmp_path):
    n = 40
    grids = np.zeros((n, 2) + G.shape, np.uint8)
    grids[:, 0] = 1  # everything visible
    grids[:, 1, 0, 8] = 1  # a wall cell, occupied in every frame
    grids[::2, 1, 0, 6] = 1  # a flickering wall edge: occupied in half the frames (not more): not static
    grids[17, 1, 6, 2] = 1  # a person crossing once
    seq = _write(tmp_path / "s.tcseq", grids)
    st = estimate_static(seq, moving=False, share=0.5, margin_cells=0)
    assert st.source.startswith("background, static sensor")
    assert st.cells[0, 8] and not st.cells[6, 2] and not st.cells[0, 6]
    assert st.cells.sum() == 1
    grown = estimate_static(seq, moving=False, share=0.5, margin_cells=1).cells
    assert grown.sum() == 4 and grown[0:2, 7:9].all()  # the corner cell grown by one cell, clipped at the edge
    # Scored: a tracker that predicts the wall only gets no dynamic true positive; the crossing counts.
    wall_only = np.zeros(G.shape, np.float32)
    wall_only[0, 8] = 1.0
    res, _ = evaluate(seq, {"wall": _Fixed(wall_only)}, EvaluationConfig(shown=2, hidden=2, bootstrap=0, static_margin_cells=0),
                      progress=False)
    dyn = res["trackers"]["wall"]["metrics"]["dynamic"]["pooled"]
    vis = res["trackers"]["wall"]["metrics"]["visible"]["pooled"]
    assert sum(dyn["tp"]) == 0 and sum(vis["tp"]) > 0
    assert sum(dyn["fn"]) == 1 + 20  # the crossing and the flickering edge
    assert res["static_structure"]["source"] == "background, static sensor"


def test_static_from_counts_never_visible_is_not_static():
    occ = np.array([0, 3, 5, 6])
    vis = np.array([0, 10, 10, 10])
    np.testing.assert_array_equal(static_from_counts(occ, vis, 0.5), [False, False, False, True])
    m = np.zeros((1, 5, 5), bool)
    m[0, 2, 2] = True
    assert grow(m, 1)[0].sum() == 9 and grow(m, 0)[0].sum() == 1


def test_dynamic_mask_moving_sensor_in_world_frame(tmp_path):
    """A wall fixed in the world, seen from a sensor moving 1 m per frame, is static in every frame."""
    n = 4
    grids = np.zeros((n, 2) + G.shape, np.uint8)
    grids[:, 0] = 1
    poses = np.array([[float(t), 0.0, 0.0] for t in range(n)])
    for t in range(n):
        grids[t, 1, 4, 8 - t] = 1  # the wall at world x = 4 m, y = 0
    grids[2, 1, 1, 1] = 1  # something seen once
    seq = _write(tmp_path / "m.tcseq", grids, poses)
    st = estimate_static(seq, moving=True, share=0.5, margin_cells=0)
    masks = st.masks(None, poses)
    for t in range(n):
        assert masks[t, 4, 8 - t], t
    assert not masks[2, 1, 1]
    assert masks.sum() == n


class _Fixed:
    name = "fixed"

    def __init__(self, grid):
        self.grid = np.asarray(grid, np.float32)

    def reset(self, geometry):
        pass

    def step(self, frame, egomotion=None):
        return self.grid


def test_visible_surface_of_a_hidden_box_hand_computed():
    """Box A (1 x 1 m) at 2.5 m ahead hides box B (1 x 1 m) at 3.6 m: B's surface is its near face
    at x = 3.1 m as if A were not there; neither box's far face is seen."""
    g = GridGeometry(rows=81, cols=81, resolution_m=0.1, sensor_row=40, sensor_col=40)
    step = np.radians(1.0)
    beams = BeamCircle(-np.pi, step, 360)
    scanner = PlanarScanner(beams, 20.0)
    boxes = Shapes.boxes(np.array([2.5, 3.6]), np.array([0.0, 0.0]), np.zeros(2), np.ones(2), np.ones(2), np.ones(2))
    labels = visible_surface(g, scanner, boxes, np.array([True, True]))
    expect = np.zeros(g.shape, np.uint16)
    ang = beams.angles
    # Hand ray trace: a beam at angle a meets the near face x = d of a box centred on the x axis
    # where |d tan a| <= 0.5; it ends at (d, d tan a).  A: d = 2.0 m; B: d = 3.1 m (its own
    # face, whatever A does).  A's far face (x = 3.0 m) is never the entry point.
    for d, lab in ((2.0, SURFACE_OBJECT + 0), (3.1, SURFACE_OBJECT + 1)):
        a = ang[np.abs(d * np.tan(ang)) <= 0.5 + 1e-12]
        a = a[np.abs(a) < np.pi / 2]
        y = d * np.tan(a)
        rows = np.floor(y / 0.1 + 40 + 0.5).astype(int)
        col = int(np.floor(d / 0.1 + 40 + 0.5))
        expect[rows, col] = lab
    np.testing.assert_array_equal(labels, expect)
    # The real scan sees only A: B is hidden, yet its surface is in the truth.
    ranges = scanner.cast(boxes)
    assert np.nanmax(np.where(np.isfinite(ranges), ranges, np.nan)) < 2.2
    # A box not in the object list is labelled SURFACE_OTHER; static structure SURFACE_STATIC.
    wall = Shapes.boxes(np.array([0.0]), np.array([1.5]), np.zeros(1), np.array([3.0]), np.array([0.2]), np.ones(1))
    labels2 = visible_surface(g, scanner, boxes, np.array([True, False]), static=wall)
    assert (labels2 == SURFACE_OTHER).sum() == (expect == SURFACE_OBJECT + 1).sum()
    assert (labels2 == SURFACE_STATIC).sum() > 0


def test_episode_detector_on_a_scripted_occlusion():
    # object 7: seen 0-2, hidden 3-5, seen 6, hidden 7-8, absent 9; object 8: hidden 1-2 never seen before.
    script = {7: "SSSHHHSHHA", 8: "AHHSSSSSSS"}
    code = {"S": SEEN, "H": HIDDEN, "A": ABSENT}
    frame, ids, state = [], [], []
    for oid, s in script.items():
        for f, c in enumerate(s):
            frame.append(f)
            ids.append(oid)
            state.append(code[c])
    frame, ids, state = np.array(frame), np.array(ids), np.array(state)
    rng = np.random.default_rng(0)
    order = rng.permutation(frame.size)  # any order
    ep = find_episodes_in(frame[order], ids[order], np.full(frame.size, 3)[order], np.zeros(frame.size, int)[order], state[order])
    got = sorted(zip(ep.object_id.tolist(), ep.start.tolist(), ep.length.tolist()))
    assert got == [(7, 3, 3), (7, 7, 2)]


def test_object_states_from_surface_labels():
    surface = np.zeros((2, 3, 3), np.uint16)
    visible = np.zeros((2, 3, 3), bool)
    surface[0, 0, 0] = SURFACE_OBJECT + 0  # frame 0: object 0 seen, object 1 hidden
    visible[0, 0, 0] = True
    surface[0, 2, 2] = SURFACE_OBJECT + 1
    surface[1, 1, 1] = SURFACE_OBJECT + 0  # frame 1: object 0 hidden; object 1 has no surface: absent
    offsets = np.array([0, 2, 4])
    np.testing.assert_array_equal(object_states(surface, visible, offsets), [SEEN, HIDDEN, HIDDEN, ABSENT])


def test_episode_accumulator_recall_and_near():
    acc = EpisodeAccumulator(("car", "pedestrian"), resolution_m=0.2, near_m=1.0)
    surface = np.zeros((2, 20, 20), np.uint16)
    surface[:, 10, 10:12] = SURFACE_OBJECT + 0
    pred = np.zeros((2, 20, 20), np.float32)
    pred[0, 10, 10] = 0.9  # frame 0: one of two cells
    pred[1, 14, 11] = 0.9  # frame 1: 0.8 m away: near, no cell
    acc.add(pred, surface, [(2, 1, 0, np.array([0, 1]), np.array([0, 0]))])
    s = acc.summary()
    assert s["all"]["episodes"] == 1 and s["by_duration"]["1-2"]["recall"] == pytest.approx(0.25)
    assert s["by_duration"]["1-2"]["near"] == pytest.approx(1.0) and s["by_class"]["pedestrian"]["episodes"] == 1
    far = EpisodeAccumulator(("car", "pedestrian"), resolution_m=0.2, near_m=0.5)
    far.add(pred, surface, [(2, 1, 0, np.array([0, 1]), np.array([0, 0]))])
    assert far.summary()["all"]["near"] == pytest.approx(0.5)


def test_perfect_tracker_through_occlusion_scores_one_on_surface_truth(tmp_path):
    """An object seen, then hidden behind another: an oracle of the visible-surface truth gets occluded F1 = 1
    and episode recall 1, where the full-footprint truth would cap it."""
    n = 8
    grids = np.zeros((n, 2) + G.shape, np.uint8)
    grids[:, 0, :, :5] = 1  # the sensor sees the near half
    surface = np.zeros((n,) + G.shape, np.uint16)
    surface[:, 4, 6] = SURFACE_OBJECT + 0  # the object's near face, in the unseen half from frame 2
    grids[:2, 0, 4, 6] = 1
    grids[:2, 1, 4, 6] = 1
    truth = np.zeros((n,) + G.shape, np.uint8)
    truth[:, 4, 6:8] = 1  # its footprint: near and far cell
    objs = np.zeros(1, OBJECT_DTYPE)
    objs["id"], objs["cls"], objs["x"], objs["length"], objs["width"] = 5, 0, 2.5, 2.0, 1.0
    path = tmp_path / "o.tcseq"
    with SequenceWriter(path, G, frame_rate_hz=8.0, has_truth=True, has_objects=True, has_surface=True, has_static=True) as w:
        for t in range(n):
            w.append(grids[t], t / 8.0, pose=(0, 0, 0), truth=truth[t], objects=objs, surface=surface[t],
                     static=np.zeros(G.shape, np.uint8))
    seq = Sequence(path)

    class Oracle:
        name = "oracle"

        def reset(self, geometry):
            self.t = 0

        def step(self, frame, egomotion=None):
            self.t += 1
            return (surface[0] > 0).astype(np.float32)

    res, _ = evaluate(seq, {"oracle": Oracle()}, EvaluationConfig(shown=4, hidden=4, bootstrap=0), progress=False)
    m = res["trackers"]["oracle"]
    assert res["truth_kind"] == "visible-surface"
    occl = [v for v in m["metrics"]["occluded"]["f1_mean"] if v is not None]
    assert occl and all(v == pytest.approx(1.0) for v in occl)
    foot = [v for v in m["metrics"]["truth"]["f1_mean"] if v is not None]
    assert max(foot) < 0.7  # the footprint's far cell is never predicted
    ep = m["hidden_episodes"]
    assert ep["all"]["episodes"] == 1 and ep["all"]["recall"] == pytest.approx(1.0)
    assert ep["by_duration"]["6-10"]["episodes"] == 1  # hidden frames 2..7: 6 frames
    assert m["hidden_object_recall_by_class"]["car"]["recall_blanked"] == pytest.approx(1.0)


def test_visible_recall_by_speed_bins_objects_by_ground_speed(tmp_path, capsys):
    """A standing car (2 visible cells), a walker at 1.5 m/s (1 cell) and a cyclist at 5 m/s (1 cell, behind the
    sensor's view from frame 0, so never scored); a tracker that keeps the car's near cell and the walker scores
    1/2 on standing objects and 1 on walking ones, and the speed bins are those of hypot(vx, vy)."""
    from trackcmp.evaluation.runner import SPEED_BINS_MPS, speed_bin_names, speed_bins

    n = 4
    grids = np.zeros((n, 2) + G.shape, np.uint8)
    grids[:, 0, :, :6] = 1  # the sensor sees columns 0-5
    surface = np.zeros((n,) + G.shape, np.uint16)
    surface[:, 1, 2:4] = SURFACE_OBJECT + 0  # the car
    surface[:, 6, 5] = SURFACE_OBJECT + 1  # the walker
    surface[:, 7, 7] = SURFACE_OBJECT + 2  # the cyclist, out of view
    grids[:, 1] = (surface > 0) & (grids[:, 0] > 0)
    objs = np.zeros(3, OBJECT_DTYPE)
    objs["id"], objs["cls"] = [1, 2, 3], [0, 3, 2]
    objs["vx"], objs["vy"] = [0.0, 0.9, 3.0], [0.0, 1.2, 4.0]
    path = tmp_path / "v.tcseq"
    with SequenceWriter(path, G, frame_rate_hz=8.0, has_truth=True, has_objects=True, has_surface=True, has_static=True) as w:
        for t in range(n):
            w.append(grids[t], t / 8.0, pose=(0, 0, 0), truth=(surface[t] > 0).astype(np.uint8), objects=objs,
                     surface=surface[t], static=np.zeros(G.shape, np.uint8))
    keep = np.zeros(G.shape, np.float32)
    keep[1, 2] = keep[6, 5] = 0.9

    class Keeper:
        name = "keeper"

        def reset(self, geometry):
            pass

        def step(self, frame, egomotion=None):
            return keep

    names = speed_bin_names()
    assert names[0] == "0-0.2 m/s" and names[-1] == f">= {SPEED_BINS_MPS[-1]:g} m/s" and len(names) == len(SPEED_BINS_MPS)
    assert speed_bins(objs).tolist() == [0, 2, 4]  # 0, 1.5 and 5 m/s
    unknown = objs.copy()
    unknown["vx"][1] = np.nan
    assert speed_bins(unknown).tolist() == [0, -1, 4]  # an unknown velocity is binned nowhere
    res, _ = evaluate(Sequence(path), {"keeper": Keeper()}, EvaluationConfig(shown=2, hidden=2, bootstrap=0), progress=False)
    rec = res["trackers"]["keeper"]["visible_recall_by_speed"]
    assert list(rec) == list(names)
    assert rec["0-0.2 m/s"]["visible_cells_blanked"] == 4 and rec["0-0.2 m/s"]["recall_blanked"] == pytest.approx(0.5)
    assert rec["1-2 m/s"]["visible_cells"] == [1, 1, 1, 1] and rec["1-2 m/s"]["recall"] == [1.0] * 4
    assert rec["4-8 m/s"]["visible_cells_blanked"] == 0 and rec["4-8 m/s"]["recall_blanked"] is None
    # `trackcmp evaluate` prints the last blanked frame's recall, for the bins with cells there.
    from trackcmp.workflows.summary import print_summary

    print_summary(res)
    out = capsys.readouterr().out.splitlines()
    at = out.index("what moves at +2: recall of the visible cells of objects, by ground speed:")
    assert out[at + 1].split() == ["0-0.2", "m/s", "1-2", "m/s"]
    assert out[at + 2].split() == ["keeper", "0.500", "1.000"]


def _downgrade(path, drop=("surface", "static")):
    import json

    m = json.loads((path / "meta.json").read_text())
    m["version"] = 1
    for k in drop:
        m["arrays"].pop(k, None)
    (path / "meta.json").write_text(json.dumps(m))


def test_upgrade_regenerates_a_simulated_v1_sequence_and_bumps_a_real_one(tmp_path):
    import json

    from trackcmp.sequence import FORMAT_VERSION, SequenceFormatError
    from trackcmp.simulate import IntersectionConfig, simulate
    from trackcmp.upgrade import upgrade_sequence

    sim = tmp_path / "sim.tcseq"
    simulate(IntersectionConfig(frames=6, seed=2, warmup_s=2), sim, progress=False)
    surface = np.array(Sequence(sim).surface)
    _downgrade(sim)
    old = Sequence(sim)
    assert old.outdated and old.surface is None  # still read, without the new arrays
    assert "regenerated" in upgrade_sequence(sim)
    new = Sequence(sim)
    assert new.version == FORMAT_VERSION and not new.outdated
    np.testing.assert_array_equal(new.surface, surface)  # deterministic: the same truth again

    grids = np.zeros((3, 2) + G.shape, np.uint8)
    real = _write(tmp_path / "real.tcseq", grids).path
    _downgrade(real)
    assert "no ground truth" in upgrade_sequence(real)
    assert Sequence(real).version == FORMAT_VERSION
    m = json.loads((real / "meta.json").read_text())
    m["version"] = FORMAT_VERSION + 1
    (real / "meta.json").write_text(json.dumps(m))
    with pytest.raises(SequenceFormatError, match="newer trackcmp"):
        Sequence(real)


def test_smear_tolerant_background_keeps_walls_static_under_jittered_egomotion(tmp_path):
    """A still sensor in a 6 m square room, its poses jittered as a registration's are (0.1 m and 1 degree, every
    frame): counted cell by cell the walls smear and many of their cells fall under half their frames; with the
    registration tolerance every wall cell of every frame is static structure, and the room's middle is not."""
    g = GridGeometry(rows=41, cols=41, resolution_m=0.2, sensor_row=20, sensor_col=20)
    n = 40
    grid = np.zeros((2,) + g.shape, np.uint8)
    grid[0, 5:36, 5:36] = 1
    for edge in (np.s_[5, 5:36], np.s_[35, 5:36], np.s_[5:36, 5], np.s_[5:36, 35]):
        grid[1][edge] = 1
    rng = np.random.default_rng(3)
    poses = np.column_stack([rng.normal(0, 0.1, (n, 2)), rng.normal(0, np.radians(1.0), n)])
    path = tmp_path / "j.tcseq"
    with SequenceWriter(path, g, frame_rate_hz=10.0, overwrite=True) as w:
        for t in range(n):
            w.append(grid, t / 10.0, pose=poses[t])
    seq = Sequence(path)
    walls = np.broadcast_to(grid[1] > 0, (n,) + g.shape)
    tolerant = estimate_static(seq, moving=True, share=0.5, margin_cells=0)
    masks = tolerant.masks(None, poses)
    assert tolerant.tolerance_cells == 2 and "within 2 of it" in tolerant.describe()
    assert not (walls & ~masks).any()  # no wall cell in the dynamic set
    assert not masks[:, 12:29, 12:29].any()  # the free middle stays dynamic (where a walker would be)
    strict = estimate_static(seq, moving=True, share=0.5, margin_cells=0, tolerance_m=0.0).masks(None, poses)
    assert (walls & ~strict).sum() > 0.1 * walls.sum()  # cell by cell, a sixth of the wall cell-frames count as dynamic


def test_grow_is_a_square_maximum_filter():
    """grow's shifted ORs give the cells of a square maximum filter with nothing beyond the edges."""
    from scipy import ndimage

    rng = np.random.default_rng(0)
    for shape in [(20, 31, 29), (5, 9, 9), (3, 4), (2, 1, 7)]:
        for margin in (1, 2, 3):
            m = rng.random(shape) < 0.03
            size = (1,) * (m.ndim - 2) + (2 * margin + 1,) * 2
            want = ndimage.maximum_filter(m.astype(np.uint8), size=size, mode="constant") > 0
            assert np.array_equal(grow(m, margin), want), (shape, margin)
