"""The sequence: what every tracker in trackcmp consumes, and its on-disk format.

A sequence is N frames of partially observed occupancy grids around the sensor, with

* ``grids``      (N, 2, rows, cols) uint8 in {0, 1}; channel order :data:`CHANNELS` =
                 ``("visibility", "occupancy")`` as the paper writes x_t, so ``grids[:, 1] <= grids[:, 0]``;
* ``times``      (N,) float64 seconds, strictly increasing;
* ``poses``      (N, 3) float64 world pose of the sensor ``T_w_t = (x m, y m, yaw rad)``;
* ``egomotion``  (N, 3) float64 ``T_{t,t-1}`` from frame t-1 into frame t (see :mod:`trackcmp.se2`),
                 identity for frame 0; by default derived from the poses, but it may come from
                 odometry (KISS-ICP) instead;
* optional ground truth: ``truth`` (N, rows, cols) uint8, the unoccluded occupancy y_t, and the
  objects present in each frame (:data:`OBJECT_DTYPE`: id, class, world pose, velocity, footprint);
* optional (format version 2) ``surface`` (N, rows, cols) uint16, the **visible-surface truth**: the
  cells the sensor would observe on each object if no *other* object hid it (each object ray-traced
  alone, so its own far side stays unseen), labelled :data:`SURFACE_NONE` (0), :data:`SURFACE_STATIC`
  (1, static structure as the sensor sees it without any object) or ``SURFACE_OBJECT + k`` for the
  k-th object of that frame's object list (:data:`SURFACE_OTHER` for an object not listed);
  ``static`` (N, rows, cols) uint8, the static structure (walls, poles, parked cars) rasterised
  in the sensor frame; ``ignore`` (N, rows, cols) uint8, cells left out of every score (KITTI
  ``DontCare`` regions);
* optional raw data: the 2D scan of each frame (``scans`` (N, beams) float32 with ``scan_angles``)
  and 3D clouds (``clouds`` (P, 4) float32 x y z intensity, frame f's points at
  ``cloud_offsets[f]:cloud_offsets[f+1]``);
* the grid geometry, frame rate, sensor description and provenance (what made it, from what).

On disk a sequence is a directory (by convention ``NAME.tcseq``) holding ``meta.json`` and one
``.npy`` file per array.  Arrays are written frame by frame as they stream in and read back window
by window, so neither side needs the sequence in memory: a 75-minute log at 8 Hz (36,000 frames of
101 x 101) is 0.7 GB of grids.  A writer builds ``NAME.tcseq.<pid>-<hex>.partial`` and renames it into place
only when complete, so a crash never leaves a directory that looks valid.
"""

from __future__ import annotations

import json
import os
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import numpy as np

from . import se2
from .atomic import json_default, partial_dir, replace_dir, sweep_stale, write_error
from .errors import SequenceFormatError
from .geometry import GridGeometry
from .validate import check_grid_budget, check_sequence_arrays

FORMAT_NAME = "trackcmp-sequence"
#: Version 2 added the optional ``surface``, ``static`` and ``ignore`` arrays.  Version 1 sequences
#: are still read (they have none of them); ``trackcmp upgrade`` regenerates simulated ones.
FORMAT_VERSION = 2
SUPPORTED_VERSIONS = (1, 2)
#: Labels of the ``surface`` array.
SURFACE_NONE, SURFACE_STATIC, SURFACE_OBJECT = 0, 1, 2
SURFACE_OTHER = np.iinfo(np.uint16).max
CHANNELS = ("visibility", "occupancy")
VISIBILITY, OCCUPANCY = 0, 1

OBJECT_CLASSES = ("car", "bus", "cyclist", "pedestrian", "static")
OBJECT_DTYPE = np.dtype(
    [
        ("id", np.int64),
        ("cls", np.uint8),  # index into the sequence's object_classes
        ("x", np.float64),  # world frame, metres: centre of the footprint
        ("y", np.float64),
        ("yaw", np.float64),  # radians, heading of the footprint's length axis
        ("vx", np.float64),  # world frame, m/s
        ("vy", np.float64),
        ("length", np.float32),  # footprint, metres
        ("width", np.float32),
    ]
)


