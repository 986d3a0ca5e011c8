"""The varied-world generator: seeded, reproducible, varied, disjoint seed splits, truth consistent with grids."""

import numpy as np
import pytest

from trackcmp.geometry import GridGeometry
from trackcmp.simulate import iter_frames
from trackcmp.simulate.world_layouts import build_static
from trackcmp.simulate.world_simulator import WorldSimulator
from trackcmp.simulate.world_spec import LAYOUTS, World
from trackcmp.simulate.worlds import SEED_RANGES, draw_world, split_of_seed, training_world_seed, world_seed


def _frames(world):
    return list(WorldSimulator(world).frames())


def test_same_seed_same_world_and_frames():
    a, b = draw_world(world_seed("val", 3), frames=12), draw_world(world_seed("val", 3), frames=12)
    assert a == b
    fa, fb = _frames(a), _frames(b)
    for x, y in zip(fa, fb):
        assert np.array_equal(x.grid, y.grid) and np.array_equal(x.truth, y.truth)
        assert np.array_equal(x.objects, y.objects)
    # a World survives JSON (the provenance of a sequence or a checkpoint) unchanged
    assert World.model_validate_json(a.model_dump_json()) == a


def test_the_sensor_noise_has_a_stream_of_its_own():
    """A fresh noise stream re-observes the same world and traffic (benchmarks/bench_ceiling.py's bounds
    stand on it): truth and objects unchanged, the scans not."""
    world = draw_world(world_seed("test", 0), frames=16)
    assert world.sim.noise.range_noise_m > 0
    base = _frames(world)
    sim = WorldSimulator(world)
    sim.rng_noise = np.random.default_rng(12345)
    redraw = list(sim.frames())
    assert len(redraw) == len(base) == 16
    for x, y in zip(base, redraw):
        assert np.array_equal(x.truth, y.truth) and np.array_equal(x.objects, y.objects)
    assert any(not np.array_equal(x.grid, y.grid) for x, y in zip(base, redraw))


def test_worlds_differ_in_layout_sensor_and_traffic():
    worlds = [draw_world(world_seed("train", i), frames=1) for i in range(40)]
    assert {w.layout for w in worlds} == set(LAYOUTS)
    for field in ("sensor_height_m", "rotation_rad"):
        assert len({getattr(w, field) for w in worlds}) == 40
    assert len({w.sim.fov_deg for w in worlds}) >= 3 and len({w.sim.step_deg for w in worlds}) >= 3
    assert len({round(w.main.building_line_m, 6) for w in worlds}) == 40
    ped = [w.sim.pedestrian_rate_hz for w in worlds]
    car = [w.sim.car_rate_hz for w in worlds]
    assert max(ped) > 1.0 and min(ped) < 0.5
    assert any(c < 0.02 and p > 1.0 for c, p in zip(car, ped))  # pedestrian-dominant worlds
    assert any(w.main.parking_m > 0 for w in worlds) and any(w.main.parking_m == 0 for w in worlds)
    # the static scenes differ too, not only their parameters
    s0, s1 = build_static(worlds[0]), build_static(worlds[1])
    assert len(s0) != len(s1) or not np.allclose(s0.x, s1.x)


def test_validation_and_test_seeds_never_meet_training_seeds():
    ranges = sorted(SEED_RANGES.values())
    assert all(a[1] <= b[0] for a, b in zip(ranges, ranges[1:]))  # disjoint
    train = {training_world_seed(s, i) for s in range(3) for i in range(3000)}
    assert {split_of_seed(x) for x in train} == {"train"}
    assert len(train) == 9000  # streams differ and do not repeat
    assert split_of_seed(world_seed("val", 0)) == "val" and split_of_seed(world_seed("test", 999)) == "test"
    with pytest.raises(ValueError, match="outside"):
        world_seed("val", SEED_RANGES["val"][1] - SEED_RANGES["val"][0])
    with pytest.raises(ValueError, match="split must be"):
        world_seed("holdout", 0)
    assert training_world_seed(5, 17) == training_world_seed(5, 17)


