"""After ``trackcmp grids`` has gridded a recording: what it says about the run (frames, rate, a
sensor that stood still, frames whose egomotion failed), the KITTI labels attached, and why it
stopped early where it did."""

from __future__ import annotations

from ..errors import UserError
from .sources import Echo, say, still_sensor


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
