"""``trackcmp simulate intersection|driving --out SEQ``: seeded urban scenes with ground truth."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from ..errors import UserError, fail
from ..workflows.simulate import export_drive_detections, scenario_config, simulate_scenario, world_set, write_world_set
from .options import PROGRESS

_HELP_FRAMES = "Frames to simulate (default: 2400 = 5 min at 8 Hz for intersection, 3000 = 5 min at 10 Hz for driving)."


def _run(config_cls, fields: dict, noise_args, out: Path, raw: bool, overwrite: bool, progress: bool) -> None:
    try:
        said = simulate_scenario(scenario_config(config_cls, fields, *noise_args), out, raw=raw, overwrite=overwrite, progress=progress)
    except UserError as e:
        fail(e)
    typer.echo(said)


app = typer.Typer(help="Simulate an urban scene with ground truth into a sequence.", no_args_is_help=True)


@app.command("intersection")
def intersection(
    out: Path = typer.Option(..., "--out", help="Sequence to write (NAME.tcseq)."),
    frames: Optional[int] = typer.Option(None, "--frames", help=_HELP_FRAMES),
    seed: int = typer.Option(0, "--seed", help="Random seed: the same seed gives the same sequence."),
    noise_free: bool = typer.Option(False, "--noise-free", help="No range noise and no dropouts."),
    range_noise: Optional[float] = typer.Option(None, "--range-noise", help="Gaussian range noise sigma, metres (default 0.015)."),
    dropout: Optional[float] = typer.Option(None, "--dropout", help="Probability a beam returns nothing (default 0.005)."),
    pedestrian_rate: Optional[float] = typer.Option(None, "--pedestrian-rate", help="Pedestrian arrivals per second (default 0.5)."),
    car_rate: Optional[float] = typer.Option(None, "--car-rate", help="Car/bus arrivals per second per approach (default 0.08)."),
    raw: bool = typer.Option(False, "--raw", help="Also store the raw 2D scans."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace an existing sequence."),
    progress: bool = PROGRESS,
) -> None:
    """A static 270 deg 2D laser (Hokuyo UTM-30LX-like, 8 Hz) at a busy signalised crossing."""
    from ..simulate import IntersectionConfig

    fields = dict(frames=frames, seed=seed, pedestrian_rate_hz=pedestrian_rate, car_rate_hz=car_rate)
    _run(IntersectionConfig, fields, (noise_free, range_noise, dropout), out, raw, overwrite, progress)


@app.command("driving")
def driving(
    out: Path = typer.Option(..., "--out", help="Sequence to write (NAME.tcseq)."),
    frames: Optional[int] = typer.Option(None, "--frames", help=_HELP_FRAMES),
    seed: int = typer.Option(0, "--seed", help="Random seed: the same seed gives the same sequence."),
    noise_free: bool = typer.Option(False, "--noise-free", help="No range noise and no dropouts."),
    range_noise: Optional[float] = typer.Option(None, "--range-noise", help="Gaussian range noise sigma, metres (default 0.02)."),
    dropout: Optional[float] = typer.Option(None, "--dropout", help="Probability a ray returns nothing (default 0.01)."),
    rings: Optional[int] = typer.Option(None, "--rings", help="Lidar rings (default 32, -30.67..+10.67 deg)."),
    azimuths: Optional[int] = typer.Option(None, "--azimuths", help="Rays per ring per revolution (default 1024)."),
    speed: Optional[float] = typer.Option(None, "--speed", help="Ego's mean desired speed, m/s (default 12; about 8 m/s is driven on average)."),
    vehicles: Optional[int] = typer.Option(None, "--vehicles", help="Other vehicles kept within 120 m (default 25)."),
    pedestrians: Optional[int] = typer.Option(None, "--pedestrians", help="Pedestrians kept within 60 m (default 60)."),
    raw: bool = typer.Option(False, "--raw", help="Also store the raw 2D scans and 3D clouds (sensor frame, x y z intensity)."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace an existing sequence."),
    progress: bool = PROGRESS,
) -> None:
    """An ego vehicle with a 32-ring lidar (10 Hz) driving city streets; grids from the cloud's height band."""
    from ..simulate import DrivingConfig

    fields = dict(frames=frames, seed=seed, rings=rings, azimuths=azimuths, mean_speed_mps=speed,
                  vehicles=vehicles, pedestrians=pedestrians)
    _run(DrivingConfig, fields, (noise_free, range_noise, dropout), out, raw, overwrite, progress)


@app.command("worlds")
def worlds(
    out: Path = typer.Option(..., "--out", help="Sequence to write (NAME.tcseq)."),
    split: str = typer.Option("test", "--split", help="Seed range: test (default), val or train. No training run draws test worlds."),
    kind: str = typer.Option("static", "--kind", help="static (a static 2D laser, 101 x 101 cells of 0.2 m, 8 Hz) or driving (varied drives, 32-ring lidar, 91 x 91, 10 Hz)."),
    count: Optional[int] = typer.Option(None, "--worlds", help="Consecutive worlds from --first (default: static, the first world of each layout: crossing, T-junction, straight street, plaza; driving, 4 drives)."),
    first: int = typer.Option(0, "--first", help="Index of the first world within the seed range."),
    frames: int = typer.Option(200, "--frames", help="Frames per world; a multiple of the evaluation window (shown + blanked: 20 static, 10 driving by default) keeps every window inside one world."),
    ranges_spec: str = typer.Option(None, "--ranges", help="Static worlds drawn from other distributions: a JSON object of the WorldRanges fields to change, or a file holding one (as `trackcmp train --world-ranges`)."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace an existing sequence."),
    progress: bool = PROGRESS,
) -> None:
    """Varied worlds of one seed range, one after another: to score trackers on worlds no training run saw."""
    try:
        ranges, indices = world_set(split, kind, count, first, frames, ranges_spec)
        said = write_world_set(out, split, kind, indices, frames, ranges, overwrite=overwrite, progress=progress)
    except UserError as e:
        fail(e)
    typer.echo(said)


@app.command("detections")
def detections(
    sequence: Path = typer.Argument(..., help="A driving sequence made with --raw (its clouds and objects)."),
    out: Path = typer.Option(..., "--out", help="Folder for calib/, label_02/, detections/ and poses/ (KITTI layout)."),
    seed: int = typer.Option(0, "--seed", help="Seed of the detector's noise."),
    view: str = typer.Option("camera", "--view", help="camera (what the camera sees, as KITTI) or all (the whole round)."),
    position_std: float = typer.Option(0.25, "--position-std", help="Detected centre std per ground axis, metres."),
    detect_probability: float = typer.Option(0.9, "--detect-probability", help="Chance a visible object is detected."),
    false_positives: float = typer.Option(0.3, "--false-positives", help="False detections per frame (Poisson mean)."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace the files of an earlier export in --out (never other files there)."),
) -> None:
    """KITTI-format 3D detections (noisy boxes, misses, false positives), labels, calibration and true poses of a drive."""
    from ..simulate.detections import DetectorNoise

    try:
        noise = DetectorNoise(seed=seed, view=view, position_std_m=position_std, detect_probability=detect_probability,
                              false_positives_per_frame=false_positives)
        typer.echo(export_drive_detections(sequence, out, noise, overwrite=overwrite))
    except (OSError, ValueError, KeyError) as e:
        fail(e, "simulate detections")
