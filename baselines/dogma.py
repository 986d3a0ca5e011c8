"""A dynamic occupancy grid map (DOGMa): a particle PHD/MIB-style filter of static and dynamic occupancy.

The idea is that of Nuss et al., "A random finite set approach for dynamic occupancy grid maps with
real-time application" (IJRR 2018), and of the Bayesian occupancy filter family (CMCDOT): every
cell holds Dempster-Shafer masses over {occupied, free}, the occupied mass split into a *static*
part (carried by the grid) and a *dynamic* part (carried by particles, each a point with a velocity
and a weight, the dynamic mass of a cell being the sum of the weights of the particles in it).
Written for this project from the paper's description; the details below are this module's own.

Each step (see :class:`trackcmp.tracker.Tracker`):

1. **prediction**: particles (kept in the current sensor frame) are carried by the egomotion
   ``T_{t,t-1}`` (positions and velocity vectors), then moved at constant velocity with white-noise
   acceleration (``process_noise_accel``), and survive with ``survival_half_life_s``; a cell's
   dynamic mass is capped at 1 (its particles scaled down).  The grid's static and free masses are
   carried into the new sensor frame (one frame after an update: bilinear resampling, which the
   update sharpens again; through blanked frames: the masses of the latest update, carried by the
   egomotion chained since, in one nearest-cell resample, so they neither blur nor drift) and decay
   towards unknown with their half-lives; a particle predicted into a cell displaces the cell's
   free mass (and static mass, if both do not fit).
2. **update** (observed frames only): the measurement grid puts ``occupied_mass`` on the visible
   occupied cells, ``free_mass`` on the visible free ones, nothing elsewhere (unknown).  It is
   combined with the prediction by Dempster's rule (``combination``; two variants give the
   conflict to the measurement instead): conflict (occupied predicted where free is seen and vice
   versa) is normalised away; occupied mass seen where the prediction held only unknown is
   *newborn*.  Every particle of a cell is weighted by the cell's occupied-mass factor, so
   particles whose velocity carried them into free cells lose their weight: that is how velocities
   are learnt.  A cell whose particles (those that have seen two updates, once they hold most of
   its mass) stand still -- mean velocity below ``static_speed_mps`` or within
   ``static_mahalanobis`` of zero by their own spread, as on a wall, where they slide both ways --
   hands their weight over to its static mass with time constant ``static_transfer_s``, and its
   newborn mass is static too; so what stands still becomes static grid mass and leaves the
   particles to what moves.
3. **resampling and birth**: the persistent particles are resampled (systematic) in proportion to
   their weights; newborn particles are drawn in the cells with newborn dynamic mass (elsewhere a
   share ``birth_static_fraction`` of it goes to the static mass), uniformly within the cell, with
   velocities from a zero-mean Gaussian of ``birth_speed_std_mps`` per axis.  The particle count
   stays ``particles``; newborn particles get at most ``max_birth_fraction`` of them.
4. **output**: occupancy ``m_static + m_dynamic + unknown_occupancy * m_unknown``; with
   ``unknown_occupancy`` below the evaluator's 0.5 threshold unknown space is never predicted
   occupied.  On blanked frames (``coast = "cell-mean"``) the dynamic mass drawn is that of the
   latest update, each 8-connected patch of cells with more than ``coast_object_mass`` moved on
   rigidly at its mass-weighted mean velocity (of particles ``velocity_min_age`` updates old; a
   patch slower than ``static_speed_mps`` stands), nearest cell, so that shapes stay sharp instead
   of spreading with the particle cloud; the particles themselves coast on underneath, and free
   mass fades to unknown.

Everything is in metres and seconds; the per-step factors follow from ``frame_period_s``.  The
random stream is seeded (``seed``) and re-seeded by ``reset``, so two runs give the same output.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field
from scipy import ndimage

from trackcmp import se2
from trackcmp.geometry import GridGeometry

from . import gridmap

# Rows of the particle state array (6, N), float32: position (m), velocity (m/s), weight, and age (updates survived).
X, Y, VX, VY, W, AGE = range(6)
ROWS = 6
_OFF = 4096  # cells: see DogmaTracker._locate


class DogmaConfig(BaseModel):
    """Parameters of :class:`DogmaTracker` (metres, seconds, and counts).

    The defaults were chosen on *validation* worlds only (``trackcmp simulate worlds --split val
    --worlds 4``: val worlds 0-3, 200 frames each, windows of 10 shown + 10 blanked frames), by the
    mean over the horizons +1..+10 of the window-mean F1 on the dynamic cells (the evaluator's
    headline; ``baselines.tune_dogma.score``): a 30-trial random search (``python -m
    baselines.tune_dogma VAL.tcseq --split all``) found nothing better than the hand-set start, and
    a coordinate search from it (one parameter at a time, 20 windows, then the best combination on
    all 40 windows with two seeds) moved ``process_noise_accel`` 2 -> 0.6 m/s^2,
    ``birth_speed_std_mps`` 2.5 -> 1.2 m/s, ``static_transfer_s`` 0.5 -> 1 s, ``free_half_life_s``
    1 -> 3 s and ``static_mahalanobis`` 1 -> 2 (mean dynamic F1 0.503 -> 0.513 on the 40 windows,
    kalman 0.477), then ``velocity_min_age`` 1 -> 3 (0.513 -> 0.518; 2 and 5 did no better); the other parameters did not matter by more than the seed-to-seed spread
    (about 0.004).  No test world was used.  ``particles`` is the speed target's 2 x 10^5.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    frame_period_s: float = Field(0.125, gt=0, description="seconds between frames (8 Hz static data)")
    particles: int = Field(200_000, ge=1, description="number of particles carrying the dynamic mass")
    seed: int = Field(0, description="seed of the random stream (re-seeded by every reset)")
    # --- measurement grid -----------------------------------------------------------------------
    occupied_mass: float = Field(0.9, gt=0, lt=1, description="occupied mass of a visible occupied cell")
    free_mass: float = Field(0.8, gt=0, lt=1, description="free mass of a visible free cell")
    combination: Literal["dempster", "hit", "measurement"] = Field(
        "dempster",
        description="how the measurement grid meets the prediction where they conflict: dempster (Dempster's rule, the conflict "
        "normalised away: a hit in cells believed free gets only part of the occupied mass) or measurement (the conflicting "
        "mass goes to what the sensor says: a hit in free space is newborn occupied mass, a free cell sheds its occupied mass) "
        "or hit (a hit as in measurement, a free cell as in dempster: walls survive a missed return)",
    )
    # --- motion ---------------------------------------------------------------------------------
    process_noise_accel: float = Field(0.6, ge=0, description="white-noise acceleration std of a particle, m/s^2 per axis")
    survival_half_life_s: float = Field(10.0, gt=0, description="half-life of a particle's weight without confirming evidence, s")
    # --- birth ------------------------------------------------------------------------------------
    birth_speed_std_mps: float = Field(1.2, gt=0, description="std of a newborn particle's velocity, m/s per axis")
    birth_static_fraction: float = Field(0.0, ge=0, le=1, description="share of newborn occupied mass put straight into the static mass")
    max_birth_fraction: float = Field(0.3, gt=0, le=1, description="most particles a step may give to newborn mass, a share of all")
    # --- static / free grid --------------------------------------------------------------------------
    static_speed_mps: float = Field(0.3, ge=0, description="a cell whose particles' mean velocity is slower than this is standing still")
    static_mahalanobis: float = Field(
        2.0, ge=0, description="... or whose mean velocity lies within this squared Mahalanobis distance of zero (by the particles' spread)"
    )
    static_transfer_s: float = Field(1.0, gt=0, description="time constant at which a standing cell's particles hand their weight to the static mass, s")
    static_half_life_s: float = Field(30.0, gt=0, description="half-life of static mass without evidence, s")
    free_half_life_s: float = Field(3.0, gt=0, description="half-life of free mass without evidence, s")
    # --- output ----------------------------------------------------------------------------------
    coast: Literal["cell-mean", "particles"] = Field(
        "cell-mean",
        description="blanked frames' dynamic occupancy: each cell's dynamic mass at the latest observed frame moved on at its "
        "particles' mean velocity (cell-mean: shapes stay sharp), or the particles' own spread-out mass (particles)",
    )
    velocity_min_age: int = Field(
        3, ge=1, description="a cell's velocity (and its coasting) is that of its particles that have survived this many updates: "
        "younger ones are biased towards their zero-mean birth velocity"
    )
    coast_min_mass: float = Field(0.05, ge=0, lt=1, description="cells with less dynamic mass are not coasted (cell-mean)")
    coast_object_mass: float = Field(
        0.3, gt=0, lt=1, description="cell-mean: 8-connected cells with more dynamic mass than this coast as one object, at their mean velocity"
    )
    unknown_occupancy: float = Field(0.25, ge=0, lt=0.5, description="occupancy given to unknown mass in the output (below 0.5: unknown is not occupied)")
    require_egomotion: bool = Field(False, description="the sensor moves: a step without egomotion (after the first) is an error")

    @classmethod
    def from_json(cls, path) -> "DogmaConfig":
        """Read a config from a JSON object file; unknown keys and bad values raise ValueError naming them."""
        from trackcmp.errors import model_from_json

        path = Path(path)
        try:
            text = path.read_bytes()
        except FileNotFoundError:
            raise FileNotFoundError(f"{path}: no such config file") from None
        return model_from_json(cls, text, str(path), "dogma config")

    def to_json(self, path) -> None:
        """Write atomically (temp file, then rename)."""
        from trackcmp.atomic import write_text

        write_text(path, self.model_dump_json(indent=2) + "\n")


