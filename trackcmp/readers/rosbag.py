"""ROS1 (``.bag``) and ROS2 (folder with ``metadata.yaml``) bags through ``rosbags``.

Reads ``sensor_msgs/LaserScan`` (-> 2D scans) and ``sensor_msgs/PointCloud2`` (-> 3D clouds; a
per-point time field ``t``/``time``/``timestamp`` is kept for deskewing).  The topic is the user's
choice, or found automatically when the bag holds exactly one topic of a supported type.
Frame times are the messages' header stamps (the bag's receive time where a stamp is zero).

Odometry: a ``nav_msgs/Odometry`` topic (``odom_topic``, or found automatically: the only one, else
``/odom``) gives the robot's pose in its odometry frame; ``/tf`` and ``/tf_static`` give the chain from
the odometry message's child frame (``base_link``) to the scan's ``frame_id`` (the sensor mount).  Each
frame's ``odometry`` is then T_odom_sensor at the scan's stamp, every moving link interpolated (linear in
translation, slerp in rotation).  Without an Odometry topic, a ``/tf`` chain from a frame named ``odom``
to the scan's frame serves the same.  ROS bags carry no reference poses (``has_poses`` is False).
"""

from __future__ import annotations

from pathlib import Path
from typing import Iterator

import numpy as np

from .base import Frame, Reader, SourceError, clean_scan, finite_cloud

LASERSCAN = "sensor_msgs/msg/LaserScan"
POINTCLOUD2 = "sensor_msgs/msg/PointCloud2"
SUPPORTED = (LASERSCAN, POINTCLOUD2)
ODOMETRY = "nav_msgs/msg/Odometry"
TFMESSAGE = "tf2_msgs/msg/TFMessage"
_PF_TYPES = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}
_INTENSITY = ("intensity", "i", "reflectivity", "reflectance")
_TIME = ("t", "time", "timestamp", "timestamps", "offset_time")


def is_bag(path: Path) -> bool:
    path = Path(path)
    return (path.is_file() and path.suffix in (".bag", ".db3", ".mcap")) or (path.is_dir() and (path / "metadata.yaml").is_file())


def _messages(bag, connections, path, topic):
    """``bag.messages`` with a damaged file (a truncated or corrupt chunk) reported as a SourceError that
    says how far reading got, instead of the bag library's own exception."""
    it = bag.messages(connections=connections)
    i, last_ns = 0, None
    while True:
        try:
            conn, ns, raw = next(it)
        except StopIteration:
            return
        except Exception as e:
            after = f"after message {i - 1} (recorded at {last_ns * 1e-9:.3f} s)" if last_ns is not None else "before its first message"
            raise SourceError(f"{path}: the bag is damaged: reading {topic} failed {after} "
                              f"({type(e).__name__}: {e})") from None
        yield conn, ns, raw
        i, last_ns = i + 1, ns


#: No real range or coordinate is this far (metres) or this small and not zero: such a value is the
#: float32 reading of bytes that are not a float (a message overwritten in the middle of a bag).
_WILD_M, _TINY_M = 1e5, 1e-20


def _wild(values: np.ndarray) -> np.ndarray:
    """Finite values that no sensor measures (see :data:`_WILD_M`); NaN and inf are marks, not damage."""
    v = np.abs(values[np.isfinite(values)])
    return v[(v > _WILD_M) | ((v > 0) & (v < _TINY_M))]


