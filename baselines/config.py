"""Typed configuration of the classical baseline, with defaults that work on the simulator.

Everything is in SI units (metres, seconds, radians) or counted in frames / cells, as the field
names say.  A config can be written to and read from JSON (``TrackerConfig.from_json``), which is
how ``trackcmp track --config`` and the tuner (:mod:`baselines.tune`) exchange it.

The defaults of ``process_noise_accel`` (2 m/s^2) and ``spread_scale`` (0.5) were chosen on the
*training* halves of two simulated sequences (``trackcmp simulate intersection|driving --frames 400
--seed 1``), as the values that did best on both by mean blanked-frame F1; the test halves were not
used.

The drawing (issue 43: ``drawing = "template"``, ``draw_latest_footprint``, ``template_min_fraction`` 0.5), ``min_hits`` 3 and the detection options (``merge_split_detections``,
``leg_pair_distance_m``, ``register_detections`` for templates reaching ``register_min_extent_cells`` 4)
were chosen on *validation* worlds only, by dynamic-cell F1 at +1 and +10 and the recall of moving cells
by ground speed (``trackcmp simulate worlds --split val --worlds 16 --frames 400``, 10 shown / 10 blanked,
checked on the default 4 validation worlds and on ``simulate intersection --seed 1``); no test world was
used.  On the 16 validation worlds: dynamic F1 +1 0.726 -> 0.760, +10 0.327 -> 0.454, 1-2 m/s recall at +10
0.027 -> 0.31.  Tried and left off there: ``background_exclude_movers`` (+10 0.451 -> 0.444),
``template_sharpness`` (1: +10 0.33), ``draw_movers_only`` (+0.003 on the static worlds, but on the
validation drives -- ``simulate worlds --kind driving --split val``, 5 / 5 -- +5 0.319 -> 0.216: on a moving sensor
a track is a mover only after 1 m), ``template_spread_std`` (0.5: +10 0.40), ``draw_max_coast_travel_m``
(3 m: +10 on the validation intersection 0.618 -> 0.627, but 4-8 m/s recall under persistence's), other
``process_noise_accel`` / ``measurement_noise_m`` / ``initial_speed_std`` / ``template_decay`` (within +/- 0.01).
"""

from __future__ import annotations

from pathlib import Path
from typing import ClassVar, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator


