"""Tests of the urban scene simulator: sensors by hand, ground truth invariants, determinism, motion."""

from __future__ import annotations

import numpy as np
import pytest
from pydantic import ValidationError

from trackcmp import se2
from trackcmp.geometry import GridGeometry
from trackcmp.sequence import OBJECT_CLASSES, Sequence
from trackcmp.simulate import (
    DrivingConfig, IntersectionConfig, NoiseConfig, iter_frames, make_simulator, simulate,
)
from trackcmp.simulate.agents import CLASS_SPECS, PathTable, fillet
from trackcmp.simulate.sensor import BeamCircle, MultiRingLidar, PlanarScanner, apply_scan_noise, tilt_rotation
from trackcmp.simulate.world import Shapes, rasterise

NOISE_FREE = NoiseConfig.noise_free()


def small_intersection(**kw) -> IntersectionConfig:
    base = dict(frames=24, seed=3, warmup_s=30.0)
    base.update(kw)
    return IntersectionConfig(**base)


def small_driving(**kw) -> DrivingConfig:
    base = dict(frames=12, seed=2, blocks=4, rings=16, azimuths=512, warmup_s=1.0)
    base.update(kw)
    return DrivingConfig(**base)


# ------------------------------------------------------------------ sensors and rasterising by hand


def test_planar_scanner_hand_computed_box_and_circle():
    beams = BeamCircle(-np.pi / 2, np.radians(1.0), 181)  # -90..90 deg, beam 90 = straight ahead
    scanner = PlanarScanner(beams, max_range_m=30.0)
    wall = Shapes.boxes([6.0], [0.0], [0.0], 2.0, 10.0, 3.0)  # front face at x = 5, y in [-5, 5]
    pole = Shapes.circles([0.0], [4.0], 0.5, 3.0)  # straight left, surface at 3.5 m
    r = scanner.cast(Shapes.concat([wall, pole]))
    assert r[90] == pytest.approx(5.0)
    assert r[90 + 30] == pytest.approx(5.0 / np.cos(np.radians(30)))  # still on the wall (y = 2.89)
    assert r[180] == pytest.approx(3.5)
    assert np.isinf(r[90 - 60])  # 60 deg right: y = -8.7 at x = 5, past the wall's end
    # The same 2 x 10 box turned 90 degrees reaches 5 m along x: face at x = 6 - 5 = 1.
    r2 = scanner.cast(Shapes.boxes([6.0], [0.0], [np.pi / 2], 2.0, 10.0, 3.0))
    assert r2[90] == pytest.approx(1.0)
    # Out of range: nothing.
    assert np.all(np.isinf(scanner.cast(Shapes.boxes([40.0], [0.0], [0.0], 2.0, 2.0, 2.0))))


def test_multiring_lidar_ground_and_wall_heights():
    beams = BeamCircle(-np.pi + np.pi / 8, np.pi / 4, 8)
    elev = np.radians([-20.0, -5.0, 5.0])
    lidar = MultiRingLidar(beams, elev, sensor_height_m=2.0, max_range_m=100.0)
    dist = lidar.cast(Shapes.empty()).dist
    assert dist[0, 0] == pytest.approx(2.0 / np.tan(np.radians(20)))  # ground hit of the -20 deg ring
    assert dist[0, 1] == pytest.approx(2.0 / np.tan(np.radians(5)))
    assert np.isinf(dist[0, 2])  # upward ring: sky
    # A 3 m wall 10 m ahead across all azimuths near +x (beam 4 points at +22.5 deg, beam 3 at -22.5).
    wall = Shapes.boxes([10.5], [0.0], [0.0], 1.0, 40.0, 3.0)
    sweep = lidar.cast(wall)
    dist = sweep.dist
    d_wall = 10.0 / np.cos(np.radians(22.5))
    assert dist[4, 1] == pytest.approx(d_wall)  # -5 deg ring meets the wall at 2 - 0.95 = 1.05 m
    assert dist[4, 2] == pytest.approx(d_wall)  # +5 deg ring at 2 + 0.95 = 2.95 m < 3 m
    assert dist[4, 0] == pytest.approx(2.0 / np.tan(np.radians(20)))  # ground before the wall
    pts, level = lidar.points(sweep)
    assert np.array_equal(pts, level)  # a level sensor
    assert pts.dtype == np.float32 and pts.shape[1] == 4
    # Points lie on their rays at the right heights: the +5 deg ring's wall point is 2.95 m up.
    h = pts[:, 2] + 2.0
    assert np.any(np.isclose(h, 2.0 + d_wall * np.tan(np.radians(5)), atol=1e-4))
    assert np.any(np.isclose(h, 0.0, atol=1e-5))


