"""What a varied world is (:mod:`trackcmp.simulate.worlds` draws them): a plain, JSON-able
:class:`World` (its layout, streets, sensor and traffic), each street's cross-section
(:class:`Street`), and the distributions worlds are drawn from (:class:`WorldRanges`).

Layout frame: the main street runs along x through the origin, the side street (crossing and
T-junction; the T's stem points to +y) along y; ``World.rotation_rad`` turns the layout into the
world frame.  Units: metres, seconds, radians (degrees where a name says ``_deg``).
"""

from __future__ import annotations

import functools
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from ..errors import model_from_json
from .config import IntersectionConfig, NoiseConfig

LAYOUTS = ("crossing", "tee", "straight", "plaza")
ARM_M = 70.0  # vehicles enter and leave this far from the centre
PED_ARM_M = 35.0  # pedestrians enter and leave this far along a sidewalk
FRAME_RATE_HZ = 8.0  # the static models' schedule (10 shown, 10 blanked) assumes 8 Hz


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Street(_Strict):
    """One street's cross-section (metres): car lane per direction, cycle lane (0: none), parking
    lane (0: none), sidewalk from the kerb to the building line."""

    lane_m: float = Field(3.25, ge=2.5, le=4.5)
    bike_m: float = Field(1.5, ge=0.0, le=2.5)
    parking_m: float = Field(0.0, ge=0.0, le=3.0)
    sidewalk_m: float = Field(3.5, ge=1.8, le=12.0)

    @property
    def kerb_m(self) -> float:
        return self.lane_m + self.bike_m + self.parking_m

    @property
    def building_line_m(self) -> float:
        return self.kerb_m + self.sidewalk_m

    @property
    def car_offset_m(self) -> float:
        return self.lane_m / 2

    @property
    def bike_offset_m(self) -> float:
        return self.lane_m + self.bike_m / 2 if self.bike_m > 0 else self.lane_m - 0.5

    def ped_band(self) -> tuple[float, float]:
        """Offsets from the centre line along which people walk: clear of kerb-side furniture and
        of the facade, close enough to the kerb to lie in the crosswalks at a junction."""
        lo = self.kerb_m + 0.9
        hi = max(lo, min(self.building_line_m - 0.9, self.kerb_m + 2.8))
        return lo, hi


class World(_Strict):
    """One generated world (everything :class:`WorldSimulator` needs; see the module docstring).

    sensor_x/y/yaw: the sensor's pose in the world frame; sensor_height_m: of its scan plane above
    the ground.  sim: frames, seed (of the traffic and noise streams), sensor model and traffic rates.
    """

    seed: int
    layout: Literal["crossing", "tee", "straight", "plaza"]
    rotation_rad: float
    main: Street
    side: Street
    plaza_half_m: tuple[float, float] = (15.0, 12.0)
    midblock_crossing_m: float | None = None  # straight: x of a signalised crosswalk, or none
    setback_max_m: float = Field(0.7, ge=0.0, le=5.0)
    pillar_share: float = Field(0.5, ge=0.0, le=1.0)
    alley_share: float = Field(0.15, ge=0.0, le=1.0)
    parked_gap_m: tuple[float, float] = (0.6, 6.0)
    furniture_per_100m: float = Field(8.0, ge=0.0, le=100.0)
    trees: bool = True
    sensor_x: float
    sensor_y: float
    sensor_yaw: float
    sensor_height_m: float = Field(0.8, ge=0.1, le=3.0)
    sim: IntersectionConfig

    @property
    def sensor_pose(self) -> np.ndarray:
        return np.array([self.sensor_x, self.sensor_y, self.sensor_yaw])

    @property
    def scenario(self) -> str:
        return "world"

    @property
    def frames(self) -> int:
        return self.sim.frames

    def describe(self) -> str:
        c = self.sim
        return (
            f"world {self.seed}: {self.layout}, main street kerb {self.main.kerb_m:.1f} m / building line "
            f"{self.main.building_line_m:.1f} m, sensor h {self.sensor_height_m:.2f} m, fov {c.fov_deg:g} deg "
            f"step {c.step_deg:g} deg range {c.max_range_m:.0f} m, noise {c.noise.range_noise_m:.3f} m / "
            f"dropout {c.noise.dropout:.3f}, cars {c.car_rate_hz:.3f} Hz, cyclists {c.cyclist_rate_hz:.3f} Hz, "
            f"pedestrians {c.pedestrian_rate_hz:.2f} Hz"
        )