@pytest.mark.parametrize("index", range(6))
def test_truth_is_consistent_with_the_grids(index):
    """Noise-free: every observed occupied cell is in the truth, occupancy lies within visibility, the
    sensor stands in free space, and every road user inside the grid occupies its cell in the truth."""
    world = draw_world(world_seed("test", index), frames=16, noise_free=True)
    g = GridGeometry.static_default()
    seen = 0
    sim = WorldSimulator(world)
    assert sim.static_truth[g.sensor_row, g.sensor_col] == 0  # the sensor does not stand inside anything
    sensor_cell_taken = sees = 0
    for f in sim.frames():
        occ = f.grid[1] == 1
        assert not np.any(occ & (f.truth == 0)), f"{world.describe()}: frame {f.index} observed outside the truth"
        assert np.all(f.grid[1] <= f.grid[0])
        sensor_cell_taken += int(f.truth[g.sensor_row, g.sensor_col])
        sees += int(f.grid[0].sum() > 200)  # it sees some of its surroundings
        seen += int(occ.sum())
        # road users: the cell under each centre is occupied in the truth
        c, s = np.cos(-f.pose[2]), np.sin(-f.pose[2])
        dx, dy = f.objects["x"] - f.pose[0], f.objects["y"] - f.pose[1]
        lx, ly = c * dx - s * dy, s * dx + c * dy
        col = np.round(lx / g.resolution_m).astype(int) + g.sensor_col
        row = np.round(ly / g.resolution_m).astype(int) + g.sensor_row
        inside = (row >= 0) & (row < g.rows) & (col >= 0) & (col < g.cols)
        assert np.all(f.truth[row[inside], col[inside]] == 1)
    assert seen > 0
    # people do not stand in front of it (now and then one brushes past and hides everything)
    assert sensor_cell_taken <= 3 and sees >= 12


def test_low_things_are_left_out_for_a_high_sensor():
    low = draw_world(world_seed("train", 11), frames=1)
    for h in (0.3, 1.15):
        w = World(**{**low.model_dump(), "sensor_height_m": h})
        assert np.all(build_static(w).height > h)
    lo = World(**{**low.model_dump(), "sensor_height_m": 0.3})
    hi = World(**{**low.model_dump(), "sensor_height_m": 1.15})
    assert len(build_static(lo)) >= len(build_static(hi))


def test_a_world_runs_through_the_simulate_api(tmp_path):
    from trackcmp.sequence import Sequence
    from trackcmp.simulate import simulate

    w = draw_world(world_seed("val", 1), frames=5)
    assert len(list(iter_frames(w))) == 5
    seq = Sequence(simulate(w, tmp_path / "w.tcseq", progress=False))
    assert seq.frames == 5 and seq.has_truth
    assert seq.provenance["scenario"] == "world" and seq.provenance["config"]["seed"] == w.seed


def test_unseen_worlds_in_one_sequence_for_pooled_evaluation(tmp_path):
    from trackcmp.sequence import Sequence
    from trackcmp.simulate.world_sequences import first_of_each_layout, write_worlds_sequence

    seq = Sequence(write_worlds_sequence(tmp_path / "t.tcseq", "test", [3, 4], 10))
    assert seq.frames == 20 and seq.has_truth and not seq.sensor["moving"]
    # each world's own static map travels with it: the evaluator must not estimate one background over
    # all the worlds (where one world's walls are another's street)
    from trackcmp.evaluation.background import estimate_static

    assert estimate_static(seq, moving=False).source == "simulator"
    one_static = [f.static for f in _frames(draw_world(world_seed("test", 4), frames=10))]
    assert np.array_equal(np.asarray(seq.static_map[10:20]), np.stack(one_static))
    assert np.asarray(seq.surface[:10]).any()
    assert np.all(seq.egomotion == 0)
    worlds = seq.provenance["worlds"]
    assert [w["seed"] for w in worlds] == [world_seed("test", 3), world_seed("test", 4)]
    assert worlds[1]["frames"] == [10, 20]
    poses = np.asarray(seq.poses)
    assert np.all(poses[:10] == poses[0]) and np.all(poses[10:] == poses[10]) and not np.allclose(poses[0], poses[10])
    one = _frames(draw_world(world_seed("test", 4), frames=10))
    assert np.array_equal(seq.window(10, 10).grids, np.stack([f.grid for f in one]))
    picks = first_of_each_layout("val")
    assert [draw_world(world_seed("val", i), 1).layout for i in picks] == list(LAYOUTS)
    assert all(draw_world(world_seed("val", j), 1).layout != draw_world(world_seed("val", i), 1).layout
               for i in picks for j in range(i))  # each is the first of its layout


