"""Egomotion a user can trust (issue 39): registration that ignores what moves, a still-sensor decision
by direct alignment, and grid errors that name the fix."""

from __future__ import annotations

import numpy as np
import pytest

from trackcmp.geometry import GridGeometry
from trackcmp.odometry import OdometryConfig
from trackcmp.odometry.scan2d import BeamView, ScanRegistration2D, se2_of
from trackcmp.odometry.still import StillCheck
from trackcmp.readers.base import Frame

from test_egomotion import ROOM, cast


def _discs(centres, radius=0.25, sides=8):
    a = 2 * np.pi * np.arange(sides + 1) / sides
    segs = [[cx + radius * np.cos(a[k]), cy + radius * np.sin(a[k]), cx + radius * np.cos(a[k + 1]), cy + radius * np.sin(a[k + 1])]
            for cx, cy in centres for k in range(sides)]
    return np.array(segs, float).reshape(-1, 4)


def crowd(n=150, walkers=12, seed=0, rate=10.0, beams=361, sensor=lambda k: (0.0, 0.0, 0.0)):
    """A static room (ROOM) with ``walkers`` discs walking through it at 1 m/s, bouncing off its walls and
    keeping 1 m from the sensor; the sensor at ``sensor(k)`` (x, y, yaw) in frame k."""
    rng = np.random.default_rng(seed)
    pos = rng.uniform([-3, -2.5], [5, 3.5], (walkers, 2))
    vel = rng.normal(0, 1, (walkers, 2))
    vel /= np.linalg.norm(vel, axis=1, keepdims=True)
    angles = np.radians(-135) + np.radians(270) * np.arange(beams) / (beams - 1)
    frames = []
    for k in range(n):
        pose = sensor(k)
        r = cast(pose, angles, np.concatenate([ROOM, _discs(pos)])) + rng.normal(0, 0.01, beams)
        frames.append(Frame(index=k, time_s=k / rate, angles_rad=angles, ranges_m=r, max_range_m=20.0))
        pos = pos + vel / rate
        near = np.hypot(pos[:, 0] - pose[0], pos[:, 1] - pose[1]) < 1.0
        vel[near] *= -1
        pos[near] += 2 * vel[near] / rate
        for d, (lo, hi) in enumerate(((-3.7, 5.7), (-2.7, 3.7))):
            vel[(pos[:, d] < lo) | (pos[:, d] > hi), d] *= -1
    return frames


@pytest.fixture(scope="module")
def still_crowd():
    return crowd()


def test_beam_view_tells_a_point_the_laser_looked_through_from_one_behind_a_wall():
    angles = np.radians(np.arange(-90, 91, 1.0))
    beams = BeamView(angles, np.full(angles.size, 5.0), np.zeros(3), 20.0)  # a wall 5 m away all round
    pts = np.array([[2.0, 0.0], [4.9, 0.0], [6.0, 0.0], [0.0, -3.0], [-2.0, 0.0]])
    # 2 m: looked through; 4.9 m: within the margin of the wall; 6 m: behind it; (0, -3): looked through at -90 deg;
    # behind the sensor: outside the field of view, unknown.
    assert beams.seen_through(pts, 0.2, 0.05).tolist() == [True, False, False, True, False]


def test_a_still_sensor_among_walkers_stays_put_with_the_change_test_and_drifts_without(still_crowd):
    drift = {}
    for on in (True, False):
        reg = ScanRegistration2D(OdometryConfig(on_failure="mark", scan_change_test=on))
        P = np.array([se2_of(reg.register(f).pose) for f in still_crowd])
        drift[on] = float(np.hypot(P[:, 0], P[:, 1]).max())
    assert drift[True] <= 0.05, drift
    assert drift[False] > 0.15, drift  # the walkers pull it: the test can fail


