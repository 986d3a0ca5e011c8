"""``trackcmp grids`` as a function: a recording ray-traced into a sequence (:func:`grid_recording`), and
what it says after (:func:`finish_grids`: frames, rate, a sensor that stood still, frames whose egomotion
failed, the KITTI labels and annotated people attached, and why it stopped early where it did)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

from ..errors import UserError
from .sources import Echo, say, still_sensor


def grid_recording(source: Path, out: Path, grid, odometry, *, topic: str | None = None, odom_topic: str | None = None,
                   max_frames: int | None = None, max_range: float | None = None, static_if_still: bool = False,
                   overwrite: bool = False, keep_partial: bool = False, progress: bool = True):
    """Grid ``source`` into ``out`` with ``grid`` (:class:`trackcmp.gridding.GridConfig`) and ``odometry``
    (:class:`trackcmp.odometry.OdometryConfig`); with ``static_if_still`` (and automatic egomotion and extent) a
    sensor found standing still is gridded as a static one, the decision recorded.  Returns the gridding
    report (:func:`trackcmp.gridding.grid_source`'s); a bad recording raises OSError or ValueError."""
    from ..gridding import grid_source, standing_still
    from ..readers import open_source

    def reader():
        return open_source(source, topic=topic, max_frames=max_frames, max_range_m=max_range, odom_topic=odom_topic)

    recording, extra = reader(), {"command": "trackcmp grids"}
    still = static_if_still and grid.egomotion == "auto" and grid.extent_m is None and standing_still(recording, grid, odometry)
    if still:  # decided before gridding: one conversion, on the static grid
        grid = replace(grid, egomotion="none")
        extra["standing_still"] = {"requested": "auto", "found": still}
        recording = reader()
    return grid_source(recording, out, grid, odometry_config=odometry, progress=progress, overwrite=overwrite,
                       keep_partial=keep_partial, extra_provenance=extra)


def finish_grids(report, source, *, auto_grid: bool, labels=None, calib=None, people_topic: str | None = None,
                 people_radius_m: float = 0.25, echo: Echo = say) -> None:
    """Say how the gridding went (``report``: :func:`trackcmp.gridding.grid_source`'s), attach KITTI
    ``labels`` (with their ``calib``) and a bag's annotated people (``people_topic``, or its only people
    topic: :func:`trackcmp.people_labels.attach_people_if_present`) to the sequence written, and raise
    :class:`UserError` where the run stopped early or the labels do not fit.  ``auto_grid``: the egomotion and the grid were chosen
    automatically, so a sensor that stood still is told of the static grid that fits it."""
    if report.path is not None:
        echo(f"{report.frames} frames at {report.rate_hz:.1f} Hz (read {report.read_s:.2f} s, egomotion "
             f"{report.register_s:.2f} s, grids {report.grid_s:.2f} s) -> {report.path}")
    if report.path is not None and auto_grid and report.frames > 1:
        still = still_sensor(report.path)
        if still:
            echo(f"note: the sensor did not move ({still}); for a static sensor `trackcmp grids {source} --egomotion none` "
                 "gives the static grid, the one the static models run on")
    if report.invalid_frames:
        echo(f"{len(report.invalid_frames)} frames with failed or degenerate egomotion are marked in the provenance "
             f"(first: frame {report.invalid_frames[0][0]}: {report.invalid_frames[0][1]})")
    if labels is not None and report.path and not report.error:
        from ..kitti_labels import attach_kitti_labels

        try:
            done = attach_kitti_labels(report.path, labels, calib)
        except (OSError, ValueError) as e:
            raise UserError(f"{e} (the grids are kept, without labels, in {report.path})") from None
        echo(f"labels: {done['objects']} boxes on {done['frames']} frames, {done['dontcare']} DontCare regions ignored")
    if report.path and not report.error:
        from ..people_labels import attach_people_if_present

        try:
            done = attach_people_if_present(source, report.path, people_topic, people_radius_m)
        except (OSError, ValueError) as e:
            raise UserError(f"{e} (the grids are kept, without people, in {report.path})") from None
        if done:
            echo(f"people: {done['placed']} annotations of {done['people_topic']} on {done['frames_with_people']} frames "
                 f"({done['moving']} moving at 0.5 m/s or more), footprint {2 * people_radius_m:g} m")
    if report.error:
        kept = f"kept in {report.path}" if report.path else (
            "nothing written; --keep-partial keeps the frames before the damage" if report.source_damaged and report.frames
            else "nothing written")
        raise UserError(f"stopped after {report.frames} frames ({kept}): {report.error}")