class WorldRanges(_Strict):
    """The distributions worlds are drawn from (uniform within each range, unless said otherwise).

    pedestrian_world_share: the share of worlds where pedestrians dominate (few vehicles, many people).
    """

    layout_weights: tuple[float, float, float, float] = (0.35, 0.25, 0.25, 0.15)  # crossing, tee, straight, plaza
    lane_m: tuple[float, float] = (2.75, 3.75)
    bike_share: float = 0.6
    bike_m: tuple[float, float] = (1.2, 1.8)
    parking_share: float = 0.5
    parking_m: tuple[float, float] = (2.0, 2.5)
    sidewalk_m: tuple[float, float] = (2.2, 6.5)
    plaza_half_m: tuple[float, float] = (8.0, 22.0)
    setback_max_m: tuple[float, float] = (0.0, 2.0)
    furniture_per_100m: tuple[float, float] = (0.0, 20.0)
    sensor_height_m: tuple[float, float] = (0.3, 1.2)
    fov_deg: tuple[float, ...] = (180.0, 240.0, 270.0, 270.0, 360.0)
    step_deg: tuple[float, ...] = (0.2, 0.25, 0.25, 0.5, 1.0)
    max_range_m: tuple[float, float] = (12.0, 40.0)
    range_noise_m: tuple[float, float] = (0.0, 0.04)
    dropout: tuple[float, float] = (0.0, 0.03)
    pedestrian_world_share: float = 0.3
    car_rate_hz: tuple[float, float] = (0.02, 0.15)
    bus_share: tuple[float, float] = (0.0, 0.15)
    cyclist_rate_hz: tuple[float, float] = (0.0, 0.12)
    pedestrian_rate_hz: tuple[float, float] = (0.1, 1.2)
    crowd_rate_hz: tuple[float, float] = (1.0, 3.0)  # pedestrians in a pedestrian-dominant world
    green_s: tuple[float, float] = (8.0, 25.0)
    walk_s: tuple[float, float] = (8.0, 20.0)
    warmup_s: tuple[float, float] = (20.0, 40.0)

    @model_validator(mode="after")
    def _check(self):
        for name, value in self:
            if name.endswith(("_m", "_hz", "_s")) or name in ("bus_share", "furniture_per_100m"):
                if len(value) != 2 or value[0] > value[1] or value[0] < 0:
                    raise ValueError(f"{name} must be a range [low, high] with 0 <= low <= high; got {list(value)}")
        for name in ("bike_share", "parking_share", "pedestrian_world_share"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name} must lie in [0, 1]; got {getattr(self, name)}")
        if not self.fov_deg or not self.step_deg:
            raise ValueError("fov_deg and step_deg must each list at least one value to draw from")
        w = np.asarray(self.layout_weights, float)
        if (w < 0).any() or w.sum() <= 0:
            raise ValueError(f"layout_weights must be non-negative and not all 0; got {list(self.layout_weights)}")
        # Every corner of the ranges must make a simulator config (its own bounds: rates, range, beam step).
        for pick in (0, 1):
            for fov in self.fov_deg:
                for step in self.step_deg:
                    IntersectionConfig(
                        fov_deg=fov, step_deg=step, max_range_m=self.max_range_m[pick], warmup_s=self.warmup_s[pick],
                        noise=NoiseConfig(range_noise_m=self.range_noise_m[pick], dropout=self.dropout[pick]),
                        car_rate_hz=self.car_rate_hz[pick], bus_share=self.bus_share[pick],
                        cyclist_rate_hz=self.cyclist_rate_hz[pick],
                        pedestrian_rate_hz=max(self.pedestrian_rate_hz[pick], self.crowd_rate_hz[pick]),
                        green_s=self.green_s[pick], walk_s=self.walk_s[pick])
        return self


def world_ranges_from_spec(spec: str) -> WorldRanges:
    """The :class:`WorldRanges` of ``spec``: a JSON object of the fields to change from the defaults
    (``'{"car_rate_hz": [0.06, 0.45]}'``), or the path of a file holding one.  ValueError, naming the
    field, for anything else (an unknown field, a reversed range, a value the simulator refuses)."""
    text = str(spec).strip()
    if text.startswith("{"):
        return model_from_json(WorldRanges, text, "world ranges", "spec", root=None)
    path = Path(text).expanduser()
    if not path.is_file():
        raise ValueError(f"world ranges: {spec!r} is neither a JSON object nor a file")
    return model_from_json(WorldRanges, path.read_bytes(), f"world ranges {path}", "spec", root=None)


@functools.cache
def default_ranges() -> WorldRanges:
    return WorldRanges()  # made once: its check builds a simulator config for every corner (0.6 ms)
