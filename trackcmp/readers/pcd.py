"""PCD point clouds (the Point Cloud Library's format), ASCII and binary, one file per frame.

Fields ``x y z`` are required; an intensity field (``intensity``, ``i``, ``reflectance``,
``reflectivity``) is kept, a per-point time field (``t``, ``time``, ``timestamp``, ``timestamps``)
is used to deskew.  ``binary_compressed`` files are refused with a clear message (convert them
with ``pcl_convert_pcd_ascii_binary``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Iterator

import numpy as np

from .base import Frame, Reader, SourceError, finite_cloud

_TYPES = {("F", 4): "f4", ("F", 8): "f8", ("I", 1): "i1", ("I", 2): "i2", ("I", 4): "i4", ("I", 8): "i8",
          ("U", 1): "u1", ("U", 2): "u2", ("U", 4): "u4", ("U", 8): "u8"}
INTENSITY_FIELDS = ("intensity", "i", "reflectance", "reflectivity", "remission")
TIME_FIELDS = ("t", "time", "timestamp", "timestamps")
_MAX_HEADER_BYTES = 64 * 1024


def read_pcd_header(fh, where: str) -> tuple[dict, int]:
    """Parse the header; returns (fields dict, byte offset of the data)."""
    header: dict[str, list[str]] = {}
    offset = 0
    while True:
        line = fh.readline(4096)
        if not line:
            raise SourceError(f"{where}: not a PCD file: the header ends before its DATA line")
        offset += len(line)
        if offset > _MAX_HEADER_BYTES:
            raise SourceError(f"{where}: not a PCD file: no DATA line in the first {_MAX_HEADER_BYTES} bytes")
        try:
            text = line.decode("ascii").strip()
        except UnicodeDecodeError:
            raise SourceError(f"{where}: not a PCD file: binary bytes in the header") from None
        if not text or text.startswith("#"):
            continue
        key, *values = text.split()
        header[key.upper()] = values
        if key.upper() == "DATA":
            break
    for key in ("FIELDS", "SIZE", "TYPE", "POINTS", "DATA"):
        if key not in header and not (key == "POINTS" and "WIDTH" in header):
            raise SourceError(f"{where}: bad PCD header: no {key} line")
    return header, offset


def pcd_dtype(header: dict, where: str) -> np.dtype:
    """Structured dtype of one point from the FIELDS/SIZE/TYPE/COUNT lines."""
    names, sizes, types = header["FIELDS"], header["SIZE"], header["TYPE"]
    counts = header.get("COUNT", ["1"] * len(names))
    if not (len(names) == len(sizes) == len(types) == len(counts)):
        raise SourceError(
            f"{where}: bad PCD header: {len(names)} FIELDS but {len(sizes)} SIZE, {len(types)} TYPE, {len(counts)} COUNT entries"
        )
    descr = []
    for i, (n, s, t, c) in enumerate(zip(names, sizes, types, counts)):
        try:
            s, c = int(s), int(c)
        except ValueError:
            raise SourceError(f"{where}: bad PCD header: SIZE/COUNT of field {n!r} are not integers ({s}, {c})") from None
        code = _TYPES.get((t.upper(), s))
        if code is None:
            raise SourceError(f"{where}: bad PCD header: field {n!r} has unsupported TYPE {t} SIZE {s}")
        name = n if n != "_" else f"_pad{i}"
        descr.append((name, "<" + code, (c,)) if c > 1 else (name, "<" + code))
    dtype = np.dtype(descr)
    for axis in "xyz":
        if axis not in dtype.names:
            raise SourceError(f"{where}: bad PCD header: no {axis!r} field (FIELDS {' '.join(names)})")
    return dtype


def read_pcd(path) -> tuple[np.ndarray, np.ndarray | None]:
    """Read one PCD file: (points (P, 4) float64 x y z intensity, may hold NaN; per-point times or None)."""
    path = Path(path)
    where = str(path)
    with open(path, "rb") as fh:
        header, offset = read_pcd_header(fh, where)
        dtype = pcd_dtype(header, where)
        try:
            n = int(header["POINTS"][0]) if "POINTS" in header else int(header["WIDTH"][0]) * int(header.get("HEIGHT", ["1"])[0])
        except (ValueError, IndexError):
            raise SourceError(f"{where}: bad PCD header: POINTS is not an integer") from None
        if n < 0:
            raise SourceError(f"{where}: bad PCD header: POINTS is negative ({n})")
        mode = header["DATA"][0].lower() if header["DATA"] else ""
        if mode == "binary":
            raw = fh.read(n * dtype.itemsize)
            if len(raw) < n * dtype.itemsize:
                raise SourceError(
                    f"{where}: truncated PCD file: the header promises {n} points of {dtype.itemsize} bytes "
                    f"({n * dtype.itemsize} bytes) but only {len(raw)} bytes follow (about {len(raw) // dtype.itemsize} points)"
                )
            data = np.frombuffer(raw, dtype=dtype, count=n)
        elif mode == "ascii":
            data = _read_ascii(fh, dtype, n, where)
        elif mode == "binary_compressed":
            raise SourceError(f"{where}: PCD DATA binary_compressed is not supported; convert the file to binary or ascii")
        else:
            raise SourceError(f"{where}: bad PCD header: DATA must be ascii or binary; got {' '.join(header['DATA'])!r}")
    pts = np.zeros((n, 4), np.float64)
    for j, axis in enumerate("xyz"):
        pts[:, j] = data[axis]
    inten = next((f for f in INTENSITY_FIELDS if f in dtype.names), None)
    if inten is not None:
        pts[:, 3] = data[inten]
    tfield = next((f for f in TIME_FIELDS if f in dtype.names), None)
    times = data[tfield].astype(np.float64) if tfield is not None else None
    return pts, times


def _read_ascii(fh, dtype: np.dtype, n: int, where: str) -> np.ndarray:
    columns = sum(int(np.prod(dtype[name].shape)) if dtype[name].shape else 1 for name in dtype.names)
    text = fh.read().decode("ascii", errors="replace").split()
    if len(text) < n * columns:
        raise SourceError(
            f"{where}: truncated PCD file: the header promises {n} points of {columns} values but only "
            f"{len(text)} values follow (about {len(text) // max(columns, 1)} points)"
        )
    try:
        flat = np.array(text[: n * columns], dtype=np.float64).reshape(n, columns)
    except ValueError as e:
        raise SourceError(f"{where}: a PCD data value is not a number ({e})") from None
    out = np.zeros(n, dtype)
    col = 0
    for name in dtype.names:
        width = int(np.prod(dtype[name].shape)) if dtype[name].shape else 1
        out[name] = flat[:, col] if width == 1 else flat[:, col : col + width]
        col += width
    return out


class PCDFolderReader(Reader):
    """A folder of ``*.pcd`` files, one frame each, in name order.

    frame_rate_hz: frame timestamps are ``index / frame_rate_hz`` (PCD files carry no time), unless
        the folder holds a ``times.txt`` (one time in seconds per line, as KITTI's).
    poses: optional (N, 4, 4) reference poses, one per file.
    """

    name = "pcd-folder"
    kind = "cloud"

    def __init__(self, path, *, frame_rate_hz: float = 10.0, poses: np.ndarray | None = None, max_frames: int | None = None):
        super().__init__(path, max_frames=max_frames)
        if not self.path.is_dir():
            raise SourceError(f"{self.path}: not a folder of PCD files")
        self.files = sorted(self.path.glob("*.pcd"))
        if not self.files:
            raise SourceError(f"{self.path}: no *.pcd files in this folder")
        if not frame_rate_hz > 0:
            raise ValueError(f"frame_rate_hz must be positive; got {frame_rate_hz}")
        self.frame_rate_hz = float(frame_rate_hz)
        from .kitti import read_times  # the same times.txt convention as KITTI

        self.times = read_times(self.path / "times.txt", len(self.files)) if (self.path / "times.txt").is_file() else None
        self.poses = poses
        self.has_poses = poses is not None
        if poses is not None and len(poses) < len(self.files):
            raise SourceError(f"{self.path}: {len(poses)} reference poses for {len(self.files)} PCD files")
        with open(self.files[0], "rb") as fh:
            header, _ = read_pcd_header(fh, str(self.files[0]))
        self.has_point_times = any(f in TIME_FIELDS for f in header["FIELDS"])

    def __len__(self) -> int:
        return self._limit(len(self.files))

    def __getitem__(self, i: int) -> Frame:
        i = self._frame_index(i)
        f = self.files[i]
        pts, times = read_pcd(f)
        cloud, dropped, keep = finite_cloud(pts, str(f))
        t = float(self.times[i]) if self.times is not None else i / self.frame_rate_hz
        return Frame(
            index=i,
            time_s=t,
            points=cloud,
            point_times_s=times[keep] if times is not None else None,
            pose=None if self.poses is None else np.asarray(self.poses[i], dtype=np.float64),
            dropped_points=dropped,
            source=str(f),
        )

    def __iter__(self) -> Iterator[Frame]:
        for i in range(len(self)):
            yield self[i]

    def describe(self) -> dict:
        return {**super().describe(), "files": len(self.files), "frame_rate_hz": self.frame_rate_hz}


def write_pcd(path, points: np.ndarray, *, binary: bool = True) -> None:
    """Write (P, 4) float32 x y z intensity as a PCD v0.7 file (used by tests and conversions)."""
    pts = np.asarray(points, dtype=np.float32).reshape(-1, 4)
    head = (
        "# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\nFIELDS x y z intensity\nSIZE 4 4 4 4\n"
        f"TYPE F F F F\nCOUNT 1 1 1 1\nWIDTH {len(pts)}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {len(pts)}\n"
        f"DATA {'binary' if binary else 'ascii'}\n"
    )
    with open(path, "wb") as fh:
        fh.write(head.encode("ascii"))
        if binary:
            fh.write(pts.astype("<f4").tobytes())
        else:
            fh.write("".join(" ".join(f"{v:.6g}" for v in row) + "\n" for row in pts).encode("ascii"))