class TrackerConfig(BaseModel):
    """Parameters of :class:`baselines.tracker.KalmanOccupancyTracker`."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    # --- timing -----------------------------------------------------------------------------
    frame_period_s: float = Field(0.125, gt=0, description="seconds between frames (8 Hz static data)")

    # --- static background (baselines.background) --------------------------------------------
    background_hit_fraction: float = Field(
        0.8, gt=0, le=1, description="a cell is background if occupied in at least this fraction of the frames it was seen"
    )
    background_min_observations: float = Field(
        3.0, ge=1, description="(decayed) number of frames a cell must have been seen before it can be background"
    )
    background_decay: float = Field(
        0.98, gt=0, le=1, description="per observed frame, old hit/observed counts are multiplied by this (forgets moved objects)"
    )
    background_probability: float = Field(0.95, ge=0, le=1, description="occupancy probability given to background cells")

    # --- detection (baselines.detection) -------------------------------------------------------
    cluster_distance_m: float | None = Field(
        None, ge=0, description="foreground cells closer than this belong to one object, metres (None: 2.25 cells, 0.45 m on 0.2 m cells)"
    )
    min_cluster_cells: int = Field(1, ge=1, description="smaller clusters are dropped as noise")
    max_structure_fraction: float = Field(
        0.5, gt=0, le=1, description="a cluster with at least this fraction of background cells is structure, not an object"
    )

    # --- association (baselines.association) ---------------------------------------------------
    gate_probability: float = Field(0.999, gt=0, lt=1, description="chi-square gate on the squared Mahalanobis distance (2 dof)")
    association: Literal["hungarian", "greedy"] = "hungarian"

    # --- track management (baselines.tracker) ---------------------------------------------------
    min_hits: int = Field(3, ge=1, description="a track is confirmed at its min_hits-th associated detection")
    max_age: int = Field(3, ge=0, description="a confirmed track dies after more than max_age consecutive missed frames")
    max_coast_frames: int = Field(
        60, ge=0, description="frames a track may go without update while blanked or occluded before it is dropped"
    )
    max_position_std_m: float = Field(4.0, gt=0, description="a track whose position std grows beyond this is dropped")

    # --- motion model (baselines.kalman) ---------------------------------------------------------
    motion_model: Literal["cv", "imm", "imm-ca", "imm-ctrv"] = Field(
        "cv",
        description="cv: constant velocity; imm: IMM of still / CV / manoeuvring CV; imm-ca: IMM of CV and constant acceleration; "
        "imm-ctrv: IMM of CV and constant turn rate and velocity",
    )
    turn_rate_std: float = Field(0.5, gt=0, description="imm-ctrv: random-walk turn rate, rad/s per second; also a new track's turn-rate std, rad/s")
    process_noise_accel: float = Field(2.0, gt=0, description="white-noise acceleration std, m/s^2 (sets Q with dt)")
    measurement_noise_m: float | None = Field(
        None, gt=0, description="std of a detected centroid, metres (R; None: 0.75 cells, 0.15 m on 0.2 m cells: a centroid of cells "
        "jitters with the cell size)"
    )
    initial_speed_std: float = Field(2.0, gt=0, description="std of the unknown velocity of a new track, m/s")

    # --- occupancy rendering (baselines.tracker) ---------------------------------------------------
    drawing: Literal["template", "blur"] = Field(
        "template",
        description="template: each track's shape template (the cells it was seen to occupy, accumulated in its own frame) "
        "drawn at the predicted pose with the track's existence probability; blur: the latest footprint blurred by "
        "spread_scale times the position uncertainty (the drawing before issue 43)",
    )
    spread_scale: float = Field(
        0.5, ge=0, description="drawing 'blur': footprints are blurred by a Gaussian of spread_scale^2 times the position covariance (0: no blur)"
    )
    template_radius_cells: int = Field(15, ge=1, description="a shape template spans (2r+1)^2 cells around the track's position")
    template_decay: float = Field(
        0.9, gt=0, le=1, description="per update, a template's accumulated sightings are multiplied by this (a changing silhouette)"
    )
    template_min_fraction: float = Field(
        0.5, gt=0, le=1, description="a template cell is drawn when the track was seen there in at least this (decayed) fraction of its updates"
    )
    template_sharpness: float | None = Field(
        None,
        gt=0,
        description="a template is drawn with its existence times the chance that the object lies within "
        "template_sharpness x its radius of the predicted position, 1 - exp(-(s r)^2 / 2 sigma^2) for a position std sigma "
        "(a young track with a wild velocity fades instead of flying off); None: existence alone",
    )
    template_spread_std: float = Field(
        0.0, ge=0, description="a template is also drawn this many position stds either side of its predicted position, along "
        "the widest axis of the position uncertainty (0: at the predicted position only)"
    )
    draw_latest_footprint: bool = Field(
        True, description="drawing 'template': also draw the cells seen at the track's latest update, at the predicted position"
    )
    draw_max_coast_travel_m: float | None = Field(
        None, gt=0, description="drawing 'template': a track is no longer drawn once it has coasted this far from where it was "
        "last seen (None: no limit)"
    )
    draw_movers_only: bool = Field(
        False,
        description="drawing 'template' with persist_static_occupancy: only movers (tracks whose cells left the memory at "
        "their latest update) are drawn; the memory already keeps every other track's cells where they were last seen",
    )
    template_anchor: Literal["filtered", "centroid"] = Field(
        "filtered", description="sightings are accumulated relative to the track's filtered position or to the detection's centroid"
    )
    heading_min_speed_mps: float = Field(
        2.0, ge=0, description="a template turns with the track's velocity heading when faster than this; slower, it keeps its last heading"
    )
    existence_birth: float = Field(0.0, description="log-odds that a new track is a real object")
    existence_hit: float = Field(1.0, ge=0, description="log-odds added per associated detection")
    existence_miss: float = Field(1.5, ge=0, description="log-odds taken per frame the track should have been seen and was not")
    existence_coast: float = Field(0.1, ge=0, description="log-odds taken per frame without an observation of the track (blanked, occluded)")
    existence_max: float = Field(3.0, description="the existence log-odds saturates here (3: 0.95)")
    merge_split_detections: bool = Field(
        True,
        description="detections whose cells fall (mostly) on one confirmed track's predicted template are one object "
        "(a car seen as two segments, a walker's two legs), merged before association",
    )
    register_detections: bool = Field(
        True,
        description="a detection associated to a track with a template is measured where it best overlaps that template "
        "(the object's own frame), not at its centroid: the centroid of what is visible of a car creeps as its sides come into view",
    )
    register_min_extent_cells: int = Field(
        4, ge=0, description="only templates reaching this many cells from their centre are registered (a walker's few cells "
        "are measured better by their centroid)"
    )
    register_search_cells: int = Field(8, ge=1, description="registration searches shifts of up to this many cells around the prediction")
    register_min_overlap: float = Field(
        0.3, ge=0, le=1, description="a detection overlapping its template by less than this (summed fraction per cell) is measured "
        "at its centroid and starts the template again"
    )
    claim_margin_cells: int = Field(1, ge=0, description="a track's predicted template claims detection cells within this many cells of it")
    leg_pair_distance_m: float = Field(
        0.65, ge=0, description="two small detections (legs: every cell within leg_radius_m of the centroid) whose centroids are "
        "at most this far apart are one walker (0: never paired)"
    )
    leg_radius_m: float = Field(0.25, ge=0, description="a detection is leg-sized when its cells lie within this of its centroid")
    background_exclude_movers: bool = Field(
        False,
        description="cells under the predicted templates of moving tracks are not counted into the static background "
        "(a slow walker must not become background in a short window)",
    )
    min_kernel_weight: float = Field(1e-3, ge=0, lt=1, description="kernel weights below this are skipped (speed)")
    max_kernel_radius_cells: int = Field(12, ge=0, description="largest blur radius drawn, cells")
    draw_tentative: bool = Field(False, description="also draw tracks not yet confirmed")
    draw_updated_tracks: bool = Field(
        False,
        description="on an observed frame also draw the tracks just updated; off by default: their footprint is the "
        "observation itself, which fills the visible cells anyway (only the blur tail into hidden cells is skipped)",
    )
    persist_static_occupancy: bool = Field(
        True,
        description="cells last seen occupied that no moving track explains keep that occupancy (egomotion-compensated), "
        "so structure not yet learnt as background is not lost",
    )
    moving_speed_mps: float = Field(0.5, ge=0, description="a track faster than this (m/s) is moving: its cells are not persisted")
    moving_min_travel_m: float | None = Field(
        None,
        ge=0,
        description="on a moving sensor a track must also have travelled this far before its cells leave the memory "
        "(a wall's visible centroid creeps as the viewpoint moves); a static sensor has no such creep: speed alone decides; "
        "None: 5 cells, 1 m on 0.2 m cells",
    )
    report_min_travel_m: float | None = Field(
        None,
        ge=0,
        description="tracks() for MOT reports a confirmed track once it has moved this far from where it was born "
        "(a model-free pipeline reports dynamic objects; static structure not yet learnt as background would be false positives); "
        "None: 5 cells, 1 m on 0.2 m cells",
    )
    require_egomotion: bool = Field(
        False, description="the sensor moves: a step without egomotion (after the first) is an error, not a standstill"
    )

    # Fields whose default (None) is stated in cells, and that many cells: the defaults were tuned on
    # 0.2 m cells, where these are 0.45 m, 0.15 m, 1 m and 1 m; on other cells they scale with the cell.
    CELL_DEFAULTS: ClassVar[dict[str, float]] = {"cluster_distance_m": 2.25, "measurement_noise_m": 0.75, "moving_min_travel_m": 5.0, "report_min_travel_m": 5.0}
    TUNED_RESOLUTION_M: ClassVar[float] = 0.2

    def for_resolution(self, resolution_m: float) -> "TrackerConfig":
        """This config with every cell-scaled default (None) resolved for cells of ``resolution_m`` metres."""
        if not resolution_m > 0:
            raise ValueError(f"resolution_m must be positive; got {resolution_m}")
        fill = {k: cells * resolution_m for k, cells in self.CELL_DEFAULTS.items() if getattr(self, k) is None}
        return self.model_copy(update=fill) if fill else self

    @model_validator(mode="after")
    def _check(self) -> "TrackerConfig":
        if self.max_coast_frames < self.max_age:
            raise ValueError(f"max_coast_frames ({self.max_coast_frames}) must be at least max_age ({self.max_age})")
        return self

    # ------------------------------------------------------------------------------------------
    @classmethod
    def from_json(cls, path) -> "TrackerConfig":
        """Read a config from a JSON object file; unknown keys and bad values raise ValueError naming them."""
        from trackcmp.errors import model_from_json

        path = Path(path)
        try:
            text = path.read_bytes()
        except FileNotFoundError:
            raise FileNotFoundError(f"{path}: no such config file") from None
        return model_from_json(cls, text, str(path), "tracker config")

    def to_json(self, path) -> None:
        """Write atomically (temp file, then rename)."""
        from trackcmp.atomic import write_text

        write_text(path, self.model_dump_json(indent=2) + "\n")
