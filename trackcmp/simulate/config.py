"""Typed configurations of the simulated scenarios (pydantic: bad values fail with the field named).

Units: metres, seconds, degrees where a name says ``_deg``, rates in Hz.
"""

from __future__ import annotations

from typing import Literal, Union

from pydantic import BaseModel, ConfigDict, Field, model_validator


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class NoiseConfig(_Strict):
    """Sensor noise: Gaussian range noise (sigma, metres) on every return, and per-beam dropout
    (probability that a beam returns nothing: range ``inf``, no point)."""

    range_noise_m: float = Field(0.015, ge=0.0, le=1.0)
    dropout: float = Field(0.005, ge=0.0, le=1.0)

    @classmethod
    def noise_free(cls) -> "NoiseConfig":
        return cls(range_noise_m=0.0, dropout=0.0)

    @property
    def is_noise_free(self) -> bool:
        return self.range_noise_m == 0 and self.dropout == 0


class IntersectionConfig(_Strict):
    """A static Hokuyo UTM-30LX-like laser on a pole at the corner of a busy signalised crossing.

    Defaults: 2400 frames = 5 minutes at 8 Hz; 270 deg field of view in 0.25 deg steps (1081 beams);
    30 m range.  Traffic rates are arrivals per second per approach (vehicles, cyclists) and in total
    (pedestrians); the scene is run for ``warmup_s`` before the first frame so it starts populated.
    """

    scenario: Literal["intersection"] = "intersection"
    frames: int = Field(2400, ge=1, le=10_000_000)
    seed: int = Field(0, ge=0)
    frame_rate_hz: float = Field(8.0, gt=0.0, le=100.0)
    noise: NoiseConfig = NoiseConfig()
    fov_deg: float = Field(270.0, gt=0.0, le=360.0)
    step_deg: float = Field(0.25, gt=0.0, le=10.0)
    max_range_m: float = Field(30.0, gt=1.0, le=200.0)
    warmup_s: float = Field(60.0, ge=0.0, le=3600.0)
    car_rate_hz: float = Field(0.08, ge=0.0, le=2.0)
    bus_share: float = Field(0.07, ge=0.0, le=1.0)
    cyclist_rate_hz: float = Field(0.05, ge=0.0, le=2.0)
    pedestrian_rate_hz: float = Field(0.5, ge=0.0, le=20.0)
    green_s: float = Field(14.0, gt=0.0, le=300.0)
    walk_s: float = Field(14.0, gt=0.0, le=300.0)

    @model_validator(mode="after")
    def _check(self):
        per_circle = 360.0 / self.step_deg
        if abs(per_circle - round(per_circle)) > 1e-6:
            raise ValueError(f"step_deg ({self.step_deg}) must divide 360 degrees")
        if self.fov_deg / self.step_deg > round(per_circle) + 1e-6:
            raise ValueError("fov_deg exceeds 360 degrees")
        return self

    @property
    def beams(self) -> int:
        return int(round(self.fov_deg / self.step_deg)) + (0 if self.fov_deg >= 360.0 else 1)


class DrivingConfig(_Strict):
    """An ego vehicle with a roof lidar (Velodyne HDL-32E-like) driving a grid of city streets.

    Defaults: 3000 frames = 5 minutes at 10 Hz; 32 rings from -30.67 to +10.67 deg, 1024 azimuths,
    sensor 1.73 m above the ground, 80 m range; the 2D scan for the grid is the 0.6-1.5 m height band
    of the cloud reduced by azimuth, as for real data.  The ego's desired cruising speed wanders around
    ``mean_speed_mps`` (12 m/s) with standard deviation ``speed_sd_mps``; slowing for turns, junctions
    and traffic brings the speed actually driven to about 8 m/s on average (18-20 mph), from about 4
    to 12 m/s (5th-95th percentile).
    ``vehicles`` and ``pedestrians`` are the numbers kept within 120 m and 60 m of the ego.
    The lidar rolls and pitches with the car body (squat, dive, lean and a road wobble of
    ``body_tilt_sd_deg``; 0 keeps it level), so that the ground's ring pattern changes from sweep
    to sweep as on a real car instead of pinning scan matching to zero motion.
    """

    scenario: Literal["driving"] = "driving"
    frames: int = Field(3000, ge=1, le=10_000_000)
    seed: int = Field(0, ge=0)
    frame_rate_hz: float = Field(10.0, gt=0.0, le=100.0)
    noise: NoiseConfig = NoiseConfig(range_noise_m=0.02, dropout=0.01)
    rings: int = Field(32, ge=1, le=256)
    azimuths: int = Field(1024, ge=8, le=8192)
    elevation_min_deg: float = Field(-30.67, gt=-80.0, lt=80.0)
    elevation_max_deg: float = Field(10.67, gt=-80.0, lt=80.0)
    sensor_height_m: float = Field(1.73, gt=0.2, le=5.0)
    max_range_m: float = Field(80.0, gt=5.0, le=300.0)
    band_m: tuple[float, float] = (0.6, 1.5)
    mean_speed_mps: float = Field(12.0, gt=0.5, le=30.0)
    speed_sd_mps: float = Field(1.5, ge=0.0, le=10.0)
    vehicles: int = Field(25, ge=0, le=500)
    pedestrians: int = Field(60, ge=0, le=2000)
    blocks: int = Field(8, ge=2, le=40)
    warmup_s: float = Field(5.0, ge=0.0, le=600.0)
    body_tilt_sd_deg: float = Field(0.15, ge=0.0, le=5.0)

    @model_validator(mode="after")
    def _check(self):
        if not self.elevation_min_deg < self.elevation_max_deg:
            raise ValueError(
                f"elevation_min_deg ({self.elevation_min_deg}) must be below elevation_max_deg ({self.elevation_max_deg})"
            )
        if self.rings > 1 and self.elevation_min_deg >= 0:
            raise ValueError("at least one ring must point below the horizon to see the ground")
        lo, hi = self.band_m
        if not 0 <= lo < hi:
            raise ValueError(f"band_m must be (low, high) metres above the ground with 0 <= low < high; got {self.band_m}")
        return self


ScenarioConfig = Union[IntersectionConfig, DrivingConfig]
