"""Tests of the dynamic occupancy grid tracker (baselines.dogma) on small hand-drawn grids."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy import ndimage

import baselines
from baselines import make_tracker
from baselines.config import TrackerConfig
from baselines.dogma import DogmaConfig, DogmaTracker, systematic_counts
from trackcmp import se2
from trackcmp.geometry import GridGeometry
from trackcmp.tracker import Tracker

G = GridGeometry.centred(10.0, 0.2)  # 51 x 51 cells, sensor in cell (25, 25)
SPEED = 1.5  # m/s
DT = G.resolution_m / SPEED  # one cell per frame at 1.5 m/s
FAST = dict(particles=30_000, frame_period_s=DT)  # few particles: the tests stay fast


def blank_frame(visible: bool = True) -> np.ndarray:
    f = np.zeros((2,) + G.shape, np.uint8)
    f[0] = 1 if visible else 0
    return f


def draw_points(f: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """Mark the cells holding the (N, 2) points (sensor frame, metres) occupied."""
    r, c, inside = G.cell_of(xy[:, 0], xy[:, 1])
    f[1, r[inside], c[inside]] = 1
    f[0] |= f[1]
    return f


def blob(x: float, y: float, half: int = 1) -> np.ndarray:
    """Cell centres of a (2 half + 1)^2-cell square around (x, y)."""
    d = np.arange(-half, half + 1) * G.resolution_m
    gx, gy = np.meshgrid(x + d, y + d)
    return np.stack([gx.ravel(), gy.ravel()], -1)


def centroid(p: np.ndarray, threshold: float = 0.5) -> np.ndarray:
    """(x, y) metres: the centre of the cells predicted occupied."""
    rows, cols = np.nonzero(p >= threshold)
    assert len(rows), "nothing predicted occupied"
    return np.array([(cols.mean() - G.sensor_col) * G.resolution_m, (rows.mean() - G.sensor_row) * G.resolution_m])


# ---------------------------------------------------------------------------------------------
def test_dogma_is_registered_and_meets_the_protocol():
    assert "dogma" in baselines.TRACKER_NAMES
    t = make_tracker("dogma", frame_period_s=0.1)
    assert isinstance(t, Tracker) and isinstance(t, DogmaTracker) and t.name == "dogma"
    assert t.config.frame_period_s == 0.1
    # a Kalman config hands over the data's timing only
    t = make_tracker("dogma", TrackerConfig(frame_period_s=0.2, require_egomotion=True))
    assert t.config.frame_period_s == 0.2 and t.config.require_egomotion
    with pytest.raises(RuntimeError, match="reset"):
        t.step(blank_frame())
    t = DogmaTracker(**FAST)
    t.reset(G)
    for frame in (draw_points(blank_frame(), blob(1.0, 1.0)), None, blank_frame(visible=False)):
        out = t.step(frame)
        assert out.shape == G.shape and out.dtype == np.float32
        assert np.all((out >= 0) & (out <= 1))
    # unknown space is not predicted occupied; an observed object is
    t.reset(G)
    out = t.step(blank_frame(visible=False))
    assert np.all(out < 0.5)
    out = t.step(draw_points(blank_frame(), blob(1.0, 1.0)))
    assert out[G.cell_of(1.0, 1.0)[:2]] >= 0.5 and (out >= 0.5).sum() == 9


def test_dogma_from_the_evaluator_registry_is_classical_with_the_data_frame_period():
    from trackcmp.evaluation.registry import baseline_entries

    entry = {e.name: e for e in baseline_entries()[0]}["dogma"]
    tr = entry.factory(G, rate=10.0)
    assert entry.family == "classical" and isinstance(tr, DogmaTracker) and tr.config.frame_period_s == pytest.approx(0.1)


def test_bad_frames_and_egomotion_give_clear_errors():
    t = DogmaTracker(**FAST)
    t.reset(G)
    with pytest.raises(ValueError, match="shape"):
        t.step(np.zeros((2, 10, 10), np.uint8))
    with pytest.raises(ValueError, match="0 or 1"):
        t.step(np.full((2,) + G.shape, 3, np.uint8))
    with pytest.raises(TypeError, match="numeric"):
        t.step(np.full((2,) + G.shape, "a"))
    with pytest.raises(ValueError, match="NaN"):
        t.step(np.full((2,) + G.shape, np.nan, np.float32))
    t.step(blank_frame())
    with pytest.raises(ValueError, match="egomotion"):
        t.step(blank_frame(), np.array([0.0, np.inf, 0.0]))
    moving = DogmaTracker(require_egomotion=True, **FAST)
    moving.reset(G)
    moving.step(blank_frame())
    with pytest.raises(ValueError, match="no egomotion"):
        moving.step(blank_frame())
    with pytest.raises(ValueError):
        DogmaConfig(occupied_mass=1.0)  # a certain measurement would make Dempster's conflict 1
    with pytest.raises(ValueError):
        DogmaConfig(unknown_occupancy=0.5)  # unknown space would be predicted occupied


def test_a_blob_moving_at_1_5_mps_gets_its_velocity_and_is_predicted_through_blanked_frames():
    t = DogmaTracker(**FAST)
    t.reset(G)
    x0, y0 = -3.0, 0.6
    for k in range(10):
        t.step(draw_points(blank_frame(), blob(x0 + SPEED * DT * k, y0)))
    # mean velocity of the particles on the blob's cells, weighted by their dynamic mass
    vx, vy = t.velocity()
    m = t.masses()["dynamic"]
    r, c, _ = G.cell_of(*blob(x0 + SPEED * DT * 9, y0).T)
    w = m[r, c]
    v = np.array([np.average(vx[r, c], weights=w), np.average(vy[r, c], weights=w)])
    assert np.hypot(*(v - [SPEED, 0.0])) < 0.2, v
    assert w.mean() > 0.7  # the blob's occupied mass is dynamic
    for k in range(10, 15):
        out = t.step(None)
    truth = np.array([x0 + SPEED * DT * 14, y0])
    assert np.all(np.abs(centroid(out) - truth) <= G.resolution_m + 1e-9), (centroid(out), truth)


def test_a_wall_stays_static():
    t = DogmaTracker(**FAST)
    t.reset(G)
    wall = np.stack([np.linspace(-4.0, 4.0, 41), np.full(41, 3.0)], -1)
    frame = draw_points(blank_frame(), wall)
    for _ in range(20):
        out = t.step(frame)
    m = t.masses()
    r, c, _ = G.cell_of(wall[:, 0], wall[:, 1])
    assert m["dynamic"][r, c].mean() < 0.2 and m["static"][r, c].mean() > 0.7
    # the velocity of the wall's occupied mass (static mass stands still) is near 0
    vx, vy = t.velocity()
    occupied = m["dynamic"][r, c] + m["static"][r, c]
    v = np.array([(m["dynamic"][r, c] * vx[r, c]).sum(), (m["dynamic"][r, c] * vy[r, c]).sum()]) / occupied.sum()
    assert np.hypot(*v) < 0.1, v
    for _ in range(10):  # blanked: the wall is predicted where it stands
        out = t.step(None)
    assert np.all(out[r, c] >= 0.5)
    assert (out >= 0.5).sum() <= len(r) + 4


def test_a_static_scene_under_egomotion_stays_put_in_the_world():
    """The sensor drives and turns past a box and a wall standing in the world: the tracker's
    occupancy in each new sensor frame is the world's, during observed and blanked frames."""
    world = np.concatenate([blob(2.0, 1.0, 2), np.stack([np.linspace(-3.0, 3.0, 31), np.full(31, -2.0)], -1)])
    step_motion = np.array([0.15, 0.02, 0.03])  # T_{t,t-1} per frame: the sensor moves back and turns
    pose = np.zeros(3)  # T_w_t

    def frame_at(pose):
        return draw_points(blank_frame(), se2.apply(se2.inverse(pose), world))

    def near(a):  # the cells within one cell of a: the rasterisation of a resampled grid moves a cell by one at most
        return ndimage.binary_dilation(a, np.ones((3, 3), bool))

    t = DogmaTracker(require_egomotion=True, **FAST)
    t.reset(G)
    first = frame_at(pose)[1] > 0
    t.step(frame_at(pose))
    for k in range(1, 16):
        pose = se2.compose(pose, se2.inverse(step_motion))
        out = t.step(frame_at(pose) if k < 10 else None, step_motion)
        truth = frame_at(pose)[1] > 0
        pred = out >= 0.5
        if k < 10:  # observed: the observation's cells (a static cell seen free once, as the raster moves, may linger a frame)
            assert (pred & truth).sum() >= 0.95 * truth.sum() and (pred & ~near(truth)).sum() == 0, f"step {k}"
            assert (pred & ~truth).sum() <= 0.1 * truth.sum(), f"step {k}"
        else:
            found = (near(pred) & truth).sum()
            assert found >= 0.95 * truth.sum(), f"step {k}: {found} of {truth.sum()} world cells predicted"
            assert (pred & ~near(truth)).sum() <= 2, f"step {k}: {(pred & ~near(truth)).sum()} cells off the world"
            assert (pred & truth).sum() >= 0.6 * truth.sum()
    assert (near(first) & truth).sum() < 0.3 * truth.sum()  # the world has moved well away in the sensor frame
    m = t.masses()
    assert m["static"][truth].mean() > 0.5  # what stands in the world is static, whatever the sensor does


