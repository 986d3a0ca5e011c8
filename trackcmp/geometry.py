"""Grid geometry: how a 2D occupancy grid around the sensor maps to metres.

A grid is an array indexed ``[row, col]``.  Columns run along the sensor's x axis (forward) and
rows along its y axis (left), so that ``imshow(grid, origin="lower")`` draws x to the right and y
up.  The centre of cell ``(row, col)`` lies at::

    x = (col - sensor_col) * resolution_m
    y = (row - sensor_row) * resolution_m

in the sensor frame, i.e. the sensor sits at the centre of cell ``(sensor_row, sensor_col)``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np


@dataclass(frozen=True)
class GridGeometry:
    """Size and placement of a square-celled grid around the sensor.

    rows, cols: grid size in cells.
    resolution_m: edge length of one cell, metres.
    sensor_row, sensor_col: the cell whose centre is the sensor (integers).
    """

    rows: int
    cols: int
    resolution_m: float
    sensor_row: int
    sensor_col: int

    def __post_init__(self):
        if self.rows < 1 or self.cols < 1:
            raise ValueError(f"a grid needs at least one cell; got {self.rows} x {self.cols}")
        if not (self.resolution_m > 0 and np.isfinite(self.resolution_m)):
            raise ValueError(f"resolution_m must be a positive number of metres; got {self.resolution_m}")
        if not (0 <= self.sensor_row < self.rows and 0 <= self.sensor_col < self.cols):
            raise ValueError(
                f"the sensor cell ({self.sensor_row}, {self.sensor_col}) lies outside the "
                f"{self.rows} x {self.cols} grid"
            )

    @classmethod
    def centred(cls, extent_m: float = 20.0, resolution_m: float = 0.2) -> "GridGeometry":
        """A square grid of ``extent_m`` metres a side with the sensor in the middle cell.

        The cell count is odd so that a cell is centred on the sensor: 20 m at 0.2 m gives 101 cells.
        """
        if not (extent_m > 0 and resolution_m > 0):
            raise ValueError(f"extent_m and resolution_m must be positive; got {extent_m}, {resolution_m}")
        half = int(round(extent_m / resolution_m / 2.0))
        n = 2 * half + 1
        return cls(rows=n, cols=n, resolution_m=float(resolution_m), sensor_row=half, sensor_col=half)

    @classmethod
    def static_default(cls) -> "GridGeometry":
        """The paper's static-sensor grid: 20 x 20 m at 0.2 m, 101 x 101 cells."""
        return cls.centred(20.0, 0.2)

    @classmethod
    def moving_default(cls) -> "GridGeometry":
        """The paper's moving-vehicle grid: 18 x 18 m at 0.2 m, 91 x 91 cells."""
        return cls.centred(18.0, 0.2)

    @property
    def shape(self) -> tuple[int, int]:
        return (self.rows, self.cols)

    @property
    def x_min_m(self) -> float:
        """x of the grid's lower edge (not the first cell centre), metres."""
        return (-self.sensor_col - 0.5) * self.resolution_m

    @property
    def x_max_m(self) -> float:
        return (self.cols - self.sensor_col - 0.5) * self.resolution_m

    @property
    def y_min_m(self) -> float:
        return (-self.sensor_row - 0.5) * self.resolution_m

    @property
    def y_max_m(self) -> float:
        return (self.rows - self.sensor_row - 0.5) * self.resolution_m

    def still_tolerance(self) -> tuple[float, float]:
        """(metres, radians) a sensor may wander from its first pose and still count as static: half a
        cell, and the turn that moves the grid's farthest cell centre by half a cell.  Scan registration
        of a sensor that stands still jitters by about a centimetre; this tells that from real motion."""
        half = 0.5 * self.resolution_m
        xs = (np.array([0, self.cols - 1]) - self.sensor_col) * self.resolution_m  # the outermost cell centres
        ys = (np.array([0, self.rows - 1]) - self.sensor_row) * self.resolution_m
        far = float(np.hypot(np.abs(xs).max(), np.abs(ys).max()))
        return half, half / max(far, half)

    def cell_centres(self) -> tuple[np.ndarray, np.ndarray]:
        """(x, y) of every cell centre, each of shape (rows, cols), metres."""
        x = (np.arange(self.cols) - self.sensor_col) * self.resolution_m
        y = (np.arange(self.rows) - self.sensor_row) * self.resolution_m
        return np.meshgrid(x, y)

    def cell_of(self, x, y) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Cells containing points (x, y) in metres: (row, col, inside) with ``inside`` False off-grid."""
        col = np.floor(np.asarray(x) / self.resolution_m + self.sensor_col + 0.5).astype(np.int64)
        row = np.floor(np.asarray(y) / self.resolution_m + self.sensor_row + 0.5).astype(np.int64)
        inside = (row >= 0) & (row < self.rows) & (col >= 0) & (col < self.cols)
        return row, col, inside

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "GridGeometry":
        try:
            return cls(
                rows=int(d["rows"]),
                cols=int(d["cols"]),
                resolution_m=float(d["resolution_m"]),
                sensor_row=int(d["sensor_row"]),
                sensor_col=int(d["sensor_col"]),
            )
        except KeyError as e:
            raise ValueError(f"grid geometry is missing the field {e.args[0]!r}") from None

    def fit_hint(self) -> str:
        """Which gridding options give a recording this grid, for an error that says how to make two
        grids fit: the static grid is ``--egomotion none``'s, the moving one a moving sensor's, any other
        centred grid ``--extent`` (with ``--resolution``)."""
        if self == GridGeometry.static_default():
            return ("`--egomotion none` (the static grid, for a sensor that stood still; with the default egomotion a "
                    "recording's sensor that moved, or seemed to, gets the moving 91 x 91 grid)")
        if self == GridGeometry.moving_default():
            return "the default egomotion on a moving sensor, or `--egomotion kiss-icp` (the moving grid)"
        side = (self.rows - 1) * self.resolution_m
        if self == GridGeometry.centred(side, self.resolution_m):
            res = "" if abs(self.resolution_m - 0.2) < 1e-9 else f" --resolution {self.resolution_m:g}"
            return f"`--extent {side:g}{res}` (a {self.rows} x {self.cols} grid around the sensor)"
        return f"a grid of {self.describe()} (`trackcmp grids --extent/--resolution` cannot place the sensor off centre)"

    def describe(self) -> str:
        return (
            f"{self.rows} x {self.cols} cells at {self.resolution_m:g} m "
            f"({self.x_max_m - self.x_min_m:g} x {self.y_max_m - self.y_min_m:g} m), "
            f"sensor in cell ({self.sensor_row}, {self.sensor_col})"
        )
