"""Annotated people in a ROS bag, attached to its sequence as moving truth.

leg_tracker's benchmark bags (Leigh et al. 2015) carry hand-annotated people as
``leg_tracker/msg/Person`` messages (``geometry_msgs/Pose pose``, ``uint32 id``; no header) on a topic
such as ``/ground_truth_people_tracks``, one message per person per annotated scan, or as
``leg_tracker/msg/PersonArray`` (a header and ``Person[] people``).  Positions are in the laser's frame
(the scan's ``frame_id``) at the message's receive time, which is on the recording machine's clock: the
scans' header stamps may be on another (130 s ahead in ``person_following_outdoor_1.bag``), so receive
times are carried onto the scans' clock by the scan topic's median offset, stamp minus receive time.

``trackcmp grids BAG --people-topic T`` (or, found automatically, the bag's only Person topic) grids
the recording as usual and rewrites the sequence with, for every frame,

* **objects** (OBJECT_DTYPE, class ``pedestrian``): each annotation received within half a frame
  period of the scan, brought into the world with the frame's pose; a footprint of a square of side
  2 x ``radius_m`` (default :data:`DEFAULT_PERSON_RADIUS_M` = 0.25 m, a person's shoulders); a
  ground velocity from the same id's annotations within a quarter second either side (the
  displacement in the world frame over the time between the first and last of them, so that
  annotation jitter is not read as walking; unknown (NaN) for an id seen once);
* **visible-surface truth**: each footprint ray-traced alone, as for KITTI boxes
  (:func:`trackcmp.kitti_labels.surface_labels`),

so that a real recording gets the moving-object F1 (``metrics["moving"]``).  Annotators mark the
people they see: a person who is never annotated counts as free space in the moving score's negatives.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from . import se2
from .sequence import OBJECT_CLASSES, OBJECT_DTYPE, Sequence

PERSON = "leg_tracker/msg/Person"
PERSON_ARRAY = "leg_tracker/msg/PersonArray"
PEOPLE_TYPES = (PERSON, PERSON_ARRAY)
#: A person's footprint: a square of side twice this, metres.
DEFAULT_PERSON_RADIUS_M = 0.25
#: An id whose annotations are further apart in time than this has no velocity across the gap, seconds.
MAX_VELOCITY_GAP_S = 1.0
#: A velocity is the displacement over the annotations within this time around each one, seconds.
VELOCITY_BASELINE_S = 0.5

ANNOTATION_DTYPE = np.dtype([("t", np.float64), ("id", np.int64), ("x", np.float64), ("y", np.float64)])


class PeopleError(ValueError):
    """A people topic that cannot be read or does not fit the recording."""


def people_topics(bag_path) -> list[str]:
    """Topics of ``bag_path`` that carry leg_tracker people annotations."""
    from rosbags.highlevel import AnyReader

    with AnyReader([Path(bag_path)]) as bag:
        return sorted(t for t, i in bag.topics.items() if i.msgtype in PEOPLE_TYPES)


def stamp_offset(bag_path, scan_topic: str, messages: int = 200) -> float:
    """Median of header stamp minus receive time (s) over the first ``messages`` of ``scan_topic``: what
    carries a receive time onto the scans' clock (0 where the stamps are zero)."""
    from rosbags.highlevel import AnyReader

    d = []
    with AnyReader([Path(bag_path)]) as bag:
        conns = [c for c in bag.connections if c.topic == scan_topic]
        for i, (conn, ns, raw) in enumerate(bag.messages(connections=conns)):
            if i >= messages:
                break
            st = bag.deserialize(raw, conn.msgtype).header.stamp
            if st.sec or st.nanosec:
                d.append(st.sec + 1e-9 * st.nanosec - ns * 1e-9)
    return float(np.median(d)) if d else 0.0