def test_same_seed_same_output_and_reset_reseeds():
    frames = [draw_points(blank_frame(), blob(-2.0 + 0.2 * k, 0.0)) for k in range(6)] + [None, None]

    def run(t):
        t.reset(G)
        return np.stack([t.step(f) for f in frames])

    a = DogmaTracker(seed=3, **FAST)
    first = run(a)
    assert np.array_equal(first, run(a))  # reset re-seeds
    assert np.array_equal(first, run(DogmaTracker(seed=3, **FAST)))
    other = DogmaTracker(seed=4, **FAST)
    run(other)
    assert not np.array_equal(a.particles, other.particles)


def test_systematic_counts_share_out_the_draws_in_proportion():
    w = np.array([0.0, 1.0, 3.0, 0.0, 4.0])
    for u in (0.0, 0.3, 0.999):
        c = systematic_counts(w, 8, u)
        assert c.sum() == 8 and c[0] == 0 and c[3] == 0
        assert np.all(np.abs(c - 8 * w / w.sum()) < 1.0 + 1e-9)


SMALL = GridGeometry.centred(3.0, 0.2)  # 15 x 15


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 2**31 - 1),
    frames=st.lists(st.one_of(st.none(), st.integers(0, 2**31 - 1)), min_size=1, max_size=6),
    ego=st.tuples(*(st.floats(-b, b, allow_subnormal=False) for b in (0.3, 0.3, 0.2))),  # subnormals: other tests flush them
    combination=st.sampled_from(["dempster", "hit", "measurement"]),
)
def test_masses_stay_in_0_1_and_add_up(seed, frames, ego, combination):
    t = DogmaTracker(particles=2_000, seed=seed % 1000, combination=combination, birth_static_fraction=0.3)
    t.reset(SMALL)
    for f in frames:
        if f is None:
            obs = None
        else:
            rng = np.random.default_rng(f)
            vis = rng.random(SMALL.shape) < 0.8
            obs = np.stack([vis, vis & (rng.random(SMALL.shape) < 0.3)]).astype(np.uint8)
        out = t.step(obs, np.array(ego))
        assert out.dtype == np.float32 and np.all((out >= 0) & (out <= 1))
        m = t.masses()
        for k, v in m.items():
            assert np.all((v >= -1e-9) & (v <= 1 + 1e-9)), k
        total = m["static"] + m["dynamic"] + m["free"] + m["unknown"]
        assert np.allclose(total, 1.0, atol=1e-5)
        assert np.all(t.particles[4] >= 0)  # weights


