"""ROS1 (``.bag``) and ROS2 (folder with ``metadata.yaml``) bags through ``rosbags``.

Reads ``sensor_msgs/LaserScan`` (-> 2D scans) and ``sensor_msgs/PointCloud2`` (-> 3D clouds; a
per-point time field ``t``/``time``/``timestamp`` is kept for deskewing).  The topic is the user's
choice, or found automatically when the bag holds exactly one topic of a supported type.
Frame times are the messages' header stamps (the bag's receive time where a stamp is zero).
"""

from __future__ import annotations

from pathlib import Path
from typing import Iterator

import numpy as np

from .base import Frame, Reader, SourceError, clean_scan, finite_cloud

LASERSCAN = "sensor_msgs/msg/LaserScan"
POINTCLOUD2 = "sensor_msgs/msg/PointCloud2"
SUPPORTED = (LASERSCAN, POINTCLOUD2)
_PF_TYPES = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}
_INTENSITY = ("intensity", "i", "reflectivity", "reflectance")
_TIME = ("t", "time", "timestamp", "timestamps", "offset_time")


def is_bag(path: Path) -> bool:
    path = Path(path)
    return (path.is_file() and path.suffix in (".bag", ".db3", ".mcap")) or (path.is_dir() and (path / "metadata.yaml").is_file())


def pointcloud2_to_array(msg, where: str) -> tuple[np.ndarray, np.ndarray | None]:
    """(points (P, 4) float64 with possible NaN, per-point times or None) from a PointCloud2 message."""
    names, formats, offsets = [], [], []
    for f in msg.fields:
        code = _PF_TYPES.get(int(f.datatype))
        if code is None:
            raise SourceError(f"{where}: PointCloud2 field {f.name!r} has unknown datatype {f.datatype}")
        names.append(f.name)
        formats.append((">" if msg.is_bigendian else "<") + code + (f"({int(f.count)})" if int(f.count) > 1 else ""))
        offsets.append(int(f.offset))
    for axis in "xyz":
        if axis not in names:
            raise SourceError(f"{where}: PointCloud2 has no {axis!r} field (fields {names})")
    dtype = np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": int(msg.point_step)})
    data = np.asarray(msg.data, dtype=np.uint8)
    h, w, step, row = int(msg.height), int(msg.width), int(msg.point_step), int(msg.row_step)
    if data.size < h * row or row < w * step:
        raise SourceError(f"{where}: PointCloud2 data holds {data.size} bytes; {h} rows of {row} bytes expected")
    rows = data[: h * row].reshape(h, row)[:, : w * step]
    pts_struct = np.ascontiguousarray(rows).view(dtype).reshape(-1)
    pts = np.zeros((pts_struct.size, 4))
    for j, axis in enumerate("xyz"):
        pts[:, j] = pts_struct[axis]
    inten = next((n for n in _INTENSITY if n in names), None)
    if inten:
        pts[:, 3] = pts_struct[inten]
    tf = next((n for n in _TIME if n in names), None)
    times = pts_struct[tf].astype(np.float64) if tf else None
    return pts, times


def ros1_truncation_offset(path: Path) -> int | None:
    """Where a ROS1 bag's records stop being whole (a truncated file): the byte offset of the first
    incomplete record, or None (not a ROS1 bag file, or all its records are complete)."""
    import struct

    path = Path(path)
    if not path.is_file():
        return None
    size = path.stat().st_size
    with open(path, "rb") as fh:
        if fh.read(13) != b"#ROSBAG V2.0\n":
            return None
        pos = 13
        while pos < size:
            fh.seek(pos)
            head = fh.read(4)
            if len(head) < 4:
                return pos
            (hlen,) = struct.unpack("<I", head)
            if pos + 4 + hlen + 4 > size:
                return pos
            fh.seek(pos + 4 + hlen)
            (dlen,) = struct.unpack("<I", fh.read(4))
            end = pos + 8 + hlen + dlen
            if end > size:
                return pos
            pos = end
    return None