def read_annotations(bag_path, topic: str, receive_offset_s: float = 0.0) -> np.ndarray:
    """Every annotation on ``topic``: (t seconds, id, x, y metres in the laser frame), sorted by time.

    receive_offset_s: added to the receive time of messages without a header (:func:`stamp_offset`)."""
    from rosbags.highlevel import AnyReader

    rows = []
    with AnyReader([Path(bag_path)]) as bag:
        conns = [c for c in bag.connections if c.topic == topic]
        if not conns:
            raise PeopleError(f"{bag_path}: no topic {topic!r}; people topics here: {', '.join(people_topics(bag_path)) or 'none'}")
        if conns[0].msgtype not in PEOPLE_TYPES:
            raise PeopleError(f"{bag_path}: topic {topic!r} is {conns[0].msgtype}, not {' or '.join(PEOPLE_TYPES)}")
        for i, (conn, ns, raw) in enumerate(bag.messages(connections=conns)):
            try:
                msg = bag.deserialize(raw, conn.msgtype)
            except Exception as e:
                raise PeopleError(f"{bag_path} {topic} message {i}: cannot decode it ({type(e).__name__}: {e})") from None
            t = ns * 1e-9 + receive_offset_s
            if conn.msgtype == PERSON_ARRAY:
                stamp = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
                t = stamp if stamp > 0 else t
            for p in (msg.people if conn.msgtype == PERSON_ARRAY else [msg]):
                rows.append((t, int(p.id), float(p.pose.position.x), float(p.pose.position.y)))
    out = np.array(rows, ANNOTATION_DTYPE) if rows else np.zeros(0, ANNOTATION_DTYPE)
    bad = ~(np.isfinite(out["x"]) & np.isfinite(out["y"]))
    return out[~bad][np.argsort(out["t"][~bad], kind="stable")]


def annotation_velocities(world: np.ndarray, t: np.ndarray, ids: np.ndarray, baseline_s: float = VELOCITY_BASELINE_S) -> np.ndarray:
    """(N, 2) ground velocity (m/s) of each annotation from the same id's annotations within
    ``baseline_s / 2`` before and after it (world positions (N, 2), times (N,) s): the displacement
    between the first and the last of them over their time apart, so that a hand annotation's jitter
    of a few centimetres is not read as walking; NaN where the id has no other annotation within
    that reach, and never across a gap of more than :data:`MAX_VELOCITY_GAP_S`."""
    n = len(t)
    vel = np.full((n, 2), np.nan)
    if n == 0:
        return vel
    order = np.lexsort((t, ids))
    so, ts, ws = ids[order], np.asarray(t, np.float64)[order], np.asarray(world, np.float64)[order]
    segment = np.cumsum(np.r_[True, (so[1:] != so[:-1]) | (np.diff(ts) > MAX_VELOCITY_GAP_S)])
    # one increasing key over every segment, segments further apart than any reach
    span = float(ts.max() - ts.min()) + 2.0 * baseline_s + 1.0
    key = segment * span + (ts - ts.min())
    lo = np.searchsorted(key, key - 0.5 * baseline_s, side="left")
    hi = np.searchsorted(key, key + 0.5 * baseline_s, side="right") - 1
    dt = ts[hi] - ts[lo]
    ok = dt > 0
    v = np.full((n, 2), np.nan)
    v[ok] = (ws[hi[ok]] - ws[lo[ok]]) / dt[ok, None]
    vel[order] = v
    return vel


def people_objects(annotations: np.ndarray, times: np.ndarray, poses: np.ndarray, frame_rate_hz: float,
                   radius_m: float = DEFAULT_PERSON_RADIUS_M) -> list[np.ndarray]:
    """OBJECT_DTYPE objects (world frame) of every frame: the annotations received within half a frame
    period of the frame's time (the nearest frame of each), placed with that frame's pose."""
    if not (np.isfinite(radius_m) and radius_m > 0):
        raise PeopleError(f"the person radius must be a positive number of metres; got {radius_m}")
    times = np.asarray(times, np.float64)
    n = len(times)
    out = [np.zeros(0, OBJECT_DTYPE) for _ in range(n)]
    if len(annotations) == 0 or n == 0:
        return out
    half = 0.5 / float(frame_rate_hz)
    j = np.clip(np.searchsorted(times, annotations["t"]), 1, max(n - 1, 1))
    frame = np.where(np.abs(times[j - 1] - annotations["t"]) <= np.abs(times[np.minimum(j, n - 1)] - annotations["t"]), j - 1, j)
    frame = np.minimum(frame, n - 1)
    keep = np.abs(times[frame] - annotations["t"]) <= half
    a, frame = annotations[keep], frame[keep]
    if len(a) == 0:
        return out
    world = se2.compose(np.asarray(poses, np.float64)[frame], np.column_stack([a["x"], a["y"], np.zeros(len(a))]))[:, :2]
    vel = annotation_velocities(world, a["t"], a["id"])
    rec = np.zeros(len(a), OBJECT_DTYPE)
    rec["id"], rec["cls"] = a["id"], OBJECT_CLASSES.index("pedestrian")
    rec["x"], rec["y"] = world[:, 0], world[:, 1]
    rec["vx"], rec["vy"] = vel[:, 0], vel[:, 1]
    heading = np.arctan2(vel[:, 1], vel[:, 0])
    rec["yaw"] = np.where(np.isfinite(heading), heading, 0.0)
    rec["length"] = rec["width"] = 2.0 * radius_m
    order = np.argsort(frame, kind="stable")
    starts = np.searchsorted(frame[order], np.arange(n + 1))
    for f in range(n):
        out[f] = rec[order[starts[f] : starts[f + 1]]]
    return out