def test_track_cli_runs_and_tunes_dogma_on_the_training_split(tmp_path):
    from typer.testing import CliRunner

    from test_baselines_run import make_sequence
    from trackcmp.cli import app

    seq = make_sequence(tmp_path / "s.tcseq")
    cfg = tmp_path / "c.json"
    DogmaConfig(particles=5_000).to_json(cfg)
    r = CliRunner().invoke(app, ["track", str(seq.path), "--tracker", "dogma", "--config", str(cfg), "--split", "test"])
    assert r.exit_code == 0, r.output
    assert "F1 on moving objects" in r.output and "test split" in r.output  # the headline where the truth knows velocities
    best = tmp_path / "best.json"
    r = CliRunner().invoke(app, ["track", str(seq.path), "--tracker", "dogma", "--config", str(cfg), "--tune", "--trials", "2",
                                 "--save-config", str(best)])
    assert r.exit_code == 0, r.output
    assert "training split" in r.output and "test split" in r.output and "mean F1 on moving objects" in r.output
    tuned = DogmaConfig.from_json(best)
    assert tuned.particles == 5_000 and tuned.frame_period_s == pytest.approx(0.125)
    r = CliRunner().invoke(app, ["track", str(seq.path), "--tracker", "magic"])
    assert r.exit_code == 2 and "kalman or dogma" in r.output
    r = CliRunner().invoke(app, ["track", str(seq.path), "--tracker", "dogma", "--model", "imm"])
    assert r.exit_code == 2 and "kalman tracker" in r.output