def test_unseen_drives_in_one_sequence_for_pooled_evaluation(tmp_path):
    from trackcmp import se2
    from trackcmp.sequence import Sequence
    from trackcmp.simulate import make_simulator
    from trackcmp.simulate.world_sequences import write_driving_worlds_sequence
    from trackcmp.simulate.worlds import draw_driving

    seq = Sequence(write_driving_worlds_sequence(tmp_path / "d.tcseq", "test", [0, 2], 5))
    assert seq.frames == 10 and seq.has_truth and seq.geometry.shape == (91, 91)
    worlds = seq.provenance["worlds"]
    assert [w["seed"] for w in worlds] == [world_seed("test", 0), world_seed("test", 2)] and worlds[1]["frames"] == [5, 10]
    ego, poses = np.asarray(seq.egomotion), np.asarray(seq.poses)
    assert np.all(ego[[0, 5]] == 0)  # a new drive starts a new scene
    np.testing.assert_allclose(ego[1:5], se2.egomotion_from_poses(poses[:5])[1:], atol=1e-9)  # the true motion within a drive
    assert np.all(np.abs(ego[1:5, 0]) > 0)  # the ego vehicle drives
    second = list(make_simulator(draw_driving(world_seed("test", 2), frames=5)).frames())
    assert np.array_equal(seq.window(5, 5).grids, np.stack([f.grid for f in second]))


def test_simulate_worlds_command_writes_the_split_asked_for(tmp_path):
    from typer.testing import CliRunner

    from trackcmp.cli import app
    from trackcmp.sequence import Sequence

    r = CliRunner().invoke(app, ["simulate", "worlds", "--out", str(tmp_path / "v.tcseq"), "--split", "val", "--worlds", "2",
                                 "--first", "5", "--frames", "10", "--no-progress"])
    assert r.exit_code == 0, r.output
    assert "2 val worlds [5, 6] x 10 frames" in r.output and "not a multiple of 20" in r.output
    seq = Sequence(tmp_path / "v.tcseq")
    assert [w["seed"] for w in seq.provenance["worlds"]] == [world_seed("val", 5), world_seed("val", 6)] and seq.frames == 20
    # the same command again refuses to replace the sequence; a bad split is named
    r = CliRunner().invoke(app, ["simulate", "worlds", "--out", str(tmp_path / "v.tcseq"), "--frames", "10"])
    assert r.exit_code == 2 and "--overwrite" in r.output
    r = CliRunner().invoke(app, ["simulate", "worlds", "--out", str(tmp_path / "x.tcseq"), "--split", "holdout"])
    assert r.exit_code == 2 and "--split must be train, val or test" in r.output
    # the default sets, shared with benchmarks/bench_generalisation.py
    from trackcmp.simulate.world_sequences import first_of_each_layout, pooled_world_indices

    assert pooled_world_indices("val") == first_of_each_layout("val")
    assert pooled_world_indices("val", "driving") == [0, 1, 2, 3] and pooled_world_indices("val", "driving", 2, 5) == [5, 6]