def test_roofs_are_hit_from_above():
    beams = BeamCircle(0.0, np.pi / 2, 4)
    lidar = MultiRingLidar(beams, np.radians([-10.0]), sensor_height_m=2.0, max_range_m=50.0)
    # A 1.5 m high box from x = 2 to 20: the ray is at 2 - d tan(10) = 1.5 m when d = 2.836 m.
    sweep = lidar.cast(Shapes.boxes([11.0], [0.0], [0.0], 18.0, 2.0, 1.5))
    assert sweep.dist[0, 0] == pytest.approx(0.5 / np.tan(np.radians(10)))


def test_tilted_lidar_sees_the_ground_at_the_tilted_distances():
    beams = BeamCircle(0.0, np.pi / 2, 4)  # forward, left, back, right
    lidar = MultiRingLidar(beams, np.radians([-10.0]), sensor_height_m=2.0, max_range_m=100.0)
    pitch = np.radians(2.0)  # nose down: the forward ray points 12 deg down, the backward one 8 deg
    sweep = lidar.cast(Shapes.empty(), pitch_rad=pitch)
    assert sweep.dist[0, 0] == pytest.approx(2.0 / np.tan(np.radians(12.0)), rel=1e-9)
    assert sweep.dist[2, 0] == pytest.approx(2.0 / np.tan(np.radians(8.0)), rel=1e-9)
    sensor, level = lidar.points(sweep)
    assert np.allclose(level[:, 2], -2.0, atol=1e-5)  # all on the ground, levelled
    # In the tilted sensor frame the points keep their ring's -10 deg elevation: exactly for rays in
    # the plane of the pitch, to second order (cast along the nominal azimuth) for the others.
    el = np.degrees(np.arctan2(sensor[:, 2], np.hypot(sensor[:, 0], sensor[:, 1])))
    assert np.allclose(el[[0, 2]], -10.0, atol=1e-4)
    assert np.allclose(el, -10.0, atol=0.02)
    assert np.allclose(np.linalg.norm(sensor[:, :3], axis=1), np.linalg.norm(level[:, :3], axis=1), atol=1e-5)


def test_rasterise_box_and_circle_cells():
    g = GridGeometry.centred(2.0, 0.2)  # 11 x 11, cells 0.2 m, sensor in the middle
    box = Shapes.boxes([0.4], [0.0], [0.0], 0.35, 0.15, 1.0)  # x in [0.225, 0.575], y in [-0.075, 0.075]
    t = rasterise(box, g)
    rows, cols = np.nonzero(t)
    assert set(zip(rows.tolist(), cols.tolist())) == {(5, 6), (5, 7), (5, 8)}
    circle = Shapes.circles([0.0], [0.0], 0.05, 1.0)
    assert np.argwhere(rasterise(circle, g)).tolist() == [[5, 5]]
    low = Shapes.boxes([0.0], [0.0], [0.0], 0.5, 0.5, 0.3)
    assert rasterise(low, g, min_height_m=0.6).sum() == 0


def test_rasterise_holds_every_surface_return():
    rng = np.random.default_rng(0)
    g = GridGeometry.static_default()
    shapes = Shapes.concat([
        Shapes.boxes(rng.uniform(-9, 9, 30), rng.uniform(-9, 9, 30), rng.uniform(-3, 3, 30), rng.uniform(0.3, 5, 30),
                     rng.uniform(0.3, 2, 30), 1.5),
        Shapes.circles(rng.uniform(-9, 9, 20), rng.uniform(-9, 9, 20), rng.uniform(0.1, 0.4, 20), 1.7),
    ])
    scanner = PlanarScanner(BeamCircle(-np.pi, np.radians(0.25), 1440), 30.0)
    r = scanner.cast(shapes)
    a = scanner.angles
    ok = np.isfinite(r)
    row, col, inside = g.cell_of(r[ok] * np.cos(a[ok]), r[ok] * np.sin(a[ok]))
    truth = rasterise(shapes, g)
    assert inside.sum() > 100
    assert np.all(truth[row[inside], col[inside]] == 1)


