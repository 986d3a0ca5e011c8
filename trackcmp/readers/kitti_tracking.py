"""KITTI tracking text formats: labels (``label_02``), calibration (``calib``) and 3D detections.

Label line (17 fields; tracking *results* add an 18th, the score)::

    frame track_id type truncated occluded alpha left top right bottom h w l x y z rotation_y [score]

``(x, y, z)`` is the bottom centre of the 3D box in *rectified camera* coordinates (x right, y down,
z forward; metres), ``h w l`` its height, width, length (metres) and ``rotation_y`` (radians) its
heading about the camera's y axis.  ``DontCare`` rows mark ignored image regions and carry no box.

Detections as AB3DMOT distributes them (e.g. PointRCNN) are comma-separated, 15 fields::

    frame,type_id,left,top,right,bottom,score,h,w,l,x,y,z,rotation_y,alpha

with ``type_id`` 1 pedestrian, 2 car, 3 cyclist, in the same camera coordinates.

Calibration: ``P0..P3`` (3x4), ``R0_rect`` (3x3 rectification; ``R_rect`` in the original tracking
files), ``Tr_velo_to_cam`` (3x4 Velodyne to camera; ``Tr_velo_cam``), ``Tr_imu_to_velo``.

Boxes are brought into the *lidar* frame (x forward, y left, z up) as ``(x, y, z, l, w, h, yaw)``
with ``(x, y, z)`` the box centre and ``yaw`` the heading of the length axis about z:
``p_velo = Tr_velo_to_cam^-1 (R0_rect^-1 p_rect)``.

Malformed files raise :class:`KittiFormatError` naming the file and line.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import UserError


class KittiFormatError(UserError):
    """A KITTI label, detection or calibration file that cannot be read (with file and line)."""


BOX_DTYPE = np.dtype(
    [
        ("frame", np.int64),
        ("track_id", np.int64),  # -1 for detections and DontCare
        ("type", "U16"),  # Car, Van, Truck, Pedestrian, Person_sitting, Cyclist, Tram, Misc, DontCare
        ("truncated", np.float64),
        ("occluded", np.int64),
        ("alpha", np.float64),  # observation angle, radians
        ("bbox", np.float64, (4,)),  # left top right bottom, pixels (image 2)
        ("h", np.float64),
        ("w", np.float64),
        ("l", np.float64),
        ("x", np.float64),  # bottom centre, rectified camera frame, metres
        ("y", np.float64),
        ("z", np.float64),
        ("ry", np.float64),  # radians about the camera y axis
        ("score", np.float64),  # NaN for ground truth
    ]
)

DETECTION_TYPE_IDS = {1: "Pedestrian", 2: "Car", 3: "Cyclist"}


@dataclass(frozen=True)
class KittiCalib:
    """The matrices of one KITTI tracking calibration file.

    P2: (3, 4) projection of the left colour camera (rectified coordinates -> pixels).
    R0_rect: (3, 3) rectifying rotation.
    Tr_velo_to_cam: (4, 4) rigid transform Velodyne -> (unrectified) camera 0, metres.
    """

    P2: np.ndarray
    R0_rect: np.ndarray
    Tr_velo_to_cam: np.ndarray

    @property
    def velo_to_rect(self) -> np.ndarray:
        """(4, 4) Velodyne -> rectified camera."""
        R = np.eye(4)
        R[:3, :3] = self.R0_rect
        return R @ self.Tr_velo_to_cam

    @property
    def rect_to_velo(self) -> np.ndarray:
        """(4, 4) rectified camera -> Velodyne."""
        return np.linalg.inv(self.velo_to_rect)

    def rect_points_to_velo(self, points) -> np.ndarray:
        p = np.asarray(points, float).reshape(-1, 3)
        M = self.rect_to_velo
        return p @ M[:3, :3].T + M[:3, 3]

    def velo_points_to_rect(self, points) -> np.ndarray:
        p = np.asarray(points, float).reshape(-1, 3)
        M = self.velo_to_rect
        return p @ M[:3, :3].T + M[:3, 3]


_CALIB_ALIASES = {"R_rect": "R0_rect", "Tr_velo_cam": "Tr_velo_to_cam", "Tr_imu_velo": "Tr_imu_to_velo"}
_CALIB_SIZES = {"P0": 12, "P1": 12, "P2": 12, "P3": 12, "R0_rect": 9, "Tr_velo_to_cam": 12, "Tr_imu_to_velo": 12}


def _numbers(path: Path, lineno: int, fields: list[str], what: str) -> np.ndarray:
    try:
        v = np.array([float(f) for f in fields])
    except ValueError:
        bad = next(f for f in fields if not _is_float(f))
        raise KittiFormatError(f"{path}:{lineno}: {what}: {bad!r} is not a number") from None
    if not np.all(np.isfinite(v)):
        raise KittiFormatError(f"{path}:{lineno}: {what} holds NaN or infinite values")
    return v


def _is_float(s: str) -> bool:
    try:
        float(s)
        return True
    except ValueError:
        return False


def _read_text(path: Path) -> list[str]:
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file")
    try:
        return path.read_text().splitlines()
    except UnicodeDecodeError:
        raise KittiFormatError(f"{path}: not a text file") from None


def read_calib(path) -> KittiCalib:
    """Parse a KITTI tracking calibration file (``key: v v v ...`` lines; the colon is optional)."""
    path = Path(path)
    found: dict[str, np.ndarray] = {}
    for lineno, line in enumerate(_read_text(path), 1):
        if not line.strip():
            continue
        first, *rest = line.split()
        head, _, tail = first.partition(":")
        fields = ([tail] if tail else []) + rest
        key = _CALIB_ALIASES.get(head, head)
        if key not in _CALIB_SIZES:
            continue  # other keys are allowed and ignored
        values = _numbers(path, lineno, fields, key)
        if values.size != _CALIB_SIZES[key]:
            raise KittiFormatError(f"{path}:{lineno}: {key} needs {_CALIB_SIZES[key]} numbers; got {values.size}")
        found[key] = values
    for key in ("P2", "R0_rect", "Tr_velo_to_cam"):
        if key not in found:
            raise KittiFormatError(f"{path}: calibration has no {key} line")
    Tr = np.eye(4)
    Tr[:3, :] = found["Tr_velo_to_cam"].reshape(3, 4)
    R0 = found["R0_rect"].reshape(3, 3)
    if abs(np.linalg.det(R0)) < 1e-6 or abs(np.linalg.det(Tr[:3, :3])) < 1e-6:
        raise KittiFormatError(f"{path}: R0_rect or Tr_velo_to_cam is singular")
    return KittiCalib(P2=found["P2"].reshape(3, 4), R0_rect=R0, Tr_velo_to_cam=Tr)


def read_boxes(path) -> np.ndarray:
    """Read a label, tracking-result or detection file into a BOX_DTYPE array (file order).

    Accepts space-separated KITTI tracking lines (17 fields, or 18 with a score) and the
    comma-separated 15-field AB3DMOT detection lines, one format per line.
    """
    path = Path(path)
    rows = []
    for lineno, line in enumerate(_read_text(path), 1):
        text = line.strip()
        if not text:
            continue
        rec = np.zeros((), BOX_DTYPE)
        if "," in text:
            f = [s.strip() for s in text.split(",")]
            if len(f) != 15:
                raise KittiFormatError(
                    f"{path}:{lineno}: a comma-separated detection has 15 fields "
                    f"(frame,type_id,left,top,right,bottom,score,h,w,l,x,y,z,rotation_y,alpha); got {len(f)}"
                )
            v = _numbers(path, lineno, f, "detection")
            type_id = int(v[1])
            if type_id not in DETECTION_TYPE_IDS or v[1] != type_id:
                raise KittiFormatError(f"{path}:{lineno}: unknown detection type_id {f[1]!r} (1 pedestrian, 2 car, 3 cyclist)")
            rec["frame"], rec["track_id"], rec["type"] = int(v[0]), -1, DETECTION_TYPE_IDS[type_id]
            rec["truncated"], rec["occluded"] = -1, -1
            rec["bbox"], rec["score"] = v[2:6], v[6]
            rec["h"], rec["w"], rec["l"], rec["x"], rec["y"], rec["z"], rec["ry"] = v[7:14]
            rec["alpha"] = v[14]
        else:
            f = text.split()
            if len(f) not in (17, 18):
                raise KittiFormatError(
                    f"{path}:{lineno}: a KITTI tracking line has 17 fields (frame track_id type truncated occluded "
                    f"alpha left top right bottom h w l x y z rotation_y), 18 with a score; got {len(f)}"
                )
            v = _numbers(path, lineno, f[:2] + f[3:], "label")
            if v[0] != int(v[0]) or v[0] < 0:
                raise KittiFormatError(f"{path}:{lineno}: frame {f[0]!r} is not a non-negative integer")
            rec["frame"], rec["track_id"], rec["type"] = int(v[0]), int(v[1]), f[2]
            rec["truncated"], rec["occluded"], rec["alpha"] = v[2], int(v[3]), v[4]
            rec["bbox"] = v[5:9]
            rec["h"], rec["w"], rec["l"], rec["x"], rec["y"], rec["z"], rec["ry"] = v[9:16]
            rec["score"] = v[16] if len(f) == 18 else np.nan
        if rec["frame"] < 0:
            raise KittiFormatError(f"{path}:{lineno}: negative frame {rec['frame']}")
        rows.append(rec)
    return np.array(rows, BOX_DTYPE) if rows else np.zeros(0, BOX_DTYPE)


def read_labels(path) -> np.ndarray:
    """Ground-truth tracking labels (BOX_DTYPE); ``DontCare`` rows included (filter on ``type``)."""
    return read_boxes(path)


def read_detections(path) -> np.ndarray:
    """3D detections (BOX_DTYPE with scores), comma-separated AB3DMOT or space-separated KITTI lines."""
    boxes = read_boxes(path)
    if len(boxes) and np.isnan(boxes["score"]).any():
        raise KittiFormatError(f"{path}: detections need a score on every line (18-field KITTI lines or 15-field CSV)")
    return boxes


def boxes_to_lidar(boxes: np.ndarray, calib: KittiCalib) -> np.ndarray:
    """(N, 7) ``x y z l w h yaw`` in the lidar frame (box centre, metres; yaw radians about z)."""
    if len(boxes) == 0:
        return np.zeros((0, 7))
    bottom = np.stack([boxes["x"], boxes["y"], boxes["z"]], axis=-1)
    centre_rect = bottom - np.stack([np.zeros(len(boxes)), boxes["h"] / 2, np.zeros(len(boxes))], axis=-1)  # y points down
    centre = calib.rect_points_to_velo(centre_rect)
    # The length axis (cos ry, 0, -sin ry) in camera coordinates, rotated into the lidar frame.
    d_rect = np.stack([np.cos(boxes["ry"]), np.zeros(len(boxes)), -np.sin(boxes["ry"])], axis=-1)
    d = d_rect @ calib.rect_to_velo[:3, :3].T
    yaw = np.arctan2(d[:, 1], d[:, 0])
    return np.column_stack([centre, boxes["l"], boxes["w"], boxes["h"], yaw])


def lidar_to_camera(boxes7: np.ndarray, calib: KittiCalib) -> np.ndarray:
    """(N, 4) ``x y z ry`` in rectified camera coordinates (bottom centre) of lidar boxes (N, 7)."""
    b = np.asarray(boxes7, float).reshape(-1, 7)
    centre = calib.velo_points_to_rect(b[:, :3])
    bottom = centre + np.stack([np.zeros(len(b)), b[:, 5] / 2, np.zeros(len(b))], axis=-1)
    d_velo = np.stack([np.cos(b[:, 6]), np.sin(b[:, 6]), np.zeros(len(b))], axis=-1)
    d = d_velo @ calib.velo_to_rect[:3, :3].T
    ry = np.arctan2(-d[:, 2], d[:, 0])
    return np.column_stack([bottom, ry])


def observation_angle(x, z, ry):
    """KITTI's alpha: the heading relative to the ray to the object, ``ry - atan2(x, z)``, wrapped to [-pi, pi)."""
    a = np.asarray(ry) - np.arctan2(np.asarray(x), np.asarray(z))
    return (a + np.pi) % (2 * np.pi) - np.pi