def checked_laserscan(msg, where: str) -> np.ndarray:
    """The ranges (float64) of a LaserScan message whose declared fields agree with each other and whose
    values are ranges or marks (NaN, inf); SourceError naming the message where they do not: a message
    damaged in the middle of a bag otherwise decodes into garbage grids."""
    head = {k: float(getattr(msg, k)) for k in ("angle_min", "angle_max", "angle_increment", "range_min", "range_max")}
    bad = [k for k, v in head.items() if not np.isfinite(v)]
    if bad:
        raise SourceError(f"{where}: the message is damaged: {', '.join(bad)} not a number")
    if not (abs(head["angle_min"]) <= 2 * np.pi + 1e-3 and abs(head["angle_max"]) <= 2 * np.pi + 1e-3) or head["angle_increment"] == 0:
        raise SourceError(f"{where}: the message is damaged: angles from {head['angle_min']:.4g} to {head['angle_max']:.4g} "
                          f"by {head['angle_increment']:.4g} rad")
    n = len(msg.ranges)
    declared = (head["angle_max"] - head["angle_min"]) / head["angle_increment"] + 1
    if n > 1 and abs(declared - n) > 1.5:
        raise SourceError(f"{where}: the message is damaged: its angles give {declared:.0f} beams but it holds {n} ranges")
    if len(msg.intensities) not in (0, n):
        raise SourceError(f"{where}: the message is damaged: {len(msg.intensities)} intensities for {n} ranges")
    with np.errstate(all="ignore"):
        ranges = np.asarray(msg.ranges, dtype=np.float32).astype(np.float64)
    wild = _wild(ranges)
    if wild.size:
        raise SourceError(f"{where}: the message is damaged: {wild.size} of its {n} ranges are no distance (e.g. {wild[0]:.3g} m)")
    return ranges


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
    if data.size != h * row or row < w * step:  # the declared sizes must agree with the data itself
        raise SourceError(f"{where}: PointCloud2 data holds {data.size} bytes; {h} rows of {row} bytes expected")
    if any(o + np.dtype(f).itemsize > step for o, f in zip(offsets, formats)):
        raise SourceError(f"{where}: PointCloud2 fields reach past its point_step of {step} bytes")
    rows = data[: h * row].reshape(h, row)[:, : w * step]
    pts_struct = np.ascontiguousarray(rows).view(dtype).reshape(-1)
    pts = np.zeros((pts_struct.size, 4))
    for j, axis in enumerate("xyz"):
        pts[:, j] = pts_struct[axis]
    wild = _wild(pts[:, :3])
    if wild.size:
        raise SourceError(f"{where}: the message is damaged: {wild.size} point coordinates are no distance (e.g. {wild[0]:.3g} m)")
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


def _ros1_fields(header: bytes) -> dict[bytes, bytes]:
    """A ROS1 record header: ``len name=value`` fields."""
    import struct

    fields, i = {}, 0
    while i + 4 <= len(header):
        (n,) = struct.unpack_from("<I", header, i)
        name, _, value = header[i + 4 : i + 4 + n].partition(b"=")
        fields[name] = value
        i += 4 + n
    return fields