def test_scan_noise_and_dropout():
    rng = np.random.default_rng(1)
    r = np.array([1.0, 2.0, np.inf, 4.0] * 250)
    assert np.array_equal(apply_scan_noise(r, 0.0, 0.0, None), r)
    assert np.all(np.isinf(apply_scan_noise(r, 0.01, 1.0, rng)))
    noisy = apply_scan_noise(r, 0.05, 0.0, rng)
    fin = np.isfinite(r)
    assert np.array_equal(np.isfinite(noisy), fin)  # no return stays no return
    assert np.std(noisy[fin] - r[fin]) == pytest.approx(0.05, rel=0.15)
    with pytest.raises(ValueError, match="random generator"):
        apply_scan_noise(r, 0.1, 0.0, None)


def test_fillet_and_path_speed_limits():
    pts = fillet([(0.0, 0.0), (10.0, 0.0), (10.0, 10.0)], 4.0)
    assert np.allclose(pts[0], [0, 0]) and np.allclose(pts[-1], [10, 10])
    # The arc keeps 4 m from its centre (6, 4).
    arc = pts[1:-1]
    assert np.allclose(np.hypot(arc[:, 0] - 6.0, arc[:, 1] - 4.0), 4.0, atol=1e-9)
    table = PathTable()
    pid = table.add(pts, lateral_accel=2.0, decel=1.5)
    assert table.length[pid] == pytest.approx(12.0 + 2 * np.pi, abs=0.2)  # 6 + quarter circle + 6
    x, y, yaw, v = table.sample(np.array([pid, pid]), np.array([0.0, table.length[pid] / 2]))
    assert v[1] == pytest.approx(np.sqrt(2.0 * 4.0), rel=0.1)  # on the arc: sqrt(a r)
    assert v[0] > v[1]
    assert yaw[1] == pytest.approx(np.pi / 4, abs=0.05)
    with pytest.raises(ValueError, match="two distinct points"):
        table.add([(1.0, 1.0), (1.0, 1.0)])


# ------------------------------------------------------------------ scenarios


@pytest.mark.parametrize("make", [small_intersection, small_driving])
def test_noise_free_observations_lie_in_truth(make):
    seen = 0
    for f in iter_frames(make(noise=NOISE_FREE)):
        occ = f.grid[1] == 1
        assert not np.any(occ & (f.truth == 0)), f"frame {f.index}: observed occupied cells outside the truth"
        assert np.all(f.grid[1] <= f.grid[0])
        seen += int(occ.sum())
        assert f.truth.sum() > occ.sum()  # the truth also holds what is hidden
    assert seen > 100


def test_intersection_is_busy_and_objects_are_realistic():
    cfg = small_intersection(frames=40, noise=NOISE_FREE)
    sim = make_simulator(cfg)
    frames = list(sim.frames())
    counts = [len(f.objects) for f in frames]
    assert np.mean(counts) >= 8  # a busy crossing
    allobj = np.concatenate([f.objects for f in frames])
    classes = {OBJECT_CLASSES[c] for c in np.unique(allobj["cls"])}
    assert {"car", "pedestrian"} <= classes
    for name, spec in CLASS_SPECS.items():
        o = allobj[allobj["cls"] == OBJECT_CLASSES.index(name)]
        if len(o) == 0:
            continue
        assert np.all((o["length"] >= spec.length_m[0] - 1e-6) & (o["length"] <= spec.length_m[1] + 1e-6)), name
        assert np.all(o["width"] <= o["length"] + 1e-6), name
        speed = np.hypot(o["vx"], o["vy"])
        assert np.all(speed <= spec.desired_speed[1] + 0.5), name
    ped = allobj[allobj["cls"] == OBJECT_CLASSES.index("pedestrian")]
    assert np.all(ped["length"] < 0.7)
    car = allobj[allobj["cls"] == OBJECT_CLASSES.index("car")]
    assert np.all((car["length"] > 3.5) & (car["width"] > 1.5))
    assert frames[0].scan.shape == (1081,) and sim.scan_angles[0] == pytest.approx(-np.radians(135))
    assert np.all(frames[5].pose == frames[0].pose)  # the sensor does not move


@pytest.mark.parametrize("make", [small_intersection, small_driving])
def test_object_ids_persist_with_continuous_motion(make):
    cfg = make(noise=NOISE_FREE)
    dt = 1.0 / cfg.frame_rate_hz
    frames = list(iter_frames(cfg))
    matched = 0
    for a, b in zip(frames, frames[1:]):
        ids, ia, ib = np.intersect1d(a.objects["id"], b.objects["id"], return_indices=True)
        oa, ob = a.objects[ia], b.objects[ib]
        assert np.array_equal(oa["cls"], ob["cls"]) and np.array_equal(oa["length"], ob["length"])
        moved = np.hypot(ob["x"] - oa["x"], ob["y"] - oa["y"])
        predicted = 0.5 * (np.hypot(oa["vx"], oa["vy"]) + np.hypot(ob["vx"], ob["vy"])) * dt
        assert np.all(np.abs(moved - predicted) < 0.15), (moved - predicted).max()
        matched += ids.size
        assert len(np.unique(b.objects["id"])) == len(b.objects)
    assert matched > 30