@dataclass
class Window:
    """Consecutive frames ``start .. start+len-1`` of a sequence, in memory."""

    start: int
    grids: np.ndarray  # (L, 2, rows, cols) uint8
    times: np.ndarray  # (L,)
    poses: np.ndarray  # (L, 3)
    egomotion: np.ndarray  # (L, 3); egomotion[0] is T_{start,start-1}
    truth: np.ndarray | None = None  # (L, rows, cols) uint8
    objects: list[np.ndarray] | None = None  # per frame, OBJECT_DTYPE arrays
    scans: np.ndarray | None = None  # (L, beams) float32
    surface: np.ndarray | None = None  # (L, rows, cols) uint16 visible-surface labels
    static: np.ndarray | None = None  # (L, rows, cols) uint8 static structure
    ignore: np.ndarray | None = None  # (L, rows, cols) uint8 cells left out of scores

    def __len__(self) -> int:
        return len(self.grids)

    @property
    def visibility(self) -> np.ndarray:
        return self.grids[:, VISIBILITY]

    @property
    def occupancy(self) -> np.ndarray:
        return self.grids[:, OCCUPANCY]


# --------------------------------------------------------------------------------------------
# Streaming .npy files: header written with room to spare, data appended, shape fixed at close.

_HEADER_BYTES = 256


def _npy_header(dtype: np.dtype, shape: tuple) -> bytes:
    d = {"descr": np.lib.format.dtype_to_descr(dtype), "fortran_order": False, "shape": tuple(shape)}
    text = repr(d).encode("latin1")
    room = _HEADER_BYTES - 10 - 1  # magic(6) + version(2) + length(2), trailing newline
    if len(text) > room:
        raise ValueError(f"npy header too long for dtype {dtype}")
    text = text + b" " * (room - len(text)) + b"\n"
    return b"\x93NUMPY\x01\x00" + (_HEADER_BYTES - 10).to_bytes(2, "little") + text


class _NpyAppender:
    def __init__(self, path: Path, dtype, row_shape: tuple):
        self.path, self.dtype, self.row_shape = path, np.dtype(dtype), tuple(row_shape)
        self.rows = 0
        self.f = open(path, "wb")
        self.f.write(_npy_header(self.dtype, (0,) + self.row_shape))

    def append(self, a: np.ndarray) -> None:
        a = np.ascontiguousarray(a, dtype=self.dtype)
        if a.shape[1:] != self.row_shape:
            raise ValueError(f"{self.path.name}: rows of shape {self.row_shape} expected, got {a.shape[1:]}")
        self.f.write(a.tobytes())
        self.rows += a.shape[0]

    def close(self) -> None:
        if self.f.closed:
            return
        self.f.seek(0)
        self.f.write(_npy_header(self.dtype, (self.rows,) + self.row_shape))
        self.f.flush()
        os.fsync(self.f.fileno())
        self.f.close()


# --------------------------------------------------------------------------------------------


def _check_grid(grid, geometry: GridGeometry, index: int) -> np.ndarray:
    g = np.asarray(grid)
    want = (2,) + geometry.shape
    if g.shape != want:
        raise ValueError(f"frame {index}: grid of shape {want} expected (channels {CHANNELS}); got {g.shape}")
    if g.dtype.kind not in "biu":
        raise TypeError(f"frame {index}: grid must be bool or unsigned integer in {{0, 1}}; got dtype {g.dtype}")
    if g.dtype != np.bool_ and g.max(initial=0) > 1:
        raise ValueError(f"frame {index}: grid values must be 0 or 1; found {int(g.max())}")
    g = g.astype(np.uint8, copy=False)
    if np.any(g[OCCUPANCY] > g[VISIBILITY]):
        raise ValueError(f"frame {index}: occupancy marks cells that are not visible (occupancy must lie within visibility)")
    return g