class SalvagedBag:
    """The whole messages of a truncated ROS1 bag, read record by record from its start: its index,
    at the end, went with the end.  What ``rosbag reindex`` would recover, so that the frames before
    the damage can be kept (``--keep-partial``); ``damage_offset`` is the byte where the first
    incomplete record starts (inside a chunk: the message cut short, not the chunk's start).

    It offers the part of rosbags' ``AnyReader`` that :class:`RosbagReader` uses (``connections``,
    ``topics``, ``messages``, ``deserialize``, the times, a context manager).  Chunks stored with no
    compression or bz2 are read; an lz4 chunk ends the salvage at its start.
    """

    def __init__(self, path):
        import struct
        from types import SimpleNamespace

        from rosbags.typesys import Stores, get_typestore

        self.path = Path(path)
        self._store = get_typestore(Stores.ROS1_NOETIC)
        self._conns: dict[int, SimpleNamespace] = {}
        self._messages: list[tuple[int, int, bytes]] = []
        data = self.path.read_bytes()
        self.damage_offset = None
        pos = 13
        while pos < len(data) and self.damage_offset is None:
            end, op, fields, body = self._record(data, pos, struct, partial=True)
            if op == 0x05:  # a chunk, perhaps cut short: its records, decompressed as far as they go
                start = (end if end is not None else len(data)) - len(body)  # where the chunk's data begins
                compression = fields.get(b"compression", b"none")
                inner, complete = self._chunk(compression, body)
                stop = self._walk(inner, struct)
                if end is None or stop is not None or not complete:
                    # uncompressed, the damage is where the records stop; compressed, at the chunk
                    self.damage_offset = start + stop if (compression == b"none" and stop is not None) else pos
            elif end is None:
                self.damage_offset = pos
            else:
                self._take(op, fields, body, struct)
            pos = end if end is not None else len(data)
        self.connections = list(self._conns.values())
        times = [ns for _, ns, _ in self._messages]
        self.start_time, self.end_time = (min(times), max(times)) if times else (0, 0)
        counts: dict[int, int] = {}
        for cid, _, _ in self._messages:
            counts[cid] = counts.get(cid, 0) + 1
        self.topics = {}
        for c in self.connections:
            t = self.topics.setdefault(c.topic, SimpleNamespace(msgtype=c.msgtype, msgcount=0))
            t.msgcount += counts.get(c.id, 0)

    @staticmethod
    def _record(data: bytes, pos: int, struct, partial: bool = False):
        """(end, op, header fields, data) of the record at ``pos``; end None where it is incomplete
        (then, with ``partial`` and a whole header, the data there is; else nothing)."""
        nothing = None, None, {}, b""
        if pos + 4 > len(data):
            return nothing
        (hlen,) = struct.unpack_from("<I", data, pos)
        if pos + 8 + hlen > len(data):
            return nothing
        (dlen,) = struct.unpack_from("<I", data, pos + 4 + hlen)
        fields = _ros1_fields(data[pos + 4 : pos + 4 + hlen])
        op = fields.get(b"op", b"\0")[0]
        end = pos + 8 + hlen + dlen
        if end > len(data):
            return (None, op, fields, data[pos + 8 + hlen :]) if partial else nothing
        return end, op, fields, data[pos + 8 + hlen : end]

    @staticmethod
    def _chunk(compression: bytes, body: bytes) -> tuple[bytes, bool]:
        """(the chunk's records' bytes, whether they are all there)."""
        if compression == b"none":
            return body, True
        if compression == b"bz2":
            import bz2

            d = bz2.BZ2Decompressor()
            try:
                return d.decompress(body), d.eof
            except (OSError, ValueError):
                return b"", False
        return b"", False

    def _walk(self, chunk: bytes, struct) -> int | None:
        """Take the records of a chunk; the offset in it of the first incomplete one, or None."""
        pos = 0
        while pos < len(chunk):
            end, op, fields, body = self._record(chunk, pos, struct)
            if end is None:
                return pos
            self._take(op, fields, body, struct)
            pos = end
        return None

    def _take(self, op: int, fields: dict, body: bytes, struct) -> None:
        from types import SimpleNamespace

        if op == 0x07:  # a connection: its topic and type
            cid = struct.unpack("<I", fields[b"conn"])[0]
            info = _ros1_fields(body)
            kind = info.get(b"type", b"").decode(errors="replace")
            pkg, _, name = kind.partition("/")
            self._conns.setdefault(cid, SimpleNamespace(id=cid, topic=fields.get(b"topic", b"").decode(errors="replace"),
                                                        msgtype=f"{pkg}/msg/{name}"))
        elif op == 0x02:  # a message
            cid = struct.unpack("<I", fields[b"conn"])[0]
            sec, nsec = struct.unpack("<II", fields[b"time"])
            self._messages.append((cid, sec * 1_000_000_000 + nsec, body))

    def messages(self, connections=()):
        wanted = {c.id for c in connections}
        for cid, ns, raw in self._messages:
            if cid in wanted and cid in self._conns:
                yield self._conns[cid], ns, raw

    def deserialize(self, raw: bytes, msgtype: str):
        return self._store.deserialize_ros1(raw, msgtype)

    def __enter__(self) -> "SalvagedBag":
        return self

    def __exit__(self, *exc) -> None:
        pass