def test_driving_ego_speed_egomotion_and_cloud():
    cfg = small_driving(noise=NOISE_FREE, frames=90, rings=8, azimuths=256)
    sim = make_simulator(cfg)
    frames = list(sim.frames())
    poses = np.array([f.pose for f in frames])
    speed = np.hypot(*np.diff(poses[:, :2], axis=0).T) * cfg.frame_rate_hz
    # The ego sets off from rest at about 2 m/s^2, then cruises near its desired speed.
    assert speed[0] < 0.5 and np.all(np.diff(speed[:10]) > 0)
    assert np.all(np.abs(np.diff(speed)) * cfg.frame_rate_hz < 8.5)  # no jumps beyond braking limits
    assert 0.4 * cfg.mean_speed_mps < speed[-30:].mean() < 1.6 * cfg.mean_speed_mps
    ego = se2.egomotion_from_poses(poses)
    # A parked car (static, world-fixed) seen from two frames: its sensor-frame position moves by the egomotion.
    checked = 0
    for t in range(1, len(frames)):
        static = OBJECT_CLASSES.index("static")
        prev = {int(o["id"]): o for o in frames[t - 1].objects if o["cls"] == static}
        for o in frames[t].objects:
            if o["id"] in prev:
                p0 = se2.apply(se2.inverse(poses[t - 1]), [[prev[o["id"]]["x"], prev[o["id"]]["y"]]])
                p1 = se2.apply(se2.inverse(poses[t]), [[o["x"], o["y"]]])
                assert np.allclose(se2.apply(ego[t], p0), p1, atol=1e-9)
                checked += 1
    assert checked > 0
    for f in frames[-3:]:
        c = f.cloud
        assert c.dtype == np.float32 and c.ndim == 2 and c.shape[1] == 4
        # The cloud is in the lidar's frame, tilted with the car body; level it with the true tilt.
        assert np.all(np.abs(f.tilt) < np.radians(2.0)) and np.any(f.tilt != 0)
        level = c[:, :3].astype(float) @ tilt_rotation(*f.tilt).T
        h = level[:, 2] + cfg.sensor_height_m
        assert np.sum(np.abs(h) < 0.01) > 500  # ground returns
        assert np.sum((h >= 0.6) & (h <= 1.5)) > 100  # returns in the height band
        assert np.all((c[:, 3] >= 0) & (c[:, 3] <= 1))
        assert len(f.scan) == cfg.azimuths
        assert not np.any(f.objects["id"] == sim.ego_id)  # the ego is the sensor, not an object


@pytest.mark.parametrize("make", [small_intersection, small_driving])
def test_dropout_one_observes_nothing_and_noise_keeps_traffic(make):
    for f in iter_frames(make(frames=4, noise=NoiseConfig(range_noise_m=0.0, dropout=1.0))):
        assert f.grid[1].sum() == 0
        assert np.all(np.isinf(f.scan))
    clean = list(iter_frames(make(frames=4, noise=NOISE_FREE)))
    noisy = list(iter_frames(make(frames=4, noise=NoiseConfig(range_noise_m=0.05, dropout=0.0))))
    for a, b in zip(clean, noisy):
        assert np.array_equal(a.objects, b.objects)  # noise has its own random stream
        assert np.array_equal(a.truth, b.truth)
        fin = np.isfinite(a.scan)
        assert np.array_equal(fin, np.isfinite(b.scan)) or make is small_driving
        assert not np.array_equal(a.scan[fin], b.scan[fin])


def test_same_seed_same_sequence_and_different_seed_differs(tmp_path):
    def files(path):
        return {p.name: p.read_bytes() for p in sorted(path.iterdir())}

    cfg = small_driving(frames=5)
    a = simulate(cfg, tmp_path / "a.tcseq", raw=True, progress=False)
    b = simulate(cfg, tmp_path / "b.tcseq", raw=True, progress=False)
    assert files(a) == files(b)
    c = simulate(cfg.model_copy(update={"seed": cfg.seed + 1}), tmp_path / "c.tcseq", raw=True, progress=False)
    fa, fc = files(a), files(c)
    assert fa["grids.npy"] != fc["grids.npy"] and fa["poses.npy"] != fc["poses.npy"]
    ia = simulate(small_intersection(frames=6), tmp_path / "i1.tcseq", progress=False)
    ib = simulate(small_intersection(frames=6), tmp_path / "i2.tcseq", progress=False)
    ic = simulate(small_intersection(frames=6, seed=4), tmp_path / "i3.tcseq", progress=False)
    assert files(ia) == files(ib)
    assert files(ia)["truth.npy"] != files(ic)["truth.npy"]