class SequenceWriter:
    """Writes a sequence frame by frame, atomically.

    Use as a context manager; on an exception nothing is left at ``path``::

        with SequenceWriter("run.tcseq", geometry, frame_rate_hz=8.0) as w:
            for t, grid in enumerate(grids):
                w.append(grid, time_s=t / 8.0, pose=(0.0, 0.0, 0.0))
    """

    def __init__(
        self,
        path,
        geometry: GridGeometry,
        *,
        frame_rate_hz: float,
        has_truth: bool = False,
        has_objects: bool = False,
        has_surface: bool = False,
        has_static: bool = False,
        has_ignore: bool = False,
        scan_angles: np.ndarray | None = None,
        store_clouds: bool = False,
        sensor: dict | None = None,
        provenance: dict | None = None,
        object_classes: tuple[str, ...] = OBJECT_CLASSES,
        overwrite: bool = False,
    ):
        from .outputs import SEQUENCE, check_output

        self.path = Path(path)
        check_output(self.path, SEQUENCE, overwrite=overwrite)  # only a sequence is replaced, and only with overwrite
        if not (frame_rate_hz > 0):
            raise ValueError(f"frame_rate_hz must be positive; got {frame_rate_hz}")
        self.geometry = geometry
        self.frame_rate_hz = float(frame_rate_hz)
        self.sensor = dict(sensor or {})
        self.provenance = dict(provenance or {})
        self.object_classes = tuple(object_classes)
        self.overwrite = overwrite
        check_grid_budget(geometry, channels=2 + int(has_truth))
        # A name of this writer's own (pid + random), so concurrent writers never share files.
        self.path.parent.mkdir(parents=True, exist_ok=True)
        sweep_stale(self.path.parent)  # what a killed writer left there (sequences are large)
        self.tmp = partial_dir(self.path)
        self._files: dict[str, _NpyAppender] = {}
        self._closed = False
        try:
            self._create_files(geometry, has_truth, has_objects, has_surface, has_static, has_ignore, scan_angles, store_clouds)
        except OSError as e:  # a full or read-only disk as the files are made: nothing left, the output named
            self.abort()
            raise write_error(e, self.path) from None
        self.frames = 0
        self._last_time = -np.inf
        self._last_pose: np.ndarray | None = None

    def _create_files(self, geometry, has_truth, has_objects, has_surface, has_static, has_ignore, scan_angles,
                      store_clouds) -> None:
        self.tmp.mkdir()
        H, W = geometry.shape
        # One by one into self._files, so that abort() closes every file opened before a failure.
        for name, dtype, row in (("grids", np.uint8, (2, H, W)), ("times", np.float64, ()), ("poses", np.float64, (3,)),
                                 ("egomotion", np.float64, (3,))):
            self._files[name] = _NpyAppender(self.tmp / f"{name}.npy", dtype, row)
        if has_truth:
            self._files["truth"] = _NpyAppender(self.tmp / "truth.npy", np.uint8, (H, W))
        if has_objects:
            self._files["objects"] = _NpyAppender(self.tmp / "objects.npy", OBJECT_DTYPE, ())
            self._object_offsets = [0]
        for name, on, dtype in (("surface", has_surface, np.uint16), ("static", has_static, np.uint8),
                                ("ignore", has_ignore, np.uint8)):
            if on:
                self._files[name] = _NpyAppender(self.tmp / f"{name}.npy", dtype, (H, W))
        self.scan_angles = None
        if scan_angles is not None:
            self.scan_angles = np.asarray(scan_angles, dtype=np.float64)
            np.save(self.tmp / "scan_angles.npy", self.scan_angles)
            self._files["scans"] = _NpyAppender(self.tmp / "scans.npy", np.float32, (self.scan_angles.size,))
        if store_clouds:
            self._files["clouds"] = _NpyAppender(self.tmp / "clouds.npy", np.float32, (4,))
            self._cloud_offsets = [0]

    def append(
        self,
        grid,
        time_s: float,
        *,
        pose=None,
        egomotion=None,
        truth=None,
        objects=None,
        scan=None,
        cloud=None,
        surface=None,
        static=None,
        ignore=None,
    ) -> None:
        """Add one frame.

        Give the sensor's world ``pose``, or its ``egomotion`` T_{t,t-1}, or both (egomotion from
        odometry beside reference poses).  With a pose alone the egomotion is derived from it; with
        an egomotion alone the pose is integrated from it.
        """
        i = self.frames
        g = _check_grid(grid, self.geometry, i)
        t = float(time_s)
        if not np.isfinite(t):
            raise ValueError(f"frame {i}: time_s is not finite ({time_s})")
        if t <= self._last_time:
            raise ValueError(f"frame {i}: time {t} s is not after the previous frame's {self._last_time} s")
        pose, ego = self._frame_pose(i, pose, egomotion)
        truth, objects, extra = self._checked_truth(i, truth, objects, surface=surface, static=static, ignore=ignore)
        scan, cloud = self._checked_raw(i, scan, cloud)
        try:  # everything is checked: now write
            self._write_frame(g, t, pose, ego, truth, extra, objects, scan, cloud)
        except OSError as e:
            self.abort()  # a frame half written (a full disk): this sequence can never be completed
            raise write_error(e, self.path) from None
        self.frames += 1
        self._last_time = t
        self._last_pose = pose

    def _write_frame(self, g, t, pose, ego, truth, extra, objects, scan, cloud) -> None:
        f = self._files
        f["grids"].append(g[None])
        f["times"].append(np.array([t]))
        f["poses"].append(pose[None])
        f["egomotion"].append(np.asarray(ego)[None])
        if truth is not None:
            f["truth"].append(truth.astype(np.uint8)[None])
        for name, a in extra.items():
            f[name].append(a.astype(f[name].dtype)[None])
        if objects is not None:
            f["objects"].append(objects.reshape(-1))
            self._object_offsets.append(self._object_offsets[-1] + objects.size)
        if scan is not None:
            f["scans"].append(scan)
        if cloud is not None:
            f["clouds"].append(cloud)
            self._cloud_offsets.append(self._cloud_offsets[-1] + len(cloud))

    def _frame_pose(self, i: int, pose, egomotion) -> tuple[np.ndarray, np.ndarray]:
        """(pose, egomotion) of frame ``i``: each given one checked, the other derived (see :meth:`append`)."""
        if pose is None and egomotion is None:
            raise ValueError(f"frame {i}: missing pose: give the sensor's pose or its egomotion (use (0, 0, 0) for a static sensor)")
        if pose is not None:
            pose = np.asarray(pose, dtype=np.float64).reshape(-1)
            if pose.shape != (3,) or not np.all(np.isfinite(pose)):
                raise ValueError(f"frame {i}: pose must be three finite numbers (x m, y m, yaw rad); got {pose}")
        if egomotion is not None:
            egomotion = np.asarray(egomotion, dtype=np.float64).reshape(-1)
            if egomotion.shape != (3,) or not np.all(np.isfinite(egomotion)):
                raise ValueError(f"frame {i}: egomotion must be three finite numbers (dx m, dy m, dyaw rad); got {egomotion}")
        if i == 0:
            ego = se2.IDENTITY.copy() if egomotion is None else egomotion
            pose = se2.IDENTITY.copy() if pose is None else pose
        else:
            ego = egomotion if egomotion is not None else se2.compose(se2.inverse(pose), self._last_pose)
            pose = pose if pose is not None else se2.compose(self._last_pose, se2.inverse(ego))
        return pose, ego

    def _checked_truth(self, i: int, truth, objects, **layers) -> tuple:
        """(truth, objects, {layer: array}) of frame ``i``, each present exactly where the sequence stores it."""
        f = self._files
        if ("truth" in f) != (truth is not None):
            raise ValueError(f"frame {i}: this sequence {'expects' if 'truth' in f else 'was opened without'} ground truth")
        if truth is not None:
            truth = np.asarray(truth)
            if truth.shape != self.geometry.shape:
                raise ValueError(f"frame {i}: truth of shape {self.geometry.shape} expected; got {truth.shape}")
        if ("objects" in f) != (objects is not None):
            raise ValueError(f"frame {i}: this sequence {'expects' if 'objects' in f else 'was opened without'} objects")
        if objects is not None:
            objects = np.asarray(objects)
            if objects.dtype != OBJECT_DTYPE:
                raise TypeError(f"frame {i}: objects must be an array of OBJECT_DTYPE")
        extra = {}
        for name, a in layers.items():
            if (name in f) != (a is not None):
                raise ValueError(f"frame {i}: this sequence {'expects' if name in f else 'was opened without'} a {name} array")
            if a is not None:
                a = np.asarray(a)
                if a.shape != self.geometry.shape:
                    raise ValueError(f"frame {i}: {name} of shape {self.geometry.shape} expected; got {a.shape}")
                if a.dtype.kind not in "biu" or (a.size and int(a.min()) < 0):
                    raise ValueError(f"frame {i}: {name} must hold non-negative whole numbers; got dtype {a.dtype}")
                extra[name] = a
        return truth, objects, extra

    def _checked_raw(self, i: int, scan, cloud) -> tuple:
        """(scan, cloud) of frame ``i`` as stored: float32, a cloud with its intensity column."""
        f = self._files
        if scan is not None and "scans" not in f:
            raise ValueError(f"frame {i}: a scan was given but the writer has no scan_angles")
        if scan is not None:
            scan = np.asarray(scan, dtype=np.float32).reshape(1, -1)
            if scan.shape[1] != self.scan_angles.size:
                raise ValueError(f"frame {i}: scan of {self.scan_angles.size} beams expected; got {scan.shape[1]}")
        elif "scans" in f:
            raise ValueError(f"frame {i}: this sequence stores scans; give one per frame")
        if ("clouds" in f) != (cloud is not None):
            raise ValueError(f"frame {i}: this sequence {'stores' if 'clouds' in f else 'does not store'} clouds")
        if cloud is not None:
            cloud = np.asarray(cloud, dtype=np.float32)
            if cloud.ndim != 2 or cloud.shape[1] not in (3, 4):
                raise ValueError(f"frame {i}: cloud must be (P, 3) or (P, 4); got {cloud.shape}")
            if cloud.shape[1] == 3:
                cloud = np.concatenate([cloud, np.zeros((len(cloud), 1), np.float32)], axis=1)
        return scan, cloud

    def close(self) -> Path:
        """Finish the files, write ``meta.json`` and move the sequence into place; on any failure
        (a full disk while flushing) the partial sequence is removed first."""
        if self._closed:
            return self.path
        if self.frames == 0:
            self.abort()
            raise ValueError(f"{self.path}: no frames were written")
        try:
            self._finish()
        except BaseException as e:
            if not self._closed:
                self.abort()
            failure = write_error(e, self.path)
            if failure is e:
                raise
            raise failure from None
        self._closed = True
        return self.path

    def _finish(self) -> None:
        for a in self._files.values():
            a.close()
        arrays = {name: {"dtype": str(a.dtype) if a.dtype.names is None else "objects", "rows": a.rows} for name, a in self._files.items()}
        if "objects" in self._files:
            np.save(self.tmp / "object_offsets.npy", np.asarray(self._object_offsets, dtype=np.int64))
        if "clouds" in self._files:
            np.save(self.tmp / "cloud_offsets.npy", np.asarray(self._cloud_offsets, dtype=np.int64))
        meta = {
            "format": FORMAT_NAME,
            "version": FORMAT_VERSION,
            "frames": self.frames,
            "channels": list(CHANNELS),
            "geometry": self.geometry.to_dict(),
            "frame_rate_hz": self.frame_rate_hz,
            "object_classes": list(self.object_classes),
            "sensor": self.sensor,
            "provenance": self.provenance,
            "arrays": arrays,
        }
        tmp_meta = self.tmp / "meta.json.tmp"
        with open(tmp_meta, "w") as fh:
            json.dump(meta, fh, indent=2, default=json_default)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp_meta, self.tmp / "meta.json")
        self._move_into_place()

    def _move_into_place(self) -> None:
        """Rename the complete sequence to its path: over an old sequence only with overwrite, and
        never over something that appeared at the path while this one was written."""
        from .outputs import SEQUENCE, OutputExists

        try:
            if self.path.exists() and self.overwrite and SEQUENCE.recognise(self.path):
                replace_dir(self.tmp, self.path)
            else:
                os.rename(self.tmp, self.path)  # fails on an existing non-empty directory: no clobbering
        except OSError as e:
            self.abort()
            raise OutputExists(f"{self.path} was written by another process while this one was writing it; "
                               f"this run's frames were discarded ({e.strerror or e})") from None

    def abort(self) -> None:
        """Drop everything written so far (also on a full disk, where closing a file fails to flush it)."""
        for a in self._files.values():
            if not a.f.closed:
                try:
                    a.f.close()
                except OSError:
                    pass  # its buffered bytes are unwritable: the file goes with the rest
        shutil.rmtree(self.tmp, ignore_errors=True)
        self._closed = True

    def __enter__(self) -> "SequenceWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()