def _frame_id(name: str) -> str:
    return str(name).lstrip("/")


def _transform(translation, rotation) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    T = np.eye(4)
    q = np.array([rotation.x, rotation.y, rotation.z, rotation.w], float)
    T[:3, :3] = Rotation.from_quat(q / max(np.linalg.norm(q), 1e-12)).as_matrix()
    T[:3, 3] = [translation.x, translation.y, translation.z]
    return T


class TransformBuffer:
    """Static and time-stamped transforms T_parent_child, looked up along a chain at any time.

    tolerance_s: a moving link is held at its first/last transform up to this far outside its stamps.
    """

    def __init__(self, tolerance_s: float = 0.2):
        self.static: dict[str, tuple[str, np.ndarray]] = {}
        self.dynamic: dict[str, tuple[str, list, list]] = {}
        self.tolerance_s = tolerance_s

    def add(self, parent: str, child: str, t: float, T: np.ndarray, static: bool = False) -> None:
        parent, child = _frame_id(parent), _frame_id(child)
        if static:
            self.static[child] = (parent, T)
            return
        entry = self.dynamic.setdefault(child, (parent, [], []))
        entry[1].append(t)
        entry[2].append(T)

    def drop(self, child: str) -> None:
        self.dynamic.pop(_frame_id(child), None)

    def finalize(self) -> None:
        for child, (parent, ts, Ts) in list(self.dynamic.items()):
            order = np.argsort(ts, kind="stable")
            self.dynamic[child] = (parent, np.asarray(ts, float)[order], np.asarray(Ts, float)[order])

    def parent(self, child: str) -> str | None:
        child = _frame_id(child)
        if child in self.dynamic:
            return self.dynamic[child][0]
        if child in self.static:
            return self.static[child][0]
        return None

    def chain(self, target: str, source: str) -> list[str] | None:
        """Frames from ``source`` up to ``target`` (inclusive), or None where they do not connect."""
        f, out = _frame_id(source), [_frame_id(source)]
        target = _frame_id(target)
        while f != target:
            f = self.parent(f)
            if f is None or f in out or len(out) > 64:
                return None
            out.append(f)
        return out

    def _edge(self, child: str, t: float) -> np.ndarray | None:
        from scipy.spatial.transform import Rotation, Slerp

        if child in self.dynamic:
            _, ts, Ts = self.dynamic[child]
            if t < ts[0] - self.tolerance_s or t > ts[-1] + self.tolerance_s:
                return None
            if t <= ts[0] or len(ts) == 1:
                return Ts[0]
            if t >= ts[-1]:
                return Ts[-1]
            j = int(np.searchsorted(ts, t))
            u = (t - ts[j - 1]) / (ts[j] - ts[j - 1]) if ts[j] > ts[j - 1] else 0.0
            T = np.eye(4)
            T[:3, 3] = (1 - u) * Ts[j - 1][:3, 3] + u * Ts[j][:3, 3]
            T[:3, :3] = Slerp([0.0, 1.0], Rotation.from_matrix(Ts[j - 1 : j + 1, :3, :3]))([u]).as_matrix()[0]
            return T
        return self.static[child][1]

    def lookup(self, target: str, source: str, t: float) -> np.ndarray | None:
        """T_target_source at time ``t`` (4x4), or None (frames not connected, or ``t`` outside a moving link's stamps)."""
        frames = self.chain(target, source)
        if frames is None:
            return None
        T = np.eye(4)
        for child in frames[:-1]:  # source ... up to the child of target
            E = self._edge(child, t)
            if E is None:
                return None
            T = E @ T
        return T