def test_the_still_decision_holds_among_walkers_and_sees_a_creep_of_30_cm(still_crowd):
    tol = GridGeometry.static_default().still_tolerance()
    check = StillCheck(*tol)
    for f in still_crowd:
        check.add(f)
    v = check.verdict()
    assert v.still and v.largest_offset_m < 0.05 and v.describe().startswith("standing still: largest offset"), v
    # The same room, the sensor creeping 0.3 m along x over the 15 s: moving, and said where.
    creep = crowd(sensor=lambda k: (0.3 * k / 149, 0.0, 0.0))
    check = StillCheck(*tol)
    for f in creep:
        check.add(f)
    v = check.verdict()
    assert not v.still and v.largest_offset_m > 0.1 and v.describe().startswith("moving: "), v


def test_a_grid_mismatch_names_the_option_that_makes_it_fit(tmp_path):
    assert "--egomotion none" in GridGeometry.static_default().fit_hint()
    assert "--egomotion kiss-icp" in GridGeometry.moving_default().fit_hint()
    assert "--extent 30" in GridGeometry.centred(30.0, 0.2).fit_hint()
    pytest.importorskip("torch")
    from pathlib import Path

    from deeptracking.models import build_model
    from deeptracking.runcontrol import load_init

    ckpt = Path(__file__).resolve().parents[1] / "deeptracking" / "checkpoints" / "worlds_gru3dilconv_48.pt"
    if not ckpt.is_file():
        pytest.skip(f"{ckpt.name} absent")
    moving = GridGeometry.moving_default()  # a recording converted with the default egomotion on a sensor that moved
    with pytest.raises(ValueError, match="convert it with `--egomotion none`"):
        load_init(build_model("gru3dilconv_48", moving.shape), ckpt, "gru3dilconv_48", moving)


# ---------------------------------------------------------------- no silently wrong trajectory


def _room_log(path, n=60, starved=(), step_s=0.1):
    """A CARMEN log of a still laser in ROOM (181 beams over 180 deg); the ``starved`` scans keep 5 returns."""
    angles = np.radians(np.linspace(-90, 90, 181))
    rng = np.random.default_rng(1)
    lines = []
    for k in range(n):
        r = cast((0.0, 0.0, 0.0), angles) + rng.normal(0, 0.01, angles.size)
        if k in starved:
            r[5:] = 0.0  # no return
        t = 100.0 + step_s * k
        lines.append("FLASER 181 " + " ".join(f"{v:.3f}" for v in np.where(np.isfinite(r), r, 0.0)) + f" 0 0 0 0 0 0 {t:.3f} host {t:.3f}")
    path.write_text("\n".join(lines) + "\n")
    return path


def test_the_quality_rule_on_injected_failures():
    from trackcmp.odometry.quality import MAX_BAD_SHARE, assess
    from trackcmp.odometry.run import OdometryResult

    n = 100
    valid = np.ones(n, bool)
    valid[40:52] = False  # 12 % of the frames failed, in one stretch
    stats = [{"inlier_fraction": 0.95} for _ in range(n)]
    res = OdometryResult(times_s=0.1 * np.arange(n), poses=np.tile(np.eye(4), (n, 1, 1)), valid=valid, frame_stats=stats)
    q = assess(res)
    assert q.unreliable and "12.0 % of the frames are bad" in q.reasons[0] and q.where().startswith("frames 40-51 (4-5 s, 12 bad)")
    valid[46:52] = True  # 6 %: under the rule's share
    assert not assess(res).unreliable and MAX_BAD_SHARE == 0.10
    # A sparse keyframe log registered without wheels is unreliable whatever its frames say; a reference 2 m off too.
    res.times_s = 2.0 * np.arange(n)
    assert any("sparse keyframe log" in r for r in assess(res).reasons)
    res.times_s = 0.1 * np.arange(n)
    assert "ATE" in assess(res, {"against": "reference", "ate_m": 2.0}).reasons[0]