def test_written_sequence_has_truth_objects_raw_and_provenance(tmp_path):
    cfg = small_driving(frames=4)
    path = simulate(cfg, tmp_path / "d.tcseq", raw=True, progress=False)
    seq = Sequence(path)
    assert len(seq) == 4 and seq.geometry == GridGeometry.moving_default()
    assert seq.frame_rate_hz == 10.0 and seq.has_truth and seq.has_objects
    assert seq.scans.shape == (4, cfg.azimuths) and seq.scan_angles.shape == (cfg.azimuths,)
    assert seq.cloud(2).shape[1] == 4 and len(seq.cloud(2)) > 1000
    assert seq.provenance["scenario"] == "driving" and seq.provenance["seed"] == cfg.seed
    assert seq.provenance["config"]["rings"] == 16 and "trackcmp_version" in seq.provenance
    assert seq.sensor["rings"] == 16
    assert np.allclose(seq.egomotion, se2.egomotion_from_poses(np.asarray(seq.poses)))
    ipath = simulate(small_intersection(frames=3), tmp_path / "i.tcseq", raw=True, progress=False)
    iseq = Sequence(ipath)
    assert iseq.geometry == GridGeometry.static_default() and iseq.scans.shape == (3, 1081)
    assert "clouds" not in iseq.meta["arrays"]
    with pytest.raises(FileExistsError, match="overwrite"):
        simulate(small_intersection(frames=3), ipath, progress=False)


def test_bad_options_raise_clear_errors():
    with pytest.raises(ValidationError, match="frames"):
        IntersectionConfig(frames=0)
    with pytest.raises(ValidationError, match="dropout"):
        NoiseConfig(dropout=1.5)
    with pytest.raises(ValidationError, match="range_noise_m"):
        NoiseConfig(range_noise_m=-0.1)
    with pytest.raises(ValidationError, match="elevation_min_deg"):
        DrivingConfig(elevation_min_deg=5.0, elevation_max_deg=2.0)
    with pytest.raises(ValidationError, match="band_m"):
        DrivingConfig(band_m=(1.5, 0.6))
    with pytest.raises(ValidationError, match="Extra inputs"):
        DrivingConfig(ringz=32)
    with pytest.raises(TypeError, match="IntersectionConfig or a DrivingConfig"):
        make_simulator({"scenario": "intersection"})
    with pytest.raises(ValueError, match="exceed a full circle"):
        BeamCircle(0.0, np.radians(1.0), 400)
    with pytest.raises(ValueError, match="must divide 360"):
        BeamCircle(0.0, np.radians(0.7), 100)
    with pytest.raises(ValidationError, match="step_deg"):
        IntersectionConfig(step_deg=0.7)


def test_cli_simulate_and_clean_errors(tmp_path):
    from typer.testing import CliRunner

    from trackcmp.cli import app

    runner = CliRunner()
    out = tmp_path / "s.tcseq"
    r = runner.invoke(app, ["simulate", "intersection", "--frames", "5", "--seed", "1", "--out", str(out),
                            "--noise-free", "--no-progress"])
    assert r.exit_code == 0, r.output
    assert Sequence(out).sensor["range_noise_m"] == 0.0
    r = runner.invoke(app, ["simulate", "intersection", "--frames", "5", "--out", str(out), "--no-progress"])
    assert r.exit_code == 2 and "exists" in r.output
    r = runner.invoke(app, ["simulate", "driving", "--dropout", "2", "--out", str(tmp_path / "x.tcseq")])
    assert r.exit_code == 2 and "--dropout" in r.output
    r = runner.invoke(app, ["simulate", "driving", "--noise-free", "--range-noise", "0.1", "--out", str(tmp_path / "x.tcseq")])
    assert r.exit_code == 2 and "--noise-free" in r.output
    r = runner.invoke(app, ["simulate", "driving", "--rings", "0", "--out", str(tmp_path / "x.tcseq")])
    assert r.exit_code == 2 and "--rings" in r.output
    assert not (tmp_path / "x.tcseq").exists()