class Sequence:
    """A sequence on disk, opened for reading.  Nothing large is loaded until asked for.

    ``seq.window(start, length)`` reads frames with plain file reads (no page cache kept mapped),
    so streaming a long sequence window by window keeps memory at the size of one window.
    ``seq.grids`` etc. are memory-mapped views for random access.
    """

    def __init__(self, path):
        self.path = Path(path)
        if not self.path.exists():
            raise FileNotFoundError(f"{self.path}: no such sequence")
        meta_path = self.path / "meta.json"
        if not self.path.is_dir() or not meta_path.is_file():
            raise SequenceFormatError(f"{self.path} is not a trackcmp sequence: no meta.json in a directory")
        try:
            meta = json.loads(meta_path.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise SequenceFormatError(f"{meta_path} is not valid JSON ({e})") from None
        if not isinstance(meta, dict) or meta.get("format") != FORMAT_NAME:
            raise SequenceFormatError(f"{self.path} is not a trackcmp sequence (format is {meta.get('format') if isinstance(meta, dict) else None!r})")
        version = meta.get("version")
        if version not in SUPPORTED_VERSIONS:
            newer = isinstance(version, int) and version > FORMAT_VERSION
            raise SequenceFormatError(
                f"{self.path} has format version {version!r}; this trackcmp reads version(s) {SUPPORTED_VERSIONS}"
                + ("; it was written by a newer trackcmp: upgrade trackcmp to read it" if newer else "")
            )
        if meta.get("channels") != list(CHANNELS):
            raise SequenceFormatError(f"{self.path}: channels {meta.get('channels')} differ from {list(CHANNELS)}")
        self.meta = meta
        self.geometry = GridGeometry.from_dict(meta["geometry"])
        self.frames = int(meta["frames"])
        self.frame_rate_hz = float(meta["frame_rate_hz"])
        self.object_classes = tuple(meta.get("object_classes", OBJECT_CLASSES))
        self.sensor = meta.get("sensor", {})
        self.provenance = meta.get("provenance", {})
        self._arrays: dict[str, np.ndarray] = {}
        for name, info in meta["arrays"].items():
            self._arrays[name] = self._open_array(name, info["rows"])
        if "objects" in self._arrays:
            self.object_offsets = self._load_small("object_offsets.npy", self.frames + 1)
        if "clouds" in self._arrays:
            self.cloud_offsets = self._load_small("cloud_offsets.npy", self.frames + 1)
        self.scan_angles = np.load(self.path / "scan_angles.npy") if "scans" in self._arrays else None

        check_sequence_arrays(self)  # grid shape against meta.json; finite poses, egomotion and times

    def _open_array(self, name: str, rows: int) -> np.ndarray:
        file = self.path / f"{name}.npy"
        if not file.is_file():
            raise SequenceFormatError(f"{self.path}: {file.name} is missing")
        try:
            a = np.load(file, mmap_mode="r")
        except ValueError as e:
            raise SequenceFormatError(f"{file} is truncated or corrupt ({e})") from None
        if a.shape[0] != rows:
            raise SequenceFormatError(f"{file} holds {a.shape[0]} rows; meta.json says {rows}")
        return a

    def _load_small(self, name: str, n: int) -> np.ndarray:
        try:
            a = np.load(self.path / name)
        except (OSError, ValueError) as e:
            raise SequenceFormatError(f"{self.path / name} is missing or corrupt ({e})") from None
        if a.shape != (n,):
            raise SequenceFormatError(f"{self.path / name} has shape {a.shape}; expected ({n},)")
        return a

    def __len__(self) -> int:
        return self.frames

    # Memory-mapped arrays, for random access.
    @property
    def grids(self) -> np.ndarray:
        return self._arrays["grids"]

    @property
    def times(self) -> np.ndarray:
        return self._arrays["times"]

    @property
    def poses(self) -> np.ndarray:
        return self._arrays["poses"]

    @property
    def egomotion(self) -> np.ndarray:
        return self._arrays["egomotion"]

    @property
    def sensor_moves(self) -> bool:
        """Whether the sensor moves: the metadata's ``moving`` flag where it has one (the simulator's),
        else whether any frame's pose leaves the first one by more than
        :meth:`GridGeometry.still_tolerance` (half a cell, or a turn that moves the grid's farthest cell
        by half a cell), so that the registration jitter of a sensor standing still does not count.
        The one rule the evaluator (windows, predictable mask) and the trainer (schedule) both use."""
        flag = self.sensor.get("moving") if isinstance(self.sensor, dict) else None
        if flag is not None:
            return bool(flag)
        metres, radians = se2.excursion(self.poses)
        tol_m, tol_rad = self.geometry.still_tolerance()
        return bool(metres > tol_m or radians > tol_rad)

    @property
    def truth(self) -> np.ndarray | None:
        return self._arrays.get("truth")

    @property
    def scans(self) -> np.ndarray | None:
        return self._arrays.get("scans")

    @property
    def surface(self) -> np.ndarray | None:
        """(N, rows, cols) uint16 visible-surface truth labels (see the module docstring), or None."""
        return self._arrays.get("surface")

    @property
    def static_map(self) -> np.ndarray | None:
        """(N, rows, cols) uint8 static structure in each frame's sensor frame, or None."""
        return self._arrays.get("static")

    @property
    def ignore(self) -> np.ndarray | None:
        """(N, rows, cols) uint8 cells left out of every score (DontCare), or None."""
        return self._arrays.get("ignore")

    @property
    def version(self) -> int:
        return int(self.meta["version"])

    @property
    def outdated(self) -> bool:
        """A sequence written in an older format version (``trackcmp upgrade`` brings it up to date)."""
        return self.version < FORMAT_VERSION

    @property
    def has_truth(self) -> bool:
        return "truth" in self._arrays

    @property
    def has_objects(self) -> bool:
        return "objects" in self._arrays

    def objects(self, frame: int) -> np.ndarray:
        """Ground-truth objects of one frame (OBJECT_DTYPE); empty where the sequence has none."""
        if not self.has_objects:
            return np.zeros(0, OBJECT_DTYPE)
        lo, hi = self.object_offsets[frame], self.object_offsets[frame + 1]
        return np.array(self._arrays["objects"][lo:hi])

    def cloud(self, frame: int) -> np.ndarray:
        """The raw 3D cloud (P, 4) of one frame, if stored."""
        if "clouds" not in self._arrays:
            raise KeyError(f"{self.path} stores no point clouds")
        lo, hi = self.cloud_offsets[frame], self.cloud_offsets[frame + 1]
        return np.array(self._arrays["clouds"][lo:hi])

    def _read_rows(self, name: str, start: int, stop: int) -> np.ndarray:
        """Rows start:stop of an array by a plain read, leaving no mapping behind."""
        mm = self._arrays[name]
        row_bytes = mm.dtype.itemsize * int(np.prod(mm.shape[1:], dtype=np.int64))
        out = np.empty((stop - start,) + mm.shape[1:], dtype=mm.dtype)
        with open(self.path / f"{name}.npy", "rb") as fh:
            fh.seek(mm.offset + start * row_bytes)
            n = fh.readinto(memoryview(out).cast("B"))
        if n != out.nbytes:
            raise SequenceFormatError(f"{self.path / name}.npy ended early (truncated)")
        return out

    def window(self, start: int, length: int) -> Window:
        if length < 1 or start < 0 or start + length > self.frames:
            raise IndexError(f"window {start}..{start + length - 1} lies outside frames 0..{self.frames - 1}")
        stop = start + length
        return Window(
            start=start,
            grids=self._read_rows("grids", start, stop),
            times=np.array(self.times[start:stop]),
            poses=np.array(self.poses[start:stop]),
            egomotion=np.array(self.egomotion[start:stop]),
            truth=self._read_rows("truth", start, stop) if self.has_truth else None,
            objects=[self.objects(f) for f in range(start, stop)] if self.has_objects else None,
            scans=self._read_rows("scans", start, stop) if self.scans is not None else None,
            surface=self._read_rows("surface", start, stop) if "surface" in self._arrays else None,
            static=self._read_rows("static", start, stop) if "static" in self._arrays else None,
            ignore=self._read_rows("ignore", start, stop) if "ignore" in self._arrays else None,
        )

    def windows(self, length: int, stride: int | None = None, start: int = 0, stop: int | None = None) -> Iterator[Window]:
        """Consecutive windows of ``length`` frames every ``stride`` frames (default: not overlapping)."""
        stride = stride or length
        stop = self.frames if stop is None else min(stop, self.frames)
        for s in range(start, stop - length + 1, stride):
            yield self.window(s, length)

    def summary(self) -> str:
        g = self.geometry
        dur = float(self.times[-1] - self.times[0]) if self.frames > 1 else 0.0
        moved = float(np.sum(np.hypot(np.diff(self.poses[:, 0]), np.diff(self.poses[:, 1])))) if self.frames > 1 else 0.0
        size = sum(p.stat().st_size for p in self.path.iterdir() if p.is_file())
        lines = [
            f"sequence   {self.path}",
            f"format     {FORMAT_NAME} v{self.meta['version']}",
            f"frames     {self.frames} at {self.frame_rate_hz:g} Hz ({dur:.1f} s)",
            f"grid       {g.describe()}",
            f"channels   {', '.join(CHANNELS)}",
            f"motion     {moved:.1f} m travelled",
            f"truth      {'unoccluded occupancy' if self.has_truth else 'none'}"
            + (f", objects ({int(self.object_offsets[-1])} object-frames)" if self.has_objects else "")
            + (", visible-surface truth" if "surface" in self._arrays else "")
            + (", static map" if "static" in self._arrays else "")
            + (", ignore regions" if "ignore" in self._arrays else ""),
            f"raw        {'scans (%d beams)' % self.scan_angles.size if self.scans is not None else 'no scans'}"
            + (", 3D clouds" if "clouds" in self._arrays else ""),
            f"occupancy  {float(self.grids[:: max(1, self.frames // 200), OCCUPANCY].mean()):.4f} of cells occupied, "
            f"{float(self.grids[:: max(1, self.frames // 200), VISIBILITY].mean()):.3f} visible (sampled)",
            f"on disk    {size / 1e6:.1f} MB",
        ]
        if self.sensor:
            lines.append(f"sensor     {json.dumps(self.sensor, default=json_default)}")
        if self.provenance:
            lines.append(f"provenance {json.dumps(self.provenance, default=json_default)}")
        return "\n".join(lines)


def open_sequence(path) -> Sequence:
    return Sequence(path)