class RosbagReader(Reader):
    """Frames from one topic of a ROS1 or ROS2 bag.

    topic: the topic to read; None = the only LaserScan or PointCloud2 topic in the bag.
    max_range_m: cap for LaserScan ranges (default the message's ``range_max``).
    odom_topic: the nav_msgs/Odometry topic (None: the only one, else ``/odom``; see the module docstring).
    """

    name = "rosbag"

    def __init__(self, path, *, topic: str | None = None, max_range_m: float | None = None, max_frames: int | None = None,
                 odom_topic: str | None = None):
        super().__init__(path, max_frames=max_frames)
        from rosbags.highlevel import AnyReader

        if not self.path.exists():
            raise SourceError(f"{self.path}: no such bag")
        self._salvage: SalvagedBag | None = None
        self._damage: SourceError | None = None  # raised after the salvaged frames of a truncated bag
        try:
            with AnyReader([self.path]) as bag:
                topics = {t: (i.msgtype, i.msgcount) for t, i in bag.topics.items()}
                duration_s = (bag.end_time - bag.start_time) * 1e-9
        except Exception as e:  # rosbags raises its own error classes for unreadable bags
            from .compressed import damaged

            if ros1_truncation_offset(self.path) is None:
                raise SourceError(f"{self.path}: cannot open the bag ({type(e).__name__}: {e})") from None
            # A truncated ROS1 bag: its index went with its end; its whole messages are read from the start.
            salvage = SalvagedBag(self.path)
            n = sum(t.msgcount for t in salvage.topics.values())
            self._damage = damaged(self.path, "the ROS1 bag", salvage.damage_offset, self.path.stat().st_size,
                                   hint=f"its index is missing; {n} whole messages before that byte were read" if n else
                                   "its index is missing and no whole message comes before that byte")
            if n == 0:
                raise self._damage from None
            self._salvage = salvage
            topics = {t: (i.msgtype, i.msgcount) for t, i in salvage.topics.items()}
            duration_s = (salvage.end_time - salvage.start_time) * 1e-9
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
        self.odom_topic = None
        self.odometry_frame: str | None = None
        self.sensor_frame: str | None = None
        self.sensor_mount: np.ndarray | None = None
        self.odometry_note = ""
        self.tf = TransformBuffer()
        self._find_odometry(topics, odom_topic, listing)

    def _find_odometry(self, topics: dict, odom_topic: str | None, listing: str) -> None:
        """Read the odometry topic and /tf, /tf_static once; decide whether frames get odometry."""
        odoms = [t for t, (m, _) in topics.items() if m == ODOMETRY]
        if odom_topic is not None:
            if odom_topic not in topics or topics[odom_topic][0] != ODOMETRY:
                raise SourceError(f"{self.path}: no nav_msgs/Odometry topic {odom_topic!r}; topics: {listing}")
            chosen = odom_topic
        elif len(odoms) == 1:
            chosen = odoms[0]
        elif "/odom" in odoms:
            chosen = "/odom"
        else:
            chosen = None
            if odoms:
                self.odometry_note = f"it has {len(odoms)} Odometry topics ({', '.join(sorted(odoms))}); choose one with --odom-topic"
        tf_topics = [t for t, (m, _) in topics.items() if m == TFMESSAGE]
        odom_edge = None
        odom_samples: list = []
        try:
            with self._open() as bag:
                conns = [c for c in bag.connections if c.topic in tf_topics or c.topic == chosen]
                # (rosbags reads every connection when given none: a bag without odometry or TF skips the loop)
                for conn, bag_ns, raw in bag.messages(connections=conns) if conns else ():
                    msg = bag.deserialize(raw, conn.msgtype)
                    if conn.msgtype == ODOMETRY:
                        t = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec or bag_ns * 1e-9
                        odom_edge = (_frame_id(msg.header.frame_id), _frame_id(msg.child_frame_id))
                        odom_samples.append((t, _transform(msg.pose.pose.position, msg.pose.pose.orientation)))
                        continue
                    static = conn.topic.endswith("tf_static")
                    for tr in msg.transforms:
                        t = tr.header.stamp.sec + 1e-9 * tr.header.stamp.nanosec or bag_ns * 1e-9
                        self.tf.add(tr.header.frame_id, tr.child_frame_id, t, _transform(tr.transform.translation, tr.transform.rotation), static)
                scan_conns = [c for c in bag.connections if c.topic == self.topic]
                for conn, _, raw in bag.messages(connections=scan_conns):
                    self.sensor_frame = _frame_id(bag.deserialize(raw, conn.msgtype).header.frame_id)
                    break
        except SourceError:
            raise
        except Exception as e:
            self.odometry_note = f"its odometry/TF messages cannot be read ({type(e).__name__}: {e})"
            return
        if odom_edge is not None:
            # /tf may carry the same link too (published from the same odometry): the Odometry topic wins.
            self.tf.drop(odom_edge[1])
            for t, T in odom_samples:
                self.tf.add(*odom_edge, t, T)
        self.tf.finalize()
        if chosen is not None:
            self.odom_topic = chosen
            self.odometry_frame = odom_edge[0] if odom_edge else None
        elif "odom" in self.tf.dynamic or any(p == "odom" for p, *_ in self.tf.dynamic.values()):
            self.odometry_frame = "odom"
        if self.odometry_frame is None:
            self.odometry_note = self.odometry_note or "it has no nav_msgs/Odometry topic and no /tf from an 'odom' frame"
            return
        if not self.sensor_frame or self.tf.chain(self.odometry_frame, self.sensor_frame) is None:
            self.odometry_note = (f"its odometry frame {self.odometry_frame!r} does not connect to the scan's frame "
                                  f"{self.sensor_frame!r} through /tf and /tf_static")
            return
        self.has_odometry = True
        base = odom_edge[1] if odom_edge else None
        if base and self.tf.chain(base, self.sensor_frame) is not None:
            ts = [v[1][0] for v in self.tf.dynamic.values()]
            self.sensor_mount = self.tf.lookup(base, self.sensor_frame, float(min(ts)) if ts else 0.0)

    def __len__(self) -> int:
        return self._limit(self.count)

    def _open(self):
        """The bag, opened: by rosbags, or for a truncated ROS1 bag its salvaged whole messages."""
        if self._salvage is not None:
            return self._salvage
        from rosbags.highlevel import AnyReader

        return AnyReader([self.path])

    def __iter__(self) -> Iterator[Frame]:
        with self._open() as bag:
            conns = [c for c in bag.connections if c.topic == self.topic]
            for i, (conn, bag_ns, raw) in enumerate(_messages(bag, conns, self.path, self.topic)):
                if i >= len(self):
                    return
                where = f"{self.path} {self.topic} message {i} (recorded at {bag_ns * 1e-9:.3f} s)"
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
                    angles, ranges, nan = clean_scan(angles, checked_laserscan(msg, where), cap, where, min_range_m=float(msg.range_min))
                    yield Frame(index=i, time_s=t, angles_rad=angles, ranges_m=ranges, max_range_m=cap,
                                odometry=self._odometry_at(t), dropped_points=nan, source=where)
                else:
                    pts, times = pointcloud2_to_array(msg, where)
                    cloud, dropped, keep = finite_cloud(pts, where)
                    yield Frame(index=i, time_s=t, points=cloud, point_times_s=None if times is None else times[keep],
                                odometry=self._odometry_at(t), dropped_points=dropped, source=where)
        if self._damage is not None:  # every whole message of a truncated bag was read: now the damage
            raise self._damage

    def _odometry_at(self, t: float) -> np.ndarray | None:
        if not self.has_odometry:
            return None
        return self.tf.lookup(self.odometry_frame, self.sensor_frame, t)

    def describe(self) -> dict:
        return {**super().describe(), "topic": self.topic, "msgtype": self.msgtype, "messages": self.count,
                "reference_poses": None,
                "odometry": ({"kind": "odometry", "topic": self.odom_topic, "frame": self.odometry_frame, "sensor_frame": self.sensor_frame,
                              "sensor_mount": None if self.sensor_mount is None else np.round(self.sensor_mount, 6).tolist()}
                             if self.has_odometry else {"kind": None, "why_none": self.odometry_note})}