def test_odometry_warns_of_an_unreliable_trajectory_and_stop_exits_non_zero(tmp_path):
    from typer.testing import CliRunner

    from trackcmp.cli import app

    log = _room_log(tmp_path / "room.log", starved=range(20, 32))
    r = CliRunner().invoke(app, ["odometry", str(log), "--out", str(tmp_path / "o"), "--no-progress"])
    assert r.exit_code != 0 and "warning: this trajectory is unreliable: 20.0 % of the frames are bad" in r.output, r.output
    assert "frames 20-31" in r.output and (tmp_path / "o" / "quality.txt").is_file()
    q = np.loadtxt(tmp_path / "o" / "quality.txt")
    assert q.shape == (60, 5) and q[20:32, 3].all() and not q[:20, 3].any()
    r = CliRunner().invoke(app, ["odometry", str(log), "--out", str(tmp_path / "m"), "--no-progress", "--on-failure", "mark"])
    assert r.exit_code == 0 and "warning: this trajectory is unreliable" in r.output, r.output
    # The same log without the failures: no warning, and the still sensor said so.
    good = _room_log(tmp_path / "good.log")
    r = CliRunner().invoke(app, ["odometry", str(good), "--out", str(tmp_path / "g"), "--no-progress"])
    assert r.exit_code == 0 and "unreliable" not in r.output and "standing still: largest offset" in r.output, r.output


# ---------------------------------------------------------------- raw and corrected CARMEN logs


def test_a_raw_carmen_log_whose_laser_fields_agree_is_raw_where_it_has_odom_lines(tmp_path):
    """intel.clf writes its odometry into both pose fields of each FLASER: that the fields agree is no sign of
    a corrected log where there are ODOM lines; the name, or --carmen-log, decides otherwise."""
    from trackcmp.odometry.egomotion import Egomotion
    from trackcmp.readers import open_source
    from trackcmp.readers.carmen import CarmenReader

    flaser = "FLASER 3 1 2 3 {x} 0 0 {x} 0 0 {t} host {t}\n"
    log = ("ODOM 0 0 0 0 0 0 1.0 host 1.0\n" + flaser.format(x=0, t=1.0) + "ODOM 0.5 0 0 0 0 0 2.0 host 2.0\n"
           + flaser.format(x=0.5, t=2.0))
    for name in ("intel.clf", "lab.log"):
        (tmp_path / name).write_text(log)
        r = CarmenReader(tmp_path / name)
        assert r.has_odometry and not r.has_poses, name
        assert Egomotion("auto", r).method == "kiss-icp+odometry"
        assert r.describe()["log"] == {"kind": "raw", "why": "it has ODOM lines (raw wheel odometry)"}
    (tmp_path / "lab-corrected.log").write_text(log)
    assert CarmenReader(tmp_path / "lab-corrected.log").has_poses
    told = open_source(tmp_path / "lab.log", carmen_log="corrected")
    assert told.has_poses and not told.has_odometry
    with pytest.raises(ValueError, match="--carmen-log raw"):
        Egomotion("kiss-icp+odometry", told)
    # Without ODOM lines, fields that agree still mean a corrected log.
    (tmp_path / "bare.log").write_text(flaser.format(x=0, t=1.0) + flaser.format(x=0.5, t=2.0))
    assert CarmenReader(tmp_path / "bare.log").has_poses


def test_a_scan_stamped_late_does_not_push_the_time_base_of_the_scans_after_it(tmp_path):
    from trackcmp.readers.carmen import CarmenReader

    stamps = [0.0, 0.1, 0.2, 0.9, 0.4, 0.5, 0.6, 1.5, 1.6]  # the 4th scan stamped late, as intel.clf's now and then
    line = "FLASER 3 1 2 3 0 0 0 0 0 0 {t} host {t}\n"
    (tmp_path / "late.clf").write_text("ODOM 0 0 0 0 0 0 0.0 host 0.0\n" + "".join(line.format(t=t) for t in stamps))
    times = [f.time_s for f in CarmenReader(tmp_path / "late.clf")]
    assert np.all(np.diff(times) > 0)
    # The late one half-way between its neighbours, the rest at their own stamps.  Before: each scan after
    # the late one a whole nominal period (1 s) on, and the rest of the log pushed on with them (4.9, 5.9).
    np.testing.assert_allclose(times, [0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 1.5, 1.6])
    # Without a running clock (a corrected log's zero stamps) the nominal period as before.
    (tmp_path / "zero.log").write_text("".join(line.format(t=0) for _ in range(3)))
    np.testing.assert_allclose([f.time_s for f in CarmenReader(tmp_path / "zero.log")], [0.0, 1.0, 2.0])
