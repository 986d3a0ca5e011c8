"""Geometry of 3D boxes ``(x, y, z, l, w, h, yaw)`` (lidar frame: centre, size in metres, yaw about z).

* :func:`bev_corners` -- the four ground-plane corners of each box;
* :func:`iou_3d` -- the (N, M) matrix of 3D IoU: the rotated bird's-eye-view rectangles are
  intersected exactly (Sutherland-Hodgman clipping of one convex polygon by the other), times the
  overlap of the height intervals, over the union of the volumes (as AB3DMOT's 3D IoU);
* :func:`bev_distance` -- (N, M) centre distances in the ground plane;
* :func:`image_box_overlap` -- intersection of 2D image boxes over the area of the first (the
  KITTI devkit's DontCare test).
"""

from __future__ import annotations

import numpy as np


def bev_corners(boxes: np.ndarray) -> np.ndarray:
    """(N, 4, 2) counter-clockwise ground-plane corners of boxes (N, 7)."""
    b = np.asarray(boxes, float).reshape(-1, 7)
    c, s = np.cos(b[:, 6]), np.sin(b[:, 6])
    hl, hw = b[:, 3] / 2, b[:, 4] / 2
    u = np.array([1, -1, -1, 1], float)  # along the length
    v = np.array([1, 1, -1, -1], float)  # along the width
    dx = u[None] * hl[:, None]
    dy = v[None] * hw[:, None]
    x = b[:, 0, None] + c[:, None] * dx - s[:, None] * dy
    y = b[:, 1, None] + s[:, None] * dx + c[:, None] * dy
    return np.stack([x, y], axis=-1)


def _clip(subject: list, a: np.ndarray, b: np.ndarray) -> list:
    """The part of polygon ``subject`` to the left of the directed edge a -> b."""
    out = []
    n = len(subject)
    if n == 0:
        return out

    def side(p):
        return (b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0])

    for i in range(n):
        p, q = subject[i], subject[(i + 1) % n]
        sp, sq = side(p), side(q)
        if sp >= 0:
            out.append(p)
        if (sp >= 0) != (sq >= 0):
            t = sp / (sp - sq)
            out.append(p + t * (q - p))
    return out


def polygon_area(poly) -> float:
    if len(poly) < 3:
        return 0.0
    p = np.asarray(poly)
    x, y = p[:, 0], p[:, 1]
    return 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


def convex_intersection_area(p: np.ndarray, q: np.ndarray) -> float:
    """Area of the intersection of two convex counter-clockwise polygons (k, 2)."""
    poly = [np.asarray(v, float) for v in p]
    for i in range(len(q)):
        poly = _clip(poly, q[i], q[(i + 1) % len(q)])
        if not poly:
            return 0.0
    return polygon_area(poly)


def bev_distance(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(N, M) ground-plane distances (metres) between the centres of boxes a (N, >=2) and b (M, >=2)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    if len(a) == 0 or len(b) == 0:
        return np.zeros((len(a), len(b)))
    return np.sqrt(((a[:, None, :2] - b[None, :, :2]) ** 2).sum(-1))


def iou_3d(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(N, M) 3D IoU of boxes a (N, 7) and b (M, 7); pairs whose centres are too far to touch skip the clipping."""
    a, b = np.asarray(a, float).reshape(-1, 7), np.asarray(b, float).reshape(-1, 7)
    out = np.zeros((len(a), len(b)))
    if len(a) == 0 or len(b) == 0:
        return out
    ca, cb = bev_corners(a), bev_corners(b)
    ra = 0.5 * np.hypot(a[:, 3], a[:, 4])
    rb = 0.5 * np.hypot(b[:, 3], b[:, 4])
    near = bev_distance(a, b) < ra[:, None] + rb[None, :]
    za0, za1 = a[:, 2] - a[:, 5] / 2, a[:, 2] + a[:, 5] / 2
    zb0, zb1 = b[:, 2] - b[:, 5] / 2, b[:, 2] + b[:, 5] / 2
    dz = np.clip(np.minimum(za1[:, None], zb1[None]) - np.maximum(za0[:, None], zb0[None]), 0, None)
    vol_a = a[:, 3] * a[:, 4] * a[:, 5]
    vol_b = b[:, 3] * b[:, 4] * b[:, 5]
    for i, j in zip(*np.nonzero(near & (dz > 0))):
        inter = convex_intersection_area(ca[i], cb[j]) * dz[i, j]
        union = vol_a[i] + vol_b[j] - inter
        out[i, j] = inter / union if union > 0 else 0.0
    return out


def image_box_overlap(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(N, M) area of the intersection of image boxes a (N, 4) and b (M, 4) (left top right bottom, pixels)
    over the area of box a (the KITTI devkit's ``boxoverlap(..., "a")``)."""
    a, b = np.asarray(a, float).reshape(-1, 4), np.asarray(b, float).reshape(-1, 4)
    if len(a) == 0 or len(b) == 0:
        return np.zeros((len(a), len(b)))
    w = np.clip(np.minimum(a[:, None, 2], b[None, :, 2]) - np.maximum(a[:, None, 0], b[None, :, 0]), 0, None)
    h = np.clip(np.minimum(a[:, None, 3], b[None, :, 3]) - np.maximum(a[:, None, 1], b[None, :, 1]), 0, None)
    area = np.clip((a[:, 2] - a[:, 0]) * (a[:, 3] - a[:, 1]), 1e-12, None)
    return w * h / area[:, None]