def test_world_ranges_from_a_spec_shape_the_worlds_drawn(tmp_path):
    from trackcmp.simulate.world_spec import WorldRanges, world_ranges_from_spec

    busy = world_ranges_from_spec('{"car_rate_hz": [0.5, 0.6], "fov_deg": [360.0]}')
    assert busy.car_rate_hz == (0.5, 0.6) and busy.cyclist_rate_hz == WorldRanges().cyclist_rate_hz
    spec = tmp_path / "ranges.json"
    spec.write_text('{"max_range_m": [12.0, 12.0], "pedestrian_world_share": 0.0}')
    narrow = world_ranges_from_spec(str(spec))
    assert world_ranges_from_spec("{}") == WorldRanges()
    for i in range(12):
        seed = world_seed("train", i)
        w = draw_world(seed, frames=1, ranges=busy)
        assert w.sim.fov_deg == 360.0
        assert w.layout == "plaza" or 0.5 * 0.15 <= w.sim.car_rate_hz <= 0.6  # a crowd world keeps 15 % of it
        assert draw_world(seed, frames=1, ranges=narrow).sim.max_range_m == 12.0
        # the layout is drawn first and from the same stream: the same seed gives the same street
        assert draw_world(seed, frames=1).layout == w.layout


@pytest.mark.parametrize("spec, message", [
    ('{"car_rate_hz": [0.5, 0.1]}', "car_rate_hz must be a range"),
    ('{"cars": [0.1, 0.2]}', "cars: Extra inputs"),
    ('{"car_rate_hz": [0.1, 5.0]}', "car_rate_hz: Input should be less than or equal to 2"),
    ('{"step_deg": [0.7]}', "must divide 360"),
    ('{"pedestrian_world_share": 1.5}', "pedestrian_world_share must lie in"),
    ('{"furniture_per_100m": [20, 5]}', "furniture_per_100m must be a range"),
    ('{"fov_deg": []}', "at least one value"),
    ('{"lane_m": ', "not valid JSON"),
    ("no/such/ranges.json", "neither a JSON object nor a file"),
])
def test_bad_world_ranges_get_an_error_naming_the_field(spec, message):
    from trackcmp.simulate.world_spec import world_ranges_from_spec

    with pytest.raises(ValueError, match=message):
        world_ranges_from_spec(spec)


def test_simulate_worlds_with_ranges_draws_from_them_and_covers_only_their_layouts(tmp_path):
    from typer.testing import CliRunner

    from trackcmp.cli import app
    from trackcmp.sequence import Sequence
    from trackcmp.simulate.world_sequences import first_of_each_layout
    from trackcmp.simulate.world_spec import world_ranges_from_spec

    spec = '{"layout_weights": [0, 1, 0, 1], "max_range_m": [11.0, 11.0]}'
    picked = first_of_each_layout("test", ranges=world_ranges_from_spec(spec))
    assert [draw_world(world_seed("test", i), frames=1, ranges=world_ranges_from_spec(spec)).layout for i in picked] == ["tee", "plaza"]
    r = CliRunner().invoke(app, ["simulate", "worlds", "--out", str(tmp_path / "t.tcseq"), "--frames", "4", "--ranges", spec,
                                 "--no-progress"])
    assert r.exit_code == 0, r.output
    seq = Sequence(tmp_path / "t.tcseq")
    assert [w["seed"] for w in seq.provenance["worlds"]] == [world_seed("test", i) for i in picked]
    assert all(w["world"]["sim"]["max_range_m"] == 11.0 for w in seq.provenance["worlds"])
    assert seq.provenance["ranges"]["max_range_m"] == [11.0, 11.0]
    r = CliRunner().invoke(app, ["simulate", "worlds", "--out", str(tmp_path / "d.tcseq"), "--kind", "driving", "--ranges", "{}"])
    assert r.exit_code == 2 and "static worlds only" in r.output
    r = CliRunner().invoke(app, ["simulate", "worlds", "--out", str(tmp_path / "b.tcseq"), "--ranges", '{"lane_m": [4, 3]}'])
    assert r.exit_code == 2 and "lane_m must be a range" in r.output and not (tmp_path / "b.tcseq").exists()
