"""``open_source(path)``: pick the reader by what the path is."""

from __future__ import annotations

from pathlib import Path

from .base import Reader, SourceError
from .carmen import CarmenReader, open_text
from .kitti import KittiBinReader
from .pcd import PCDFolderReader
from .rosbag import RosbagReader, is_bag
from .sequence_reader import SequenceReader, is_sequence

READERS = ("kitti-bin", "pcd-folder", "rosbag", "carmen", "sequence")


def _looks_like_carmen(path: Path) -> bool:
    """True for a file with CARMEN lines; a damaged compressed file before any raises its one-line error."""
    from .compressed import DamagedSource

    try:
        with open_text(path) as fh:
            for _, line in zip(range(2000), fh):
                if line.split(" ", 1)[0] in ("FLASER", "RLASER", "ROBOTLASER1", "ODOM", "PARAM"):
                    return True
    except DamagedSource as e:
        if e.args and "the file is" in str(e):
            return False
        raise
    except (OSError, UnicodeDecodeError):
        return False
    return False


def recording_kind(path) -> str:
    """Which of :data:`READERS` reads ``path``, from its name and a look at its files (cheap: no
    recording is opened); FileNotFoundError or SourceError, naming it, for what no reader reads."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such file or folder")
    if is_sequence(path):
        return "sequence"
    if is_bag(path):
        return "rosbag"
    if path.is_dir():
        if any(path.glob("*.bin")) or any((path / "velodyne").glob("*.bin")) or any((path / "velodyne_points" / "data").glob("*.bin")):
            return "kitti-bin"
        if any(path.glob("*.pcd")):
            return "pcd-folder"
        raise SourceError(f"{path}: a folder without *.bin, *.pcd, meta.json (sequence) or metadata.yaml (ROS2 bag)")
    if _looks_like_carmen(path):
        return "carmen"
    raise SourceError(f"{path}: not a recognised recording (KITTI .bin folder, PCD folder, ROS bag, CARMEN log, trackcmp sequence)")


def open_source(path, topic: str | None = None, *, reader: str | None = None, max_frames: int | None = None,
                max_range_m: float | None = None, frame_rate_hz: float = 10.0, odom_topic: str | None = None,
                carmen_log: str = "auto") -> Reader:
    """A reader for ``path``:

    * a trackcmp sequence directory (``meta.json``) with stored clouds or scans -> :class:`SequenceReader`;
    * a ROS1 ``.bag`` file or a ROS2 bag directory (``metadata.yaml``) -> :class:`RosbagReader` (``topic``);
    * a folder of ``*.bin`` (or ``velodyne/*.bin``) -> :class:`KittiBinReader`;
    * a folder of ``*.pcd`` -> :class:`PCDFolderReader`;
    * a CARMEN log (``.log``, ``.log.gz``, ``.clf``, or any file with CARMEN lines) -> :class:`CarmenReader`.

    reader: force one of :data:`READERS` instead of guessing.
    max_range_m: scans: readings beyond are no return (bags: default the message's range_max; CARMEN: 50 m).
    frame_rate_hz: folder readers without a times file stamp frames at this rate.
    carmen_log: CARMEN logs: "raw" (the laser lines' pose and the ODOM lines are the wheels), "corrected" (the
        laser pose is the SLAM-corrected reference) or "auto" (:class:`~trackcmp.readers.carmen.CarmenReader`'s rule).
    odom_topic: ROS bags: the nav_msgs/Odometry topic (default: found automatically).
    """
    path = Path(path)
    if reader is None:
        reader = recording_kind(path)
    elif not path.exists():
        raise FileNotFoundError(f"{path}: no such file or folder")
    if topic is not None and reader != "rosbag":
        raise SourceError(f"{path}: --topic applies to ROS bags only; this is read as {reader}")
    if carmen_log != "auto" and reader != "carmen":
        raise SourceError(f"{path}: --carmen-log applies to CARMEN logs only; this is read as {reader}")
    if odom_topic is not None and reader != "rosbag":
        raise SourceError(f"{path}: --odom-topic applies to ROS bags only; this is read as {reader}")
    if reader == "sequence":
        return SequenceReader(path, max_range_m=max_range_m, max_frames=max_frames)
    if reader == "rosbag":
        return RosbagReader(path, topic=topic, max_range_m=max_range_m, max_frames=max_frames, odom_topic=odom_topic)
    if reader == "kitti-bin":
        return KittiBinReader(path, frame_rate_hz=frame_rate_hz, max_frames=max_frames)
    if reader == "pcd-folder":
        return PCDFolderReader(path, frame_rate_hz=frame_rate_hz, max_frames=max_frames)
    if reader == "carmen":
        poses = {"auto": "auto", "raw": "odometry", "corrected": "reference"}.get(carmen_log)
        if poses is None:
            raise ValueError(f"--carmen-log must be auto, raw or corrected; got {carmen_log!r}")
        return CarmenReader(path, max_range_m=max_range_m or 50.0, max_frames=max_frames, poses=poses)
    raise ValueError(f"unknown reader {reader!r}; choose one of {READERS}")