def attach_people(sequence_path, bag_path, topic: str | None = None, radius_m: float = DEFAULT_PERSON_RADIUS_M,
                  scan_topic: str | None = None) -> dict:
    """Rewrite the sequence at ``sequence_path`` (atomically, in place) with the bag's annotated people.

    topic: the people topic; None = the bag's only one.  scan_topic: the topic the sequence was gridded
    from (its clock is the frames'); None = the one its provenance names.  Returns a summary (topic, annotations read,
    placed on frames, frames with people, people moving at least 0.5 m/s).  Raises PeopleError before
    anything is written where the topic is missing or no annotation falls on a frame.
    """
    from .kitti_labels import rewrite_with_objects

    if topic is None:
        found = people_topics(bag_path)
        if len(found) != 1:
            raise PeopleError(f"{bag_path}: {len(found)} people topics ({', '.join(found) or 'none'}); choose one with --people-topic")
        topic = found[0]
    seq = Sequence(Path(sequence_path))
    scan_topic = scan_topic or _gridded_topic(seq)
    offset = stamp_offset(bag_path, scan_topic) if scan_topic else 0.0
    ann = read_annotations(bag_path, topic, offset)
    objects = people_objects(ann, np.asarray(seq.times), np.asarray(seq.poses), seq.frame_rate_hz, radius_m)
    placed = int(sum(len(o) for o in objects))
    if len(ann) and not placed:
        raise PeopleError(f"{bag_path}: none of the {len(ann)} annotations on {topic} lies within half a frame of a scan "
                          f"(annotations {ann['t'][0]:.3f}..{ann['t'][-1]:.3f} s, scans {float(seq.times[0]):.3f}.."
                          f"{float(seq.times[-1]):.3f} s): they do not belong to this recording")
    listed = np.concatenate(objects) if placed else np.zeros(0, OBJECT_DTYPE)
    with np.errstate(invalid="ignore"):
        moving = int(np.sum(np.hypot(listed["vx"], listed["vy"]) >= 0.5))
    info = {"people_topic": topic, "bag": str(bag_path), "receive_to_stamp_s": offset, "person_radius_m": float(radius_m), "classes": list(OBJECT_CLASSES),
            "annotations": int(len(ann)), "placed": placed, "moving": moving}
    rewrite_with_objects(seq, objects, OBJECT_CLASSES, info)
    return {**info, "frames_with_people": int(sum(1 for o in objects if len(o)))}


def _gridded_topic(seq: Sequence) -> str | None:
    """The bag topic a sequence was gridded from, as its provenance records it."""
    prov = seq.provenance if isinstance(seq.provenance, dict) else {}
    source = prov.get("source") if isinstance(prov.get("source"), dict) else {}
    return source.get("topic") or prov.get("topic")


def attach_people_if_present(source, sequence_path, topic: str | None = None, radius_m: float = DEFAULT_PERSON_RADIUS_M) -> dict | None:
    """``trackcmp grids``' step: attach the annotated people of a bag ``source`` to the sequence it was
    gridded into, from ``topic`` or the bag's only people topic; None where there is nothing to attach
    (not a bag, or no people topic).  A ``topic`` given for a source that is no bag, or a bag with
    several people topics and none chosen, is a PeopleError."""
    from .readers.rosbag import is_bag

    if not is_bag(Path(source)):
        if topic is not None:
            raise PeopleError(f"--people-topic reads a ROS bag; {source} is not one")
        return None
    if topic is None:
        found = people_topics(source)
        if len(found) > 1:
            raise PeopleError(f"{source}: {len(found)} people topics ({', '.join(found)}); choose one with --people-topic")
        if not found:
            return None
    return attach_people(sequence_path, source, topic, radius_m)