class RosbagReader(Reader):
    """Frames from one topic of a ROS1 or ROS2 bag.

    topic: the topic to read; None = the only LaserScan or PointCloud2 topic in the bag.
    max_range_m: cap for LaserScan ranges (default the message's ``range_max``).
    """

    name = "rosbag"

    def __init__(self, path, *, topic: str | None = None, max_range_m: float | None = None, max_frames: int | None = None):
        super().__init__(path, max_frames=max_frames)
        from rosbags.highlevel import AnyReader

        if not self.path.exists():
            raise SourceError(f"{self.path}: no such bag")
        try:
            with AnyReader([self.path]) as bag:
                topics = {t: (i.msgtype, i.msgcount) for t, i in bag.topics.items()}
                duration_s = (bag.end_time - bag.start_time) * 1e-9
        except Exception as e:  # rosbags raises its own error classes for unreadable bags
            from .compressed import damaged

            offset = ros1_truncation_offset(self.path)
            if offset is not None:
                raise damaged(self.path, "the ROS1 bag", offset, self.path.stat().st_size,
                              hint="its index is missing (`rosbag reindex` may recover the messages before the damage)") from None
            raise SourceError(f"{self.path}: cannot open the bag ({type(e).__name__}: {e})") from None
        listing = ", ".join(f"{t} ({m}, {c} messages)" for t, (m, c) in sorted(topics.items())) or "none"
        if topic is not None:
            if topic not in topics:
                raise SourceError(f"{self.path}: no topic {topic!r} in this bag; its topics are: {listing}")
            if topics[topic][0] not in SUPPORTED:
                raise SourceError(f"{self.path}: topic {topic!r} is {topics[topic][0]}, not LaserScan or PointCloud2; topics: {listing}")
        else:
            usable = [t for t, (m, _) in topics.items() if m in SUPPORTED]
            if len(usable) != 1:
                why = "no LaserScan or PointCloud2 topic" if not usable else f"{len(usable)} usable topics"
                raise SourceError(f"{self.path}: {why}; choose one with --topic. Topics: {listing}")
            topic = usable[0]
        self.topic = topic
        self.msgtype, self.count = topics[topic]
        self.kind = "scan" if self.msgtype == LASERSCAN else "cloud"
        # Nominal rate for the sequence's metadata; frame times themselves come from the messages.
        self.frame_rate_hz = (self.count - 1) / duration_s if self.count > 1 and duration_s > 0 else 10.0
        self.max_range_m = max_range_m
        if self.kind == "cloud":
            self.has_point_times = None  # known once the first message is read

    def __len__(self) -> int:
        return self._limit(self.count)

    def __iter__(self) -> Iterator[Frame]:
        from rosbags.highlevel import AnyReader

        with AnyReader([self.path]) as bag:
            conns = [c for c in bag.connections if c.topic == self.topic]
            for i, (conn, bag_ns, raw) in enumerate(bag.messages(connections=conns)):
                if i >= len(self):
                    return
                where = f"{self.path} {self.topic} message {i}"
                try:
                    msg = bag.deserialize(raw, conn.msgtype)
                except Exception as e:
                    raise SourceError(f"{where}: cannot decode the message ({type(e).__name__}: {e})") from None
                stamp = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
                t = stamp if stamp > 0 else bag_ns * 1e-9
                if self.kind == "scan":
                    n = len(msg.ranges)
                    angles = msg.angle_min + msg.angle_increment * np.arange(n)
                    cap = float(self.max_range_m or msg.range_max)
                    angles, ranges, nan = clean_scan(angles, np.asarray(msg.ranges), cap, where, min_range_m=float(msg.range_min))
                    yield Frame(index=i, time_s=t, angles_rad=angles, ranges_m=ranges, max_range_m=cap,
                                dropped_points=nan, source=where)
                else:
                    pts, times = pointcloud2_to_array(msg, where)
                    cloud, dropped, keep = finite_cloud(pts, where)
                    yield Frame(index=i, time_s=t, points=cloud, point_times_s=None if times is None else times[keep],
                                dropped_points=dropped, source=where)

    def describe(self) -> dict:
        return {**super().describe(), "topic": self.topic, "msgtype": self.msgtype, "messages": self.count}
