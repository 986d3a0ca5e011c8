"""3D box tracking of external detections, AB3DMOT-style (Weng et al., IROS 2020), in the world or the lidar frame.

Each track is a Kalman filter on ``[x, y, z, yaw, l, w, h, vx, vy, vz]`` (box centre and size in
metres, yaw radians, velocity m/s) with a constant-velocity model for the centre and constant yaw
and size; the measurement is the detected box ``[x, y, z, yaw, l, w, h]``.  The equations are
``filterpy.kalman.KalmanFilter``'s (Joseph-form update; a test checks they agree) but all tracks
are stepped at once with stacked arrays, so a frame of 50 objects costs well under 2 ms.  Per frame:
predict all tracks, associate detections by the Mahalanobis distance of the box centre (innovation
covariance of the filter, chi-square gate with 3 degrees of freedom; Hungarian or greedy), update
(a detected heading more than 90 degrees from the track's is flipped by 180 degrees first, since a
box's front and back look alike), start a track per unmatched detection, drop tracks unseen for
more than ``max_age`` frames.  Tracks with ``min_hits`` detections that were updated this frame are
reported, as in AB3DMOT; with ``report_min_mean_score`` only those whose detections so far score
that much on average (a causal form of AB3DMOT's trajectory-score threshold: a false positive
rarely scores high frame after frame).

Score-aware rules (off by default; ``baselines/presets/kitti_pointrcnn_car.json`` turns them on for
PointRCNN cars, ``baselines.calibrate`` fits them on a labelled tuning sequence): ``confirm_log_odds``
reports a track while its *existence log-odds* -- the sum of its detections' log-odds of being real,
``score_scale * (score - score_offset)``, with ``miss_log_odds`` for each frame without one, capped at
``max_log_odds`` -- reach the threshold, so a strong detection is reported from its first frame and a
run of weak ones never (a sequential likelihood-ratio track score); ``score_noise_slope`` makes R
smaller for confident detections, whose boxes are the more accurate; ``output_box="detection"``
reports the matched detection's box instead of the filter's.  ``per_type`` gives one object type its
own settings (e.g. pedestrians' motion models in the world frame).

Ego-compensation: given the lidar's pose in a world frame for every frame (``poses``, (N, 4, 4)
``T_world_lidar``: from a pose file or KISS-ICP), detections are carried into the world frame and
tracked there, with the *world* process noise (``world_accel_std``: the objects' own accelerations
only) and a new track's velocity prior of zero in the world (a parked car stands still); the
filtered boxes are carried back into each frame's lidar frame (and then the camera frame) for
output.  Without poses, tracking is in the moving lidar frame, as AB3DMOT does in the camera frame,
and the larger ``accel_std`` has to absorb the vehicle's own motion.

Detections of each object type are tracked separately; track ids are unique over types.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from trackcmp.atomic import write_text
from trackcmp.readers.kitti_tracking import BOX_DTYPE, KittiCalib, boxes_to_lidar, lidar_to_camera, observation_angle

from .association import associate, gate_threshold, mahalanobis_sq
from .kalman import mix_gaussians


class Box3DConfig(BaseModel):
    """Parameters of :class:`Box3DTracker` (SI units)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    frame_period_s: float = Field(0.1, gt=0, description="seconds between frames (KITTI: 10 Hz)")
    min_score: float | None = Field(None, description="detections scoring below this are dropped (None keeps all)")
    gate_probability: float = Field(0.999, gt=0, lt=1)
    association: str = Field("hungarian", pattern="^(hungarian|greedy)$")
    min_hits: int = Field(3, ge=1)
    max_age: int = Field(2, ge=0)
    birth_min_score: float | None = Field(
        None, description="detections scoring below this only continue tracks (second association stage), never start one"
    )
    report_min_mean_score: float | None = Field(
        None,
        description="report a track only while the mean score of the detections it was updated with is at least this "
        "(causal: the mean so far; AB3DMOT applies such a threshold to whole trajectories after the fact); None reports all",
    )
    report_coast_frames: int = Field(
        0, ge=0, description="also report a confirmed track for this many frames without a detection (its predicted box); 0 as AB3DMOT"
    )
    accel_std: float = Field(8.0, gt=0, description="white-noise acceleration of the motion relative to the moving lidar, m/s^2")
    world_accel_std: float = Field(3.0, gt=0, description="white-noise acceleration in the world frame (with poses), m/s^2")
    yaw_rate_std: float = Field(0.5, gt=0, description="random-walk yaw rate relative to the lidar, rad/s")
    world_yaw_rate_std: float = Field(0.3, gt=0, description="random-walk yaw rate in the world frame, rad/s")
    position_std: float = Field(0.3, gt=0, description="detected centre std, metres")
    yaw_std: float = Field(0.3, gt=0, description="detected heading std, radians")
    size_std: float = Field(0.15, gt=0, description="detected l/w/h std, metres")
    initial_speed_std: float = Field(10.0, gt=0, description="std of a new track's unknown velocity, m/s")
    motion_model: str = Field(
        "auto", pattern="^(cv|imm|auto)$",
        description="cv: one constant-velocity filter; imm: an IMM of a nearly-still CV filter (still_accel_std) and the CV filter; "
        "auto: imm in the world frame (where parked cars and waiting people are still), cv in the moving lidar frame (where nothing is)",
    )
    still_accel_std: float = Field(0.2, gt=0, description="white-noise acceleration of the IMM's nearly-still model, m/s^2")
    switch_probability: float = Field(0.05, gt=0, lt=1, description="IMM: probability per frame of switching model")
    still_model: str = Field(
        "both", pattern="^(static|slow|both)$",
        description="IMM's models besides CV: static (velocity reset to zero each frame, the centre wandering by still_accel_std * dt "
        "a frame: a parked car), slow (constant velocity with still_accel_std: a walker), or both",
    )
    still_prior: float = Field(0.8, gt=0, lt=1, description="IMM: a new track's probability of the nearly-still model")
    still_initial_speed_std: float = Field(
        0.5, gt=0, description="IMM: std of a new track's velocity in the nearly-still model, m/s (it is nearly still from birth)"
    )
    # Track existence from the detection scores (a sequential log-likelihood-ratio track score, Blackman and Popoli).
    score_offset: float = Field(0.0, description="a detection's log-odds of being real is score_scale * (score - score_offset)")
    score_scale: float = Field(1.0, gt=0, description="see score_offset (PointRCNN's scores are logits: scale 1)")
    confirm_log_odds: float | None = Field(
        None,
        description="report a track only while its existence log-odds (the sum of its detections' log-odds, miss_log_odds per "
        "frame without one, at most max_log_odds) reach this; None: off (min_hits alone confirms)",
    )
    miss_log_odds: float = Field(-1.0, le=0, description="existence log-odds added for a frame without a detection")
    max_log_odds: float = Field(10.0, gt=0, description="cap of the existence log-odds, so that a long track can still fade")
    output_box: str = Field(
        "filtered", pattern="^(filtered|detection)$",
        description="box reported for a track updated this frame: the filter's estimate or the detection it was updated with",
    )
    score_noise_slope: float = Field(
        0.0, ge=0,
        description="measurement noise falls with the detection score: every std of R is multiplied by "
        "exp(-score_noise_slope * (score - score_noise_ref)) (PointRCNN's centre error falls by about e^-0.2 per score unit); 0: one R for all",
    )
    score_noise_ref: float = Field(0.0, description="the score at which R is position_std, yaw_std, size_std (see score_noise_slope)")
    per_type: dict[str, dict] = Field(
        default_factory=dict,
        description="settings of one object type over the others, e.g. {\"Pedestrian\": {\"world_accel_std\": 1.0}} "
        "(its own motion models, noise and birth rules)",
    )

    def for_type(self, obj_type: str) -> "Box3DConfig":
        """The config of one object type: these settings with ``per_type[obj_type]`` over them (validated)."""
        over = self.per_type.get(obj_type)
        if not over:
            return self
        if "per_type" in over:
            raise ValueError(f"per_type[{obj_type!r}] cannot hold per_type")
        return Box3DConfig(**{**self.model_dump(exclude={"per_type"}), **over})

    def model_post_init(self, _ctx) -> None:
        for t in self.per_type:
            self.for_type(t)  # a bad override fails when the config is made, not mid-run