def _half_life_factor(dt: float, half_life_s: float) -> float:
    return float(0.5 ** (dt / half_life_s))


def systematic_counts(weights: np.ndarray, n: int, u: float) -> np.ndarray:
    """How many of ``n`` systematic draws (offset ``u`` in [0, 1)) fall on each entry of ``weights`` (>= 0, sum > 0)."""
    c = np.cumsum(weights, dtype=np.float64)
    k = np.floor(c * (n / c[-1]) + u).astype(np.int64)
    np.minimum(k, n, out=k)
    counts = np.empty(len(k), np.int64)
    counts[0] = k[0]
    np.subtract(k[1:], k[:-1], out=counts[1:])
    return counts


class DogmaTracker:
    """Dynamic occupancy grid: particle-carried dynamic mass, grid-carried static and free mass (Nuss et al. 2018)."""

    name = "dogma"

    def __init__(self, config: DogmaConfig | str | Path | None = None, **overrides):
        if isinstance(config, (str, Path)):  # `-t baselines.dogma:DogmaTracker=CONFIG.json`
            config = DogmaConfig.from_json(config)
        base = config or DogmaConfig()
        self.config = DogmaConfig(**{**base.model_dump(), **overrides}) if overrides else base
        self.geometry: GridGeometry | None = None

    # ------------------------------------------------------------------------------------------
    def reset(self, geometry: GridGeometry) -> None:
        c = self.config
        self.geometry = g = geometry
        self.rng = np.random.default_rng(c.seed)
        n = g.rows * g.cols
        self.static = np.zeros(n, np.float64)  # m_S per cell (flat)
        self.free = np.zeros(n, np.float64)  # m_F
        self.dynamic = np.zeros(n, np.float64)  # m_D: sum of the particle weights per cell
        self.particles = np.zeros((ROWS, 0), np.float32)
        self.cells = np.zeros(0, np.int64)  # flat cell of each particle (n: off the grid)
        x, y = g.cell_centres()
        self._centres = (x.ravel(), y.ravel())
        dt = c.frame_period_s
        self._survive = _half_life_factor(dt, c.survival_half_life_s)
        self._static_keep = _half_life_factor(dt, c.static_half_life_s)
        self._free_keep = _half_life_factor(dt, c.free_half_life_s)
        self._transfer = 1.0 - math.exp(-dt / c.static_transfer_s)
        self._coast: np.ndarray | None = None  # coast points (cell-mean coasting), from the latest observed frame
        self._blanked = False
        self._updated = False  # has any frame been observed since reset?
        self._warper = gridmap.GridWarp(g)
        self._snapshot = (self.static.copy(), self.free.copy())  # the grid's masses at the latest update
        self._chain, self._since = se2.IDENTITY.copy(), 0  # egomotion T_(now, latest update) and frames since
        self.steps = 0

    # ------------------------------------------------------------------------------------------
    def step(self, frame: np.ndarray | None, egomotion: np.ndarray | None = None) -> np.ndarray:
        if self.geometry is None:
            raise RuntimeError("DogmaTracker: call reset(geometry) before step()")
        t = self.steps
        ego = gridmap.check_egomotion(egomotion, t, self.config.require_egomotion)
        obs = None if frame is None else gridmap.check_frame(frame, self.geometry, t)
        self._blanked = obs is None
        if obs is None and self._since == 0 and self._updated:
            # the first blanked frame after an update: the dynamic mass of the update becomes the coast
            # points (before the particles move on; built here, not at every update, to save observed frames the cost)
            self._coast = self._coast_points() if self.config.coast == "cell-mean" else None
        if t > 0:
            self._predict(ego, observed=obs is not None)
        if obs is not None:
            self._update(obs)
            self._snapshot = (self.static.copy(), self.free.copy())
            self._chain, self._since = se2.IDENTITY.copy(), 0
            self._coast, self._updated = None, True
        elif self._coast is not None:
            self._coast_step(ego)
        self.steps += 1
        return self.occupancy()

    # ------------------------------------------------------------------------------------------
    def _coast_points(self) -> np.ndarray:
        """(5, k) float64: every cell with dynamic mass as a point at its centre with its particles' mean velocity and its mass."""
        g, cfg = self.geometry, self.config
        c = np.flatnonzero(self.dynamic > cfg.coast_min_mass)
        out = np.empty((5, len(c)))
        out[X] = (c % g.cols - g.sensor_col) * g.resolution_m
        out[Y] = (c // g.cols - g.sensor_row) * g.resolution_m
        if len(c) and self.particles.shape[1]:
            m, vx, vy = self._cell_velocity(self.particles, float(cfg.velocity_min_age))
            # A cell's particles are biased by where they came from (the fast ones run ahead to an
            # object's front): each connected patch of dynamic mass moves on as one, at its mean
            # velocity -- or stands, where that velocity is below static_speed_mps.
            labels, k = ndimage.label((self.dynamic > cfg.coast_object_mass).reshape(g.shape), structure=np.ones((3, 3)))
            if k:
                lab = labels.ravel()
                inside = lab > 0
                li, mi = lab[inside], m[inside]
                mass = np.bincount(li, mi, minlength=k + 1)
                safe = np.where(mass > 0, mass, 1.0)
                mvx = np.bincount(li, mi * vx[inside], minlength=k + 1) / safe
                mvy = np.bincount(li, mi * vy[inside], minlength=k + 1) / safe
                stands = mvx * mvx + mvy * mvy < cfg.static_speed_mps**2
                mvx[stands], mvy[stands] = 0.0, 0.0
                vx[inside], vy[inside] = mvx[li], mvy[li]
            out[VX], out[VY] = vx[c], vy[c]
        else:
            out[VX:VY + 1] = 0.0
        out[W] = self.dynamic[c]
        return out

    def _coast_step(self, ego: np.ndarray) -> None:
        """Blanked frame: the coast points carried by the egomotion and moved on at their velocities."""
        C, cfg = self._coast, self.config
        if np.any(ego != 0):
            c, s = math.cos(ego[2]), math.sin(ego[2])
            x, y, vx, vy = C[X].copy(), C[Y].copy(), C[VX].copy(), C[VY].copy()
            C[X], C[Y] = c * x - s * y + ego[0], s * x + c * y + ego[1]
            C[VX], C[VY] = c * vx - s * vy, s * vx + c * vy
        C[X] += C[VX] * cfg.frame_period_s
        C[Y] += C[VY] * cfg.frame_period_s
        C[W] *= self._survive

    def _coast_grid(self) -> np.ndarray:
        g, C = self.geometry, self._coast
        row, col, inside = g.cell_of(C[X], C[Y])
        n = g.rows * g.cols
        return np.minimum(np.bincount((row * g.cols + col)[inside], C[W][inside], minlength=n), 1.0)

    # ------------------------------------------------------------------------------------------
    def _locate(self) -> None:
        """Flat cell of every particle (``rows * cols`` for one off the grid, whose weight is zeroed)."""
        g, P = self.geometry, self.particles
        inv = np.float32(1.0 / g.resolution_m)
        # floor by truncation of positive numbers: shifted by _OFF cells (particles that far off are dropped anyway)
        col = (P[X] * inv + np.float32(g.sensor_col + 0.5 + _OFF)).astype(np.int64) - _OFF
        row = (P[Y] * inv + np.float32(g.sensor_row + 0.5 + _OFF)).astype(np.int64) - _OFF
        inside = (row >= 0) & (row < g.rows) & (col >= 0) & (col < g.cols)
        n = g.rows * g.cols
        self.cells = np.where(inside, row * g.cols + col, n)
        P[W, ~inside] = 0.0

    def _cell_sums(self, values: np.ndarray) -> np.ndarray:
        n = self.geometry.rows * self.geometry.cols
        return np.bincount(self.cells, values, minlength=n + 1)[:n]

    def _warp_grids(self, ego: np.ndarray) -> None:
        """Static and free masses resampled bilinearly from the previous sensor frame into this one."""
        g = self.geometry
        c, s = math.cos(ego[2]), math.sin(ego[2])
        x, y = self._centres
        # source point in frame t-1 of each cell centre of frame t: p_{t-1} = R^T (p_t - d)
        px, py = x - ego[0], y - ego[1]
        sx, sy = c * px + s * py, -s * px + c * py
        fc = sx / g.resolution_m + g.sensor_col
        fr = sy / g.resolution_m + g.sensor_row
        c0, r0 = np.floor(fc).astype(np.int64), np.floor(fr).astype(np.int64)
        ax, ay = fc - c0, fr - r0
        grids = np.stack([self.static, self.free])
        out = np.zeros_like(grids)
        for dr, dc, wgt in ((0, 0, (1 - ax) * (1 - ay)), (0, 1, ax * (1 - ay)), (1, 0, (1 - ax) * ay), (1, 1, ax * ay)):
            rr, cc = r0 + dr, c0 + dc
            ok = (rr >= 0) & (rr < g.rows) & (cc >= 0) & (cc < g.cols)
            flat = np.where(ok, rr * g.cols + cc, 0)
            out += grids[:, flat] * np.where(ok, wgt, 0.0)
        self.static, self.free = out[0], out[1]

    def _predict(self, ego: np.ndarray, observed: bool) -> None:
        cfg, P = self.config, self.particles
        dt = np.float32(cfg.frame_period_s)
        moved = bool(np.any(ego != 0))
        if P.shape[1]:
            if moved:  # p_t = R p_{t-1} + d; velocities turn with the frame
                c, s = np.float32(math.cos(ego[2])), np.float32(math.sin(ego[2]))
                x, y, vx, vy = P[X].copy(), P[Y].copy(), P[VX].copy(), P[VY].copy()
                P[X] = c * x - s * y + np.float32(ego[0])
                P[Y] = s * x + c * y + np.float32(ego[1])
                P[VX] = c * vx - s * vy
                P[VY] = s * vx + c * vy
            pos, vel = P[X:Y + 1], P[VX:VY + 1]
            if cfg.process_noise_accel > 0:  # white-noise acceleration a: dv = a dt, dp = (v + dv / 2) dt
                dv = self.rng.standard_normal((2, P.shape[1]), dtype=np.float32)
                dv *= np.float32(cfg.process_noise_accel * cfg.frame_period_s)
                step = dv * np.float32(0.5)
                step += vel
                step *= dt
                pos += step
                vel += dv
            else:
                pos += vel * dt
            P[W] *= np.float32(self._survive)
            self._locate()
            self.dynamic = self._cell_sums(P[W])
        # The grid's masses: one frame after an update, resampled bilinearly (the update sharpens them
        # again); through blanked frames, the masses of the latest update carried by the egomotion
        # chained since, nearest-cell in one resample (no blur, no drift, however long the run).
        self._chain = se2.compose(ego, self._chain)
        self._since += 1
        if observed and self._since == 1:
            if moved:
                self._warp_grids(ego)
            self.static *= self._static_keep
            self.free *= self._free_keep
        else:
            static, free = self._snapshot
            if np.any(self._chain != 0):
                static, free = self._warper.warp(np.stack([static, free]).reshape((2,) + self.geometry.shape), self._chain).reshape(2, -1)
            self.static = static * self._static_keep**self._since
            self.free = free * self._free_keep**self._since
        self._fit_masses()

    def _fit_masses(self) -> None:
        """Make every cell's masses add up to at most 1: a cell's particles hold at most all of it (scaled
        down), what moves in displaces static mass, and occupied mass displaces free mass."""
        m_d = self.dynamic
        over = m_d > 1.0
        if over.any():
            scale = np.ones(len(m_d) + 1)
            scale[:-1][over] = 1.0 / m_d[over]
            self.particles[W] *= scale[self.cells].astype(np.float32)
            m_d[over] = 1.0
        np.clip(self.static, 0.0, 1.0 - m_d, out=self.static)
        np.clip(self.free, 0.0, np.maximum(1.0 - self.static - m_d, 0.0), out=self.free)

    def _update(self, obs: np.ndarray) -> None:
        cfg = self.config
        vis = obs[0].ravel() > 0
        occ = vis & (obs[1].ravel() > 0)
        z_o = np.where(occ, cfg.occupied_mass, 0.0)
        z_f = np.where(vis & ~occ, cfg.free_mass, 0.0)
        z_u = 1.0 - z_o - z_f
        m_s, m_d, m_f = self.static, self.dynamic, self.free
        m_o = m_s + m_d
        m_u = np.maximum(1.0 - m_o - m_f, 0.0)
        if cfg.combination == "dempster":  # the conflict (occupied seen free, free seen occupied) normalised away
            norm = 1.0 / (1.0 - (m_o * z_f + m_f * z_o))
            keep = (z_o + z_u) * norm  # factor of every occupied mass (static and each particle)
            self.free = (m_f * (z_f + z_u) + m_u * z_f) * norm
            born = m_u * z_o * norm
        elif cfg.combination == "hit":  # a hit in cells believed free is newborn mass; occupied seen free: Dempster's
            norm = 1.0 / (1.0 - m_o * z_f)
            keep = (z_o + z_u) * norm
            self.free = (m_f * (z_f + z_u) + m_u * z_f) * norm
            born = (m_u + m_f) * z_o * norm
        else:  # "measurement": the conflict goes to what the sensor says (a hit in free space is newborn mass)
            keep = z_o + z_u
            self.free = m_f * (z_f + z_u) + (m_u + m_o) * z_f
            born = (m_u + m_f) * z_o
        self.static = m_s * keep
        P = self.particles
        if P.shape[1]:
            P[W] *= np.append(keep, 0.0)[self.cells].astype(np.float32)
            P[AGE] += 1.0
            # What stands still is static: the particles of a cell whose mean velocity is within
            # static_mahalanobis of zero (by their own spread) or below static_speed_mps hand their
            # weight over to the cell's static mass (a wall's particles slide along it both ways).
            # Judged on the particles that have seen two updates, once they hold most of the cell's mass:
            # a newborn cloud's spread would call anything still.
            m_all = self.dynamic * keep  # the cell sums of the weights just scaled
            m, vx, vy, var = self._cell_velocity(P, min_age=2.0, moments=True)
            d2 = (vx * vx + vy * vy) / np.maximum(0.5 * var, 1e-6)
            slow = vx * vx + vy * vy < cfg.static_speed_mps**2
            still = (m > 0.5 * m_all) & (m_all > 0) & (slow | (d2 < cfg.static_mahalanobis))
            handed = np.where(still, self._transfer, 0.0)
            P[W] *= (1.0 - np.append(handed, 0.0))[self.cells].astype(np.float32)
            self.static += handed * m_all
            # Newborn mass in a standing cell is static too (the particles that left it were the wrong guesses).
            to_static = np.where(still, 1.0, cfg.birth_static_fraction)
        else:
            to_static = np.full(len(born), cfg.birth_static_fraction)
        self.static += to_static * born
        self._resample(born * (1.0 - to_static))

    def _resample(self, born: np.ndarray) -> None:
        """Systematic resampling of the persistent particles and birth of new ones, ``particles`` in all."""
        cfg, g, rng = self.config, self.geometry, self.rng
        P = self.particles
        n = cfg.particles
        w_p = float(P[W].sum(dtype=np.float64)) if P.shape[1] else 0.0
        w_b = float(born.sum())
        if w_p + w_b <= 0.0:
            self.particles = np.zeros((ROWS, 0), np.float32)
            self.cells = np.zeros(0, np.int64)
            self.dynamic = np.zeros_like(self.dynamic)
            return
        n_b = n if w_p <= 0.0 else min(int(round(n * w_b / (w_p + w_b))), int(n * cfg.max_birth_fraction))
        n_p = n - n_b if w_p > 0.0 else 0
        if w_b <= 0.0:
            n_b = 0
        out = np.empty((ROWS, n_p + n_b), np.float32)
        cells = np.empty(n_p + n_b, np.int64)
        if n_p > 0:
            sel = np.repeat(np.arange(P.shape[1]), systematic_counts(P[W], n_p, rng.random()))
            np.take(P, sel, axis=1, out=out[:, :n_p])
            out[W, :n_p] = np.float32(w_p / n_p)
            np.take(self.cells, sel, out=cells[:n_p])
        if n_b > 0:
            counts = systematic_counts(born, n_b, rng.random())
            cell = np.repeat(np.arange(len(born)), counts)
            new = out[:, n_p:]
            res = g.resolution_m
            u = rng.random((2, n_b), dtype=np.float32) - np.float32(0.5)
            new[X] = (cell % g.cols - g.sensor_col + u[0]) * res
            new[Y] = (cell // g.cols - g.sensor_row + u[1]) * res
            new[VX:VY + 1] = rng.standard_normal((2, n_b), dtype=np.float32) * np.float32(cfg.birth_speed_std_mps)
            new[W] = (born[cell] / counts[cell]).astype(np.float32)
            new[AGE] = 0.0
            cells[n_p:] = cell
        self.particles, self.cells = out, cells
        self.dynamic = self._cell_sums(out[W])
        self._fit_masses()  # resampling moves mass between cells at random: keep each cell's masses within 1

    # ------------------------------------------------------------------------------------------
    def masses(self) -> dict[str, np.ndarray]:
        """The cell masses now, each (rows, cols) float64: ``static``, ``dynamic``, ``free``, ``unknown`` (they add up to 1)."""
        g = self._need_geometry()
        shape = g.shape
        unknown = np.maximum(1.0 - self.static - self.dynamic - self.free, 0.0)
        return {"static": self.static.reshape(shape).copy(), "dynamic": self.dynamic.reshape(shape).copy(),
                "free": self.free.reshape(shape).copy(), "unknown": unknown.reshape(shape)}

    def _cell_velocity(self, P: np.ndarray, min_age: float = 0.0, moments: bool = False) -> tuple[np.ndarray, ...]:
        """Per flat cell: the weight of the particles at least ``min_age`` updates old and their weighted mean
        velocity (m, vx, vy); with ``moments`` also the variance of the velocity (the trace of its covariance)."""
        w = P[W] if min_age <= 0 else np.where(P[AGE] >= min_age, P[W], np.float32(0.0))
        m = self._cell_sums(w)
        safe = np.where(m > 0, m, 1.0)
        wx, wy = w * P[VX], w * P[VY]
        vx, vy = self._cell_sums(wx) / safe, self._cell_sums(wy) / safe
        if not moments:
            return m, vx, vy
        var = self._cell_sums(wx * P[VX] + wy * P[VY]) / safe - vx * vx - vy * vy
        return m, vx, vy, var

    def velocity(self) -> tuple[np.ndarray, np.ndarray]:
        """(vx, vy), each (rows, cols), m/s in the current sensor frame: the weighted mean velocity of each
        cell's particles that have survived ``velocity_min_age`` updates (0 where there are none)."""
        g = self._need_geometry()
        if not self.particles.shape[1]:
            return np.zeros(g.shape), np.zeros(g.shape)
        _, vx, vy = self._cell_velocity(self.particles, float(self.config.velocity_min_age))
        return vx.reshape(g.shape), vy.reshape(g.shape)

    def occupancy(self) -> np.ndarray:
        """(rows, cols) float32: static plus dynamic mass, plus ``unknown_occupancy`` of the unknown mass.

        On a blanked frame with ``coast = "cell-mean"`` the dynamic mass is that of the coast points
        (each cell's dynamic mass at the latest observed frame, moved on at its mean velocity)."""
        g = self._need_geometry()
        dynamic = self._coast_grid() if (self._blanked and self._coast is not None) else self.dynamic
        occ = np.minimum(self.static + dynamic, 1.0)
        unknown = np.maximum(1.0 - occ - self.free, 0.0)
        p = occ + self.config.unknown_occupancy * unknown
        return np.clip(p, 0.0, 1.0).astype(np.float32).reshape(g.shape)

    def _need_geometry(self) -> GridGeometry:
        if self.geometry is None:
            raise RuntimeError("DogmaTracker: call reset(geometry) first")
        return self.geometry