def _wrap(a):
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def _spd_inverse(S: np.ndarray) -> np.ndarray:
    """Inverses of a stack of symmetric positive definite matrices (..., n, n) through their Cholesky
    factors, row by row over the whole stack: for a frame's few hundred 7 x 7 innovation covariances
    this is faster than ``np.linalg.inv``, which it falls back to where a matrix is not positive definite."""
    try:
        L = np.linalg.cholesky(S)
    except np.linalg.LinAlgError:
        return np.linalg.inv(S)
    n = S.shape[-1]
    X = np.zeros(S.shape)  # L^-1 (lower triangular) by forward substitution
    r = 1.0 / np.diagonal(L, axis1=-2, axis2=-1)
    for i in range(n):
        X[..., i, i] = r[..., i]
        if i:
            X[..., i, :i] = -np.einsum("...k,...kj->...j", L[..., i, :i], X[..., :i, :i]) * r[..., i, None]
    return np.swapaxes(X, -1, -2) @ X  # S^-1 = L^-T L^-1


def _inv_det_3x3(A: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Inverses and determinants of a stack of 3 x 3 matrices (..., 3, 3) by the adjugate: for the
    few hundred tiny matrices of a frame this is several times cheaper than ``np.linalg.inv`` and ``det``."""
    a, b, c = A[..., 0, 0], A[..., 0, 1], A[..., 0, 2]
    d, e, f = A[..., 1, 0], A[..., 1, 1], A[..., 1, 2]
    g, h, i = A[..., 2, 0], A[..., 2, 1], A[..., 2, 2]
    adj = np.empty(A.shape)
    adj[..., 0, 0], adj[..., 0, 1], adj[..., 0, 2] = e * i - f * h, c * h - b * i, b * f - c * e
    adj[..., 1, 0], adj[..., 1, 1], adj[..., 1, 2] = f * g - d * i, a * i - c * g, c * d - a * f
    adj[..., 2, 0], adj[..., 2, 1], adj[..., 2, 2] = d * h - e * g, b * g - a * h, a * e - b * d
    det = a * adj[..., 0, 0] + b * adj[..., 1, 0] + c * adj[..., 2, 0]
    return adj / det[..., None, None], det


def box3d_model(config: Box3DConfig, world: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(F, Q, H, R) of the box filter; ``world`` picks the world-frame process noise."""
    c = config
    dt = c.frame_period_s
    F = np.eye(10)
    F[0, 7] = F[1, 8] = F[2, 9] = dt
    Q = np.zeros((10, 10))
    q = (c.world_accel_std if world else c.accel_std) ** 2
    for p, v in ((0, 7), (1, 8), (2, 9)):
        Q[p, p], Q[p, v], Q[v, p], Q[v, v] = q * dt**4 / 4, q * dt**3 / 2, q * dt**3 / 2, q * dt**2
    Q[3, 3] = ((c.world_yaw_rate_std if world else c.yaw_rate_std) * dt) ** 2
    Q[4:7, 4:7] = np.eye(3) * (0.01 * dt) ** 2  # sizes are constant; a trace of noise keeps P well-posed
    H = np.zeros((7, 10))
    H[np.arange(7), np.arange(7)] = 1
    R = np.diag([c.position_std**2] * 3 + [c.yaw_std**2] + [c.size_std**2] * 3)
    return F, Q, H, R


class Box3DTracker:
    """AB3DMOT-style tracker of boxes (N, 7) ``x y z l w h yaw`` in one frame of reference.

    world: the boxes are given in a world frame (ego-compensated), which selects the world process noise.

    With ``motion_model="imm"`` each track runs an interacting multiple model filter (Blom and
    Bar-Shalom) over two constant-velocity models that differ only in their process noise: a
    nearly-still one (``still_accel_std``: a parked car, a waiting pedestrian, a car keeping pace
    with the ego in the lidar frame) and the regular one; the model probabilities follow the
    likelihood of the detected centre.  All tracks and models are stepped at once as arrays
    ``x`` (N, M, 10), ``P`` (N, M, 10, 10), ``mu`` (N, M); with ``cv`` (M = 1) the steps are exactly
    the Kalman filter's.
    """

    def __init__(self, config: Box3DConfig | None = None, world: bool = False, first_id: int = 1):
        self.config = c = config or Box3DConfig()
        self.world = world
        self.F, Q, self.H, self.R = box3d_model(c, world)
        if c.motion_model == "imm" or (c.motion_model == "auto" and world):
            q_slow = box3d_model(c.model_copy(update={"accel_std": c.still_accel_std, "world_accel_std": c.still_accel_std}), world)[1]
            # At rest: the velocity is reset to zero each frame and the centre only wanders a little.
            F_static = self.F.copy()
            F_static[:3, 7:] = 0.0
            F_static[7:, 7:] = 0.0
            q_static = q_slow.copy()
            q_static[:3, 7:] = q_static[7:, :3] = 0.0
            q_static[:3, :3] = np.eye(3) * (c.still_accel_std * c.frame_period_s) ** 2
            q_static[7:, 7:] = np.eye(3) * c.still_initial_speed_std**2
            first = {"static": [(F_static, q_static)], "slow": [(self.F, q_slow)], "both": [(F_static, q_static), (self.F, q_slow)]}[c.still_model]
            models = first + [(self.F, Q)]
            self.Fs = np.stack([m[0] for m in models])
            self.Qs = np.stack([m[1] for m in models])
            k = len(models)
            p = c.switch_probability
            self.M = np.full((k, k), p / (k - 1))
            np.fill_diagonal(self.M, 1 - p)
            self.mu0 = np.array([c.still_prior / (k - 1)] * (k - 1) + [1 - c.still_prior])
        else:
            self.Fs, self.Qs, self.M, self.mu0 = self.F[None], Q[None], np.ones((1, 1)), np.ones(1)
        self.Q = Q
        self.gate = gate_threshold(c.gate_probability, 3)
        nm = len(self.mu0)
        self.xm = np.zeros((0, nm, 10))
        self.Pm = np.zeros((0, nm, 10, 10))
        self.mu = np.zeros((0, nm))
        self.x = np.zeros((0, 10))
        self.P = np.zeros((0, 10, 10))
        self.ids = np.zeros(0, np.int64)
        self.hits = np.zeros(0, np.int64)
        self.since_update = np.zeros(0, np.int64)
        self.score_sum = np.zeros(0)  # sum of the scores of the detections each track was started or updated with
        self.log_odds = np.zeros(0)  # existence log-odds (Box3DConfig.confirm_log_odds)
        self.next_id = int(first_id)

    def __len__(self) -> int:
        return len(self.x)

    @staticmethod
    def _measurement(boxes: np.ndarray) -> np.ndarray:
        """(M, 7) x y z l w h yaw -> measurement order x y z yaw l w h."""
        return boxes[:, [0, 1, 2, 6, 3, 4, 5]]

    def _add(self, boxes: np.ndarray, scores: np.ndarray) -> None:
        k = len(boxes)
        x = np.zeros((k, 10))
        x[:, :7] = self._measurement(boxes)
        P = np.zeros((k, 10, 10))
        P[:] = np.diag(list(np.diag(self.R)) + [self.config.initial_speed_std**2] * 3)
        nm = len(self.mu0)
        Pm = np.repeat(P[:, None], nm, 1)
        if nm > 1:
            Pm[:, :-1, 7:, 7:] = np.eye(3) * self.config.still_initial_speed_std**2
        self.xm = np.concatenate([self.xm, np.repeat(x[:, None], nm, 1)])
        self.Pm = np.concatenate([self.Pm, Pm])
        self.mu = np.concatenate([self.mu, np.tile(self.mu0, (k, 1))])
        self.x = np.concatenate([self.x, x])
        self.P = np.concatenate([self.P, P])
        self.ids = np.concatenate([self.ids, np.arange(self.next_id, self.next_id + k)])
        self.next_id += k
        self.hits = np.concatenate([self.hits, np.ones(k, np.int64)])
        self.since_update = np.concatenate([self.since_update, np.zeros(k, np.int64)])
        self.score_sum = np.concatenate([self.score_sum, scores])
        self.log_odds = np.concatenate([self.log_odds, np.minimum(self._det_log_odds(scores), self.config.max_log_odds)])

    def _det_log_odds(self, scores: np.ndarray) -> np.ndarray:
        """A detection's log-odds of being a real object (+inf for detections without a score)."""
        c = self.config
        with np.errstate(invalid="ignore"):
            return np.where(np.isinf(scores), np.inf, c.score_scale * (scores - c.score_offset))

    def _unwrap_yaw(self) -> None:
        """Headings of all models within pi of model 0's, so that mixing averages them correctly."""
        if self.xm.shape[1] > 1 and len(self.xm):
            ref = self.xm[:, :1, 3]
            self.xm[..., 3] = ref + _wrap(self.xm[..., 3] - ref)

    def _combine(self) -> None:
        """The tracks' combined estimate (x, P) from the models' (moment matching)."""
        self._unwrap_yaw()
        x, P = mix_gaussians(self.mu[:, None, :], self.xm, self.Pm)
        self.x, self.P = x[:, 0], P[:, 0]

    def _predict(self) -> None:
        if len(self.mu0) > 1:
            self._unwrap_yaw()
            # IMM mixing: c_j = sum_i M_ij mu_i, mu_i|j = M_ij mu_i / c_j.
            c = self.mu @ self.M
            mix = self.M[None] * self.mu[:, :, None] / np.maximum(c[:, None, :], 1e-300)  # (N, i, j)
            x0, P0 = mix_gaussians(np.swapaxes(mix, 1, 2), self.xm, self.Pm)
            self.xm, self.Pm, self.mu = x0, P0, c
        self.xm = np.einsum("mij,nmj->nmi", self.Fs, self.xm)
        self.Pm = self.Fs[None] @ self.Pm @ np.swapaxes(self.Fs, -1, -2)[None] + self.Qs[None]
        self.xm[..., 3] = _wrap(self.xm[..., 3])
        self._combine()

    def _measurement_noise(self, scores: np.ndarray) -> np.ndarray | None:
        """R (k, 1, 7, 7) of each detection (``score_noise_slope``), or None where every detection has ``self.R``."""
        c = self.config
        if not (c.score_noise_slope > 0 and np.all(np.isfinite(scores))):
            return None
        factor = np.exp(np.clip(-2.0 * c.score_noise_slope * (scores - c.score_noise_ref), -14.0, 14.0))
        return self.R[None, None] * factor[:, None, None, None]

    def _update(self, rows: np.ndarray, z: np.ndarray, R: np.ndarray | None = None) -> None:
        """Update of tracks ``rows`` with measurements z (k, 7): each model's Kalman update (as filterpy's,
        to rounding), then the model probabilities by the likelihood of the detected centre.
        R: optional (k, 1, 7, 7) measurement noise per detection (default ``self.R``)."""
        nm = len(self.mu0)
        x, P = self.xm[rows], self.Pm[rows]  # (k, M, 10), (k, M, 10, 10)
        R = self.R if R is None else R
        S = P[..., :7, :7] + R
        S_inv = _spd_inverse(S)
        K = P[..., :, :7] @ S_inv  # (k, M, 10, 7) = P H^T S^-1
        v = z[:, None, :] - x[..., :7]
        self.xm[rows] = x + np.einsum("kmij,kmj->kmi", K, v)
        # P - K H P: filterpy's Joseph form to rounding for this (optimal) gain, at a fifth of the cost;
        # symmetrised so that rounding cannot make it drift from symmetric.
        P = P - K @ P[..., :7, :]
        self.Pm[rows] = 0.5 * (P + np.swapaxes(P, -1, -2))
        if nm > 1:
            Sc, vc = S[..., :3, :3], v[..., :3]
            Sc_inv, det = _inv_det_3x3(Sc)
            d2 = np.einsum("kmi,kmij,kmj->km", vc, Sc_inv, vc)
            log_l = -0.5 * d2 - 0.5 * np.log(det)
            log_w = log_l + np.log(np.maximum(self.mu[rows], 1e-300))
            w = np.exp(log_w - log_w.max(1, keepdims=True))
            self.mu[rows] = w / w.sum(1, keepdims=True)
        self._combine()

    def _associate(self, tracks: np.ndarray, dets: np.ndarray, boxes: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Gated assignment of detections ``dets`` to tracks ``tracks`` (indices): (matches (K, 2), free tracks, free detections)."""
        if len(tracks) == 0 or len(dets) == 0:
            return np.zeros((0, 2), np.int64), tracks, dets
        S = self.P[tracks, :3, :3] + self.R[:3, :3]
        a = associate(mahalanobis_sq(self.x[tracks, :3], S, boxes[dets, :3]), self.gate, self.config.association)
        m = np.stack([tracks[a.matches[:, 0]], dets[a.matches[:, 1]]], -1) if len(a.matches) else np.zeros((0, 2), np.int64)
        return m, tracks[a.unmatched_tracks], dets[a.unmatched_detections]

    def step(self, boxes: np.ndarray, scores: np.ndarray | None = None) -> list[tuple[int, np.ndarray, int]]:
        """One frame of boxes (M, 7) with their detection scores (M,) (None: all count as confident);
        returns reported tracks as (track id, box (7,), detection index).

        With ``birth_min_score`` the association has two stages (as ByteTrack): confident detections
        are assigned first and may start tracks; the others may only continue the tracks left over.
        """
        boxes = np.asarray(boxes, float).reshape(-1, 7)
        # Without scores every detection counts as confident and scores +inf (no score rule can drop it).
        det_scores = np.full(len(boxes), np.inf) if scores is None else np.asarray(scores, float).reshape(len(boxes))
        n = len(self.x)
        if n:
            self._predict()
        confident = np.ones(len(boxes), bool)
        if scores is not None and self.config.birth_min_score is not None:
            confident = det_scores >= self.config.birth_min_score
        m1, free_t, unmatched = self._associate(np.arange(n), np.flatnonzero(confident), boxes)
        m2, _, _ = self._associate(free_t, np.flatnonzero(~confident), boxes)
        matches = np.concatenate([m1, m2]).astype(np.int64)
        det_of = np.full(n, -1, np.int64)
        if len(matches):
            ti, di = matches[:, 0], matches[:, 1]
            z = self._measurement(boxes[di])
            # Front and back of a box look alike: take the heading nearest the track's.
            d = _wrap(z[:, 3] - self.x[ti, 3])
            d = np.where(np.abs(d) > np.pi / 2, _wrap(d + np.pi), d)
            z[:, 3] = self.x[ti, 3] + d
            self._update(ti, z, self._measurement_noise(det_scores[di]))
            self.xm[ti, :, 3] = _wrap(self.xm[ti, :, 3])
            self.x[ti, 3] = _wrap(self.x[ti, 3])
            self.hits[ti] += 1
            self.score_sum[ti] += det_scores[di]
            self.log_odds[ti] = np.minimum(self.log_odds[ti] + self._det_log_odds(det_scores[di]), self.config.max_log_odds)
            det_of[ti] = di
        self.log_odds[:n][det_of < 0] += self.config.miss_log_odds
        self.since_update[:n] += 1
        self.since_update[det_of >= 0] = 0
        if len(unmatched):
            self._add(boxes[unmatched], det_scores[unmatched])
            det_of = np.concatenate([det_of, unmatched])
        shown = (self.since_update <= self.config.report_coast_frames) & (self.hits >= self.config.min_hits)
        if self.config.report_min_mean_score is not None:
            shown &= self.score_sum >= self.config.report_min_mean_score * self.hits
        if self.config.confirm_log_odds is not None:
            shown &= self.log_odds >= self.config.confirm_log_odds
        report = np.flatnonzero(shown)
        est = self.x[:, [0, 1, 2, 4, 5, 6, 3]]
        if self.config.output_box == "detection":
            seen = det_of >= 0
            est = est.copy()
            est[seen] = boxes[det_of[seen]]
            # the detection's heading, turned by pi where the track's front is the detection's back
            flip = np.abs(_wrap(est[seen, 6] - self.x[seen, 3])) > np.pi / 2
            est[np.flatnonzero(seen)[flip], 6] = _wrap(est[np.flatnonzero(seen)[flip], 6] + np.pi)
        out = [(int(self.ids[i]), est[i].copy(), int(det_of[i])) for i in report]
        keep = self.since_update <= self.config.max_age
        if not keep.all():
            self.x, self.P, self.ids = self.x[keep], self.P[keep], self.ids[keep]
            self.xm, self.Pm, self.mu = self.xm[keep], self.Pm[keep], self.mu[keep]
            self.hits, self.since_update, self.score_sum = self.hits[keep], self.since_update[keep], self.score_sum[keep]
            self.log_odds = self.log_odds[keep]
        return out


# ---------------------------------------------------------------------------------------------
def transform_boxes(boxes7: np.ndarray, T: np.ndarray) -> np.ndarray:
    """Boxes (N, 7) carried by the rigid transform T (4, 4): centre moved, heading rotated about z.

    The heading is that of the rotated length axis projected onto the ground plane; the small roll
    and pitch of a vehicle's pose do not tilt the box.
    """
    b = np.asarray(boxes7, float).reshape(-1, 7).copy()
    if len(b) == 0:
        return b
    R, t = T[:3, :3], T[:3, 3]
    b[:, :3] = b[:, :3] @ R.T + t
    d = np.stack([np.cos(b[:, 6]), np.sin(b[:, 6]), np.zeros(len(b))], axis=-1) @ R.T
    b[:, 6] = np.arctan2(d[:, 1], d[:, 0])
    return b


def lidar_poses(poses: np.ndarray, calib: KittiCalib, frame: str = "lidar") -> np.ndarray:
    """``T_world_lidar`` (N, 4, 4) from poses of the lidar (``frame="lidar"``, as ``trackcmp odometry``
    writes them) or of the rectified camera (``frame="camera"``, as KITTI odometry ground truth)."""
    P = np.asarray(poses, float)
    if P.ndim != 3 or P.shape[1:] != (4, 4):
        raise ValueError(f"poses must be (N, 4, 4) matrices; got shape {P.shape}")
    if frame == "lidar":
        return P
    if frame == "camera":
        return P @ calib.velo_to_rect
    raise ValueError(f"pose frame must be 'lidar' or 'camera'; got {frame!r}")


def track_detections(
    detections: np.ndarray, calib: KittiCalib, config: Box3DConfig | None = None, types=None, poses: np.ndarray | None = None
) -> np.ndarray:
    """Track KITTI detections (BOX_DTYPE) of every type (or ``types``); results as BOX_DTYPE rows.

    poses: optional (N, 4, 4) ``T_world_lidar`` per frame (see :func:`lidar_poses`): track in the
    world frame (ego-compensated).  Result rows carry the track id, the filtered box in each frame's
    rectified camera coordinates, the detection's 2D box and score; ids are unique across types.
    """
    config = config or Box3DConfig()
    dets = detections
    if types is not None:
        dets = dets[np.isin(dets["type"], list(types))]
    last = int(dets["frame"].max(initial=-1))
    if poses is not None:
        poses = np.asarray(poses, float)
        if len(poses) <= last:
            raise ValueError(f"{len(poses)} poses for detections up to frame {last}: need one pose per frame")
        if not np.all(np.isfinite(poses[: last + 1])):
            raise ValueError("the poses hold NaN or infinite values")
        inverse = np.linalg.inv(poses)
    rows = []
    next_id = 1
    for obj_type in sorted(set(dets["type"].tolist())):
        cfg = config.for_type(obj_type)
        d = dets[dets["type"] == obj_type]
        if cfg.min_score is not None:
            d = d[d["score"] >= cfg.min_score]
        boxes = boxes_to_lidar(d, calib)
        frames = d["frame"]
        order = np.argsort(frames, kind="stable")
        bounds = np.searchsorted(frames[order], np.arange(last + 2))
        tracker = Box3DTracker(cfg, world=poses is not None, first_id=next_id)
        last_det: dict[int, int] = {}  # track id -> row of d it was last updated with (a coasting track keeps its image box)
        for f in range(last + 1):
            sel = order[bounds[f] : bounds[f + 1]]
            b = boxes[sel] if poses is None else transform_boxes(boxes[sel], poses[f])
            out = tracker.step(b, d["score"][sel])
            if not out:
                continue
            est = np.array([o[1] for o in out])
            if poses is not None:
                est = transform_boxes(est, inverse[f])
            cam = lidar_to_camera(est, calib)
            r = np.zeros(len(out), BOX_DTYPE)
            for tid, _, j in out:
                if j >= 0:
                    last_det[tid] = int(sel[j])
            src = d[[last_det[o[0]] for o in out]]
            r["frame"], r["track_id"], r["type"] = f, [o[0] for o in out], obj_type
            r["truncated"], r["occluded"] = -1, -1
            r["alpha"] = observation_angle(cam[:, 0], cam[:, 2], cam[:, 3])
            r["bbox"] = src["bbox"]
            r["h"], r["w"], r["l"] = est[:, 5], est[:, 4], est[:, 3]
            r["x"], r["y"], r["z"], r["ry"] = cam.T
            r["score"] = src["score"]
            rows.append(r)
        next_id = tracker.next_id
    out = np.concatenate(rows) if rows else np.zeros(0, BOX_DTYPE)
    return out[np.lexsort((out["track_id"], out["frame"]))] if len(out) else out


def trajectory_score_filter(results: np.ndarray, min_mean_score: float) -> np.ndarray:
    """Results (BOX_DTYPE) without the tracks whose rows score below ``min_mean_score`` on average.

    AB3DMOT's post-processing (its per-class thresholds, e.g. 3.24 for PointRCNN cars, chosen on its
    validation split): it needs each whole track, so it is hindsight, not something a tracker can do
    online (:attr:`Box3DConfig.report_min_mean_score` is the online form).
    """
    if len(results) == 0:
        return results
    ids, inverse = np.unique(results["track_id"], return_inverse=True)
    mean = np.bincount(inverse, weights=results["score"]) / np.bincount(inverse)
    return results[mean[inverse] >= min_mean_score]


def format_result_line(r) -> str:
    """One KITTI tracking result line: frame id type truncated occluded alpha bbox(4) h w l x y z ry score."""
    b = r["bbox"]
    return (
        f"{int(r['frame'])} {int(r['track_id'])} {r['type']} {int(r['truncated'])} {int(r['occluded'])} {float(r['alpha']):.6f} "
        f"{b[0]:.4f} {b[1]:.4f} {b[2]:.4f} {b[3]:.4f} {float(r['h']):.6f} {float(r['w']):.6f} {float(r['l']):.6f} "
        f"{float(r['x']):.6f} {float(r['y']):.6f} {float(r['z']):.6f} {float(r['ry']):.6f} {float(r['score']):.6f}"
    )


def write_results(path, results: np.ndarray) -> Path:
    """Write results in the KITTI tracking format, atomically (temp file, then rename)."""
    return write_text(path, "".join(format_result_line(r) + "\n" for r in results))
