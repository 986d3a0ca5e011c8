"""Kalman filters for object centroids in the world frame: x = [px, py, vx, vy] (m, m, m/s, m/s).

Two banks of filters, one per motion model, with one interface (``add``, ``remove``, ``predict``,
``update``, ``positions``, ``position_covs``, ``innovation_covs``):

* :class:`ConstantVelocityBank` -- constant velocity with white-noise acceleration.  The equations
  are exactly those of ``filterpy.kalman.KalmanFilter`` with the matrices of :func:`cv_model`
  (Joseph-form update; the test suite checks the two agree), but all tracks are stepped at once
  with stacked numpy arrays: a Python filter object per track would cost ~20 us each per frame,
  and the 50-object budget is 2 ms for the whole frame.
* :class:`IMMBank` -- going beyond: an IMM per track mixing a nearly-still model, the
  constant-velocity model and a manoeuvring (high-noise) CV model, so that pedestrians who stop and
  cars that brake are followed without inflating every track's noise; the equations are
  ``filterpy.kalman.IMMEstimator``'s (:class:`FilterpyIMMBank`, one estimator per track, is the
  reference a test holds it to), stepped for all tracks at once.
* :class:`ManoeuvreIMMBank` -- a vectorised IMM over CV and a manoeuvre model on the common state
  ``[px, py, vx, vy, ax, ay, w]``: constant acceleration (``imm-ca``) or constant turn rate and
  velocity (``imm-ctrv``, an extended Kalman filter), so that a car turning at a crossing is
  predicted along its arc rather than off on its tangent.

Q and R are tied to the frame period ``dt`` (seconds): ``Q = G G^T sigma_a^2`` with
``G = [dt^2/2, dt]`` per axis (white-noise acceleration of std ``sigma_a`` m/s^2) and
``R = sigma_z^2 I`` (centroid std ``sigma_z`` m).
"""

from __future__ import annotations

import sys

import numpy as np
from filterpy.kalman import IMMEstimator, KalmanFilter

H = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0]])


def cv_model(dt: float, accel_std: float, meas_std: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(F, Q, H, R) of the constant-velocity model for a frame period of ``dt`` seconds."""
    if not (dt > 0):
        raise ValueError(f"frame period dt must be positive seconds; got {dt}")
    F = np.eye(4)
    F[0, 2] = F[1, 3] = dt
    q = accel_std**2
    Q = np.zeros((4, 4))
    for p, v in ((0, 2), (1, 3)):
        Q[p, p] = q * dt**4 / 4
        Q[p, v] = Q[v, p] = q * dt**3 / 2
        Q[v, v] = q * dt**2
    R = np.eye(2) * meas_std**2
    return F, Q, H.copy(), R


def initial_state(z: np.ndarray, meas_std: float, speed_std: float) -> tuple[np.ndarray, np.ndarray]:
    """State and covariance of a track born at measured position(s) z (k, 2): unknown velocity, mean 0."""
    z = np.atleast_2d(np.asarray(z, float))
    x = np.zeros((len(z), 4))
    x[:, :2] = z
    P = np.zeros((len(z), 4, 4))
    P[:, 0, 0] = P[:, 1, 1] = meas_std**2
    P[:, 2, 2] = P[:, 3, 3] = speed_std**2
    return x, P


def mix_gaussians(weights: np.ndarray, means: np.ndarray, covs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Moment-matched Gaussian mixtures, as batched matmuls: for every track n and output j,
    ``x_j = sum_i w_ji m_i`` and ``P_j = sum_i w_ji (C_i + (m_i - x_j)(m_i - x_j)^T)``.

    weights (N, J, M), means (N, M, d), covs (N, M, d, d) -> (N, J, d), (N, J, d, d).  An IMM's mixed
    starts are J = M outputs with the mixing weights; its combined estimate is J = 1 with mu.
    """
    n, m, dim = means.shape
    x = weights @ means
    d = means[:, None] - x[:, :, None]  # (N, J, M, d)
    spread = np.swapaxes(d * weights[..., None], -1, -2) @ d  # sum_i w_ji d d^T
    return x, (weights @ covs.reshape(n, m, dim * dim)).reshape(n, -1, dim, dim) + spread


def make_cv_filter(z, dt: float, accel_std: float, meas_std: float, speed_std: float) -> KalmanFilter:
    """A ``filterpy`` constant-velocity filter born at position z (2,)."""
    F, Q, Hm, R = cv_model(dt, accel_std, meas_std)
    kf = KalmanFilter(dim_x=4, dim_z=2)
    x, P = initial_state(z, meas_std, speed_std)
    kf.x, kf.P = x[0].reshape(4, 1), P[0]
    kf.F, kf.Q, kf.H, kf.R = F, Q, Hm, R
    return kf


class _StackedEstimate:
    """The read-out of a bank whose per-track estimate is stacked as ``x`` (N, 4) = [x, y, vx, vy] and
    ``P`` (N, 4, 4), with measurement noise ``R`` (2, 2): what the tracker's association and rendering read."""

    def positions(self) -> np.ndarray:
        return self.x[:, :2]

    def velocities(self) -> np.ndarray:
        return self.x[:, 2:]

    def position_covs(self) -> np.ndarray:
        return self.P[:, :2, :2]

    def innovation_covs(self) -> np.ndarray:
        return self.position_covs() + self.R


class ConstantVelocityBank(_StackedEstimate):
    """All tracks' constant-velocity filters as stacked arrays (N, 4) and (N, 4, 4)."""

    def __init__(self, dt: float, accel_std: float, meas_std: float, speed_std: float):
        self.F, self.Q, self.H, self.R = cv_model(dt, accel_std, meas_std)
        self.meas_std, self.speed_std = float(meas_std), float(speed_std)
        self.x = np.zeros((0, 4))
        self.P = np.zeros((0, 4, 4))

    def __len__(self) -> int:
        return len(self.x)

    def add(self, z: np.ndarray) -> None:
        x, P = initial_state(z, self.meas_std, self.speed_std)
        self.x = np.concatenate([self.x, x])
        self.P = np.concatenate([self.P, P])

    def remove(self, keep: np.ndarray) -> None:
        self.x, self.P = self.x[keep], self.P[keep]

    def predict(self) -> None:
        if len(self.x):
            self.x = self.x @ self.F.T
            self.P = self.F @ self.P @ self.F.T + self.Q

    def update(self, rows: np.ndarray, z: np.ndarray) -> None:
        """Kalman update of tracks ``rows`` with measured positions z (k, 2), Joseph form as filterpy."""
        if len(rows) == 0:
            return
        x, P = self.x[rows], self.P[rows]
        S = P[:, :2, :2] + self.R
        det = S[:, 0, 0] * S[:, 1, 1] - S[:, 0, 1] * S[:, 1, 0]
        S_inv = np.stack([np.stack([S[:, 1, 1], -S[:, 0, 1]], -1), np.stack([-S[:, 1, 0], S[:, 0, 0]], -1)], -2) / det[:, None, None]
        K = P[:, :, :2] @ S_inv  # (k, 4, 2) = P H^T S^-1
        v = np.asarray(z, float) - x[:, :2]
        self.x[rows] = x + np.einsum("kij,kj->ki", K, v)
        I_KH = np.eye(4) - K @ self.H
        self.P[rows] = I_KH @ P @ np.swapaxes(I_KH, 1, 2) + K @ self.R @ np.swapaxes(K, 1, 2)


class _StillCVManoeuvre:
    """The models of the ``imm`` option: {nearly still, CV, manoeuvring CV} with their Markov matrix and prior."""

    def __init__(self, dt: float, accel_std: float, meas_std: float, speed_std: float, manoeuvre_factor: float = 4.0):
        self.dt = dt
        self.F, self.Q, self.H, self.R = cv_model(dt, accel_std, meas_std)
        _, self.Q_man, _, _ = cv_model(dt, accel_std * manoeuvre_factor, meas_std)
        self.F_still = np.diag([1.0, 1.0, 0.0, 0.0])
        _, Q_small, _, _ = cv_model(dt, accel_std * 0.25, meas_std)
        self.Q_still = Q_small.copy()
        self.Q_still[2:, 2:] += np.eye(2) * (0.05**2)
        self.meas_std, self.speed_std = float(meas_std), float(speed_std)
        self.mu0 = np.array([0.2, 0.6, 0.2])
        self.M = np.array([[0.90, 0.08, 0.02], [0.04, 0.92, 0.04], [0.02, 0.18, 0.80]])
        self.Fs = np.stack([self.F_still, self.F, self.F])
        self.Qs = np.stack([self.Q_still, self.Q, self.Q_man])


class IMMBank(_StillCVManoeuvre, _StackedEstimate):
    """All tracks' IMM filters over {nearly still, CV, manoeuvring CV} as stacked arrays: x (N, 3, 4), P (N, 3, 4, 4).

    still: velocity is damped to ~0 each frame with a small position noise (a parked car, a waiting pedestrian).
    cv: the constant-velocity model with ``accel_std``.
    manoeuvre: constant velocity with ``manoeuvre_factor`` times the acceleration noise.

    The steps are exactly those of one ``filterpy.kalman.IMMEstimator`` per track (:class:`FilterpyIMMBank`,
    which a test holds it to), including filterpy's conventions: the model probabilities ``mu`` and the
    mixing weights change only on an update (a coasting track is mixed with its last weights), and a
    likelihood that underflows counts as the smallest positive float.
    """

    def __init__(self, dt: float, accel_std: float, meas_std: float, speed_std: float, manoeuvre_factor: float = 4.0):
        super().__init__(dt, accel_std, meas_std, speed_std, manoeuvre_factor)
        self._FT = np.swapaxes(self.Fs, 1, 2)
        self.xm = np.zeros((0, 3, 4))
        self.Pm = np.zeros((0, 3, 4, 4))
        self.mu = np.zeros((0, 3))
        self.omega = np.zeros((0, 3, 3))  # omega[n, i, j] = P(model i before | model j now), filterpy's omega
        self.x = np.zeros((0, 4))
        self.P = np.zeros((0, 4, 4))

    def __len__(self) -> int:
        return len(self.x)

    def _mixing(self, mu: np.ndarray) -> np.ndarray:
        cbar = mu @ self.M
        return self.M[None] * mu[:, :, None] / cbar[:, None, :]

    def _combine(self, rows=slice(None)) -> None:
        x, P = mix_gaussians(self.mu[rows][:, None, :], self.xm[rows], self.Pm[rows])
        self.x[rows], self.P[rows] = x[:, 0], P[:, 0]

    def add(self, z: np.ndarray) -> None:
        x, P = initial_state(z, self.meas_std, self.speed_std)
        k = len(x)
        mu = np.tile(self.mu0 / self.mu0.sum(), (k, 1))
        self.xm = np.concatenate([self.xm, np.repeat(x[:, None], 3, 1)])
        self.Pm = np.concatenate([self.Pm, np.repeat(P[:, None], 3, 1)])
        self.mu = np.concatenate([self.mu, mu])
        self.omega = np.concatenate([self.omega, self._mixing(mu)])
        self.x = np.concatenate([self.x, x])
        self.P = np.concatenate([self.P, P])

    def remove(self, keep: np.ndarray) -> None:
        self.xm, self.Pm, self.mu, self.omega = self.xm[keep], self.Pm[keep], self.mu[keep], self.omega[keep]
        self.x, self.P = self.x[keep], self.P[keep]

    def predict(self) -> None:
        if len(self.x) == 0:
            return
        # omega[n, i, j] is the weight of model i in model j's mixed start
        x0, P0 = mix_gaussians(np.swapaxes(self.omega, 1, 2), self.xm, self.Pm)
        self.xm = (self.Fs[None] @ x0[..., None])[..., 0]
        self.Pm = self.Fs[None] @ P0 @ self._FT[None] + self.Qs[None]
        self._combine()

    def update(self, rows: np.ndarray, z: np.ndarray) -> None:
        """Each model's Kalman update of tracks ``rows``, then mu from the likelihoods, as filterpy.

        The covariance update is P - K H P, which equals filterpy's Joseph form to rounding for the optimal gain
        (the test holds the two to 1e-9) at a third of the cost; it is symmetrised after each update."""
        rows = np.asarray(rows, np.int64)
        if len(rows) == 0:
            return
        x, P = self.xm[rows], self.Pm[rows]
        PHt = P[..., :, :2]  # (k, 3, 4, 2) = P H^T
        S = PHt[..., :2, :] + self.R  # (k, 3, 2, 2)
        det = S[..., 0, 0] * S[..., 1, 1] - S[..., 0, 1] * S[..., 1, 0]
        S_inv = np.empty_like(S)
        S_inv[..., 0, 0], S_inv[..., 1, 1] = S[..., 1, 1] / det, S[..., 0, 0] / det
        S_inv[..., 0, 1], S_inv[..., 1, 0] = -S[..., 0, 1] / det, -S[..., 1, 0] / det
        K = PHt @ S_inv  # (k, 3, 4, 2)
        v = np.asarray(z, float)[:, None, :] - x[..., :2]  # (k, 3, 2)
        self.xm[rows] = x + (K @ v[..., None])[..., 0]
        P = P - K @ P[..., :2, :]
        self.Pm[rows] = 0.5 * (P + np.swapaxes(P, -1, -2))
        d2 = (v[..., None, :] @ S_inv @ v[..., None])[..., 0, 0]
        lik = np.maximum(np.exp(-0.5 * d2 - np.log(2 * np.pi) - 0.5 * np.log(det)), sys.float_info.min)
        mu = (self.mu[rows] @ self.M) * lik
        mu /= mu.sum(1, keepdims=True)
        self.mu[rows] = mu
        self.omega[rows] = self._mixing(mu)
        self._combine(rows)


class FilterpyIMMBank(_StillCVManoeuvre):
    """The reference of :class:`IMMBank`: one ``filterpy.kalman.IMMEstimator`` per track (~0.3 ms a track and frame)."""

    def __init__(self, dt: float, accel_std: float, meas_std: float, speed_std: float, manoeuvre_factor: float = 4.0):
        super().__init__(dt, accel_std, meas_std, speed_std, manoeuvre_factor)
        self.filters: list[IMMEstimator] = []

    def __len__(self) -> int:
        return len(self.filters)

    def _new(self, z) -> IMMEstimator:
        x, P = initial_state(z, self.meas_std, self.speed_std)
        models = []
        for F, Q in ((self.F_still, self.Q_still), (self.F, self.Q), (self.F, self.Q_man)):
            kf = KalmanFilter(dim_x=4, dim_z=2)
            kf.x, kf.P = x[0].reshape(4, 1).copy(), P[0].copy()
            kf.F, kf.Q, kf.H, kf.R = F, Q, self.H, self.R
            models.append(kf)
        return IMMEstimator(models, self.mu0.copy(), self.M)

    def add(self, z: np.ndarray) -> None:
        for zi in np.atleast_2d(z):
            self.filters.append(self._new(zi))

    def remove(self, keep: np.ndarray) -> None:
        self.filters = [f for f, k in zip(self.filters, keep) if k]

    def predict(self) -> None:
        for f in self.filters:
            f.predict()

    def positions(self) -> np.ndarray:
        return np.array([f.x[:2, 0] for f in self.filters]).reshape(-1, 2)

    def velocities(self) -> np.ndarray:
        return np.array([f.x[2:, 0] for f in self.filters]).reshape(-1, 2)

    def position_covs(self) -> np.ndarray:
        return np.array([f.P[:2, :2] for f in self.filters]).reshape(-1, 2, 2)

    def innovation_covs(self) -> np.ndarray:
        return self.position_covs() + self.R

    def update(self, rows: np.ndarray, z: np.ndarray) -> None:
        for r, zi in zip(rows, np.asarray(z, float)):
            self.filters[int(r)].update(zi.reshape(2, 1))


# ---------------------------------------------------------------------------------------------
# Vectorised IMM over manoeuvre models: CV, CA (constant acceleration), CTRV (constant turn rate and velocity).
#
# Every model works on one common state x = [px, py, vx, vy, ax, ay, w] (m, m/s, m/s^2, rad/s) so
# that the IMM can mix them; a model that has no use for a component holds it near zero (its F
# row is zero and its noise tiny), as is usual for IMMs of models of different order.
STATE_DIM = 7
_MEAS_H = np.zeros((2, STATE_DIM))
_MEAS_H[0, 0] = _MEAS_H[1, 1] = 1.0


def _cv_block(dt: float, q: float) -> np.ndarray:
    return q * np.array([[dt**4 / 4, dt**3 / 2], [dt**3 / 2, dt**2]])


def manoeuvre_model(kind: str, dt: float, accel_std: float, turn_rate_std: float = 0.5) -> tuple[np.ndarray, np.ndarray]:
    """(F, Q) of a linear model on the common state (``cv`` or ``ca``); for ``ctrv`` F is the Jacobian at w = 0
    (the filter re-linearises it every step, see :func:`ctrv_predict`)."""
    F = np.zeros((STATE_DIM, STATE_DIM))
    Q = np.zeros((STATE_DIM, STATE_DIM))
    F[0, 0] = F[1, 1] = F[2, 2] = F[3, 3] = 1.0
    F[0, 2] = F[1, 3] = dt
    held = 1e-6  # variance of a component the model holds at zero
    if kind in ("cv", "ctrv"):
        for p, v in ((0, 2), (1, 3)):
            Q[np.ix_([p, v], [p, v])] = _cv_block(dt, accel_std**2)
        Q[4, 4] = Q[5, 5] = held
        if kind == "ctrv":
            F[6, 6] = 1.0
            Q[6, 6] = (turn_rate_std * dt) ** 2
        else:
            Q[6, 6] = held
    elif kind == "ca":
        F[0, 4] = F[1, 5] = dt**2 / 2
        F[2, 4] = F[3, 5] = dt
        F[4, 4] = F[5, 5] = 1.0
        j = (2.0 * accel_std) ** 2  # white-noise jerk, (m/s^3)^2: the acceleration wanders by about accel_std in 0.5 s
        blk = j * np.array([[dt**5 / 20, dt**4 / 8, dt**3 / 6], [dt**4 / 8, dt**3 / 3, dt**2 / 2], [dt**3 / 6, dt**2 / 2, dt]])
        for idx in ((0, 2, 4), (1, 3, 5)):
            Q[np.ix_(idx, idx)] = blk
        Q[6, 6] = held
    else:
        raise ValueError(f"unknown manoeuvre model {kind!r}; choose cv, ca or ctrv")
    return F, Q


def ctrv_predict(x: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Constant turn rate and velocity: states (..., 7) moved ``dt`` seconds along their arcs, and the Jacobians (..., 7, 7).

    With w the turn rate, the velocity turns by w dt and the position follows the arc
    p' = p + [sin(wT)/w, -(1 - cos(wT))/w; (1 - cos(wT))/w, sin(wT)/w] v (the limit w -> 0 is the straight line).
    """
    x = np.asarray(x, float)
    w = x[..., 6]
    T = dt
    wt = w * T
    small = np.abs(w) < 1e-4
    ws = np.where(small, 1.0, w)
    s, c = np.sin(wt), np.cos(wt)
    A = np.where(small, T - w * w * T**3 / 6, s / ws)  # sin(wT)/w
    B = np.where(small, w * T * T / 2, (1 - c) / ws)  # (1 - cos(wT))/w
    # d/dw of A and B
    dA = np.where(small, -w * T**3 / 3, (T * c * ws - s) / (ws * ws))
    dB = np.where(small, T * T / 2, (T * s * ws - (1 - c)) / (ws * ws))
    vx, vy = x[..., 2], x[..., 3]
    out = np.zeros_like(x)
    out[..., 0] = x[..., 0] + A * vx - B * vy
    out[..., 1] = x[..., 1] + B * vx + A * vy
    out[..., 2] = c * vx - s * vy
    out[..., 3] = s * vx + c * vy
    out[..., 6] = w
    J = np.zeros(x.shape + (STATE_DIM,))
    J[..., 0, 0] = J[..., 1, 1] = J[..., 6, 6] = 1.0
    J[..., 0, 2], J[..., 0, 3], J[..., 0, 6] = A, -B, dA * vx - dB * vy
    J[..., 1, 2], J[..., 1, 3], J[..., 1, 6] = B, A, dB * vx + dA * vy
    J[..., 2, 2], J[..., 2, 3], J[..., 2, 6] = c, -s, T * (-s * vx - c * vy)
    J[..., 3, 2], J[..., 3, 3], J[..., 3, 6] = s, c, T * (c * vx - s * vy)
    return out, J


class ManoeuvreIMMBank:
    """All tracks' IMM filters over ``models`` (e.g. ("cv", "ctrv")) as stacked arrays, one interface with the other banks.

    x (N, K, 7), P (N, K, 7, 7), mu (N, K).  Each step: IMM mixing with the Markov matrix (stay
    probability ``stay``), each model's prediction (linear; CTRV as an extended Kalman filter, its
    Jacobian taken at the mixed state), the positions' Kalman update in Joseph form and the model
    probabilities from the likelihood of the measured centroid.  A new track starts with zero
    velocity, acceleration and turn rate (std ``speed_std``, ``accel_std`` and ``turn_rate_std``).
    """

    def __init__(self, models, dt: float, accel_std: float, meas_std: float, speed_std: float, turn_rate_std: float = 0.5, stay: float = 0.95):
        if not (dt > 0):
            raise ValueError(f"frame period dt must be positive seconds; got {dt}")
        self.models = tuple(models)
        self.dt = dt
        self.FQ = [manoeuvre_model(m, dt, accel_std, turn_rate_std) for m in self.models]
        k = len(self.models)
        self.Mk = np.full((k, k), (1 - stay) / max(k - 1, 1)) if k > 1 else np.ones((1, 1))
        np.fill_diagonal(self.Mk, stay if k > 1 else 1.0)
        self.mu0 = np.full(k, 1.0 / k)
        self.R = np.eye(2) * meas_std**2
        self.H = _MEAS_H
        self.P0 = np.diag([meas_std**2, meas_std**2, speed_std**2, speed_std**2, accel_std**2, accel_std**2, turn_rate_std**2])
        self.x = np.zeros((0, k, STATE_DIM))
        self.P = np.zeros((0, k, STATE_DIM, STATE_DIM))
        self.mu = np.zeros((0, k))

    def __len__(self) -> int:
        return len(self.x)

    def add(self, z: np.ndarray) -> None:
        z = np.atleast_2d(np.asarray(z, float))
        k = len(self.models)
        x = np.zeros((len(z), k, STATE_DIM))
        x[:, :, :2] = z[:, None, :]
        self.x = np.concatenate([self.x, x])
        self.P = np.concatenate([self.P, np.broadcast_to(self.P0, (len(z), k, STATE_DIM, STATE_DIM)).copy()])
        self.mu = np.concatenate([self.mu, np.tile(self.mu0, (len(z), 1))])

    def remove(self, keep: np.ndarray) -> None:
        self.x, self.P, self.mu = self.x[keep], self.P[keep], self.mu[keep]

    def predict(self) -> None:
        if len(self.x) == 0:
            return
        if len(self.models) > 1:
            c = self.mu @ self.Mk
            mix = self.Mk[None] * self.mu[:, :, None] / np.maximum(c[:, None, :], 1e-300)
            x0 = np.einsum("nij,nik->njk", mix, self.x)
            d = self.x[:, :, None] - x0[:, None]
            self.P = np.einsum("nij,nijkl->njkl", mix, self.P[:, :, None] + d[..., :, None] * d[..., None, :])
            self.x, self.mu = x0, c
        for j, (m, (F, Q)) in enumerate(zip(self.models, self.FQ)):
            if m == "ctrv":
                xj, J = ctrv_predict(self.x[:, j], self.dt)
                self.x[:, j] = xj
                self.P[:, j] = J @ self.P[:, j] @ np.swapaxes(J, 1, 2) + Q
            else:
                self.x[:, j] = self.x[:, j] @ F.T
                self.P[:, j] = F @ self.P[:, j] @ F.T + Q

    def _combined(self):
        x = np.einsum("nk,nki->ni", self.mu, self.x)
        return x

    def positions(self) -> np.ndarray:
        return self._combined()[:, :2]

    def velocities(self) -> np.ndarray:
        return self._combined()[:, 2:4]

    def position_covs(self) -> np.ndarray:
        if len(self.x) == 0:
            return np.zeros((0, 2, 2))
        p = self.positions()
        d = self.x[..., :2] - p[:, None]
        return np.einsum("nk,nkij->nij", self.mu, self.P[..., :2, :2] + d[..., :, None] * d[..., None, :])

    def innovation_covs(self) -> np.ndarray:
        return self.position_covs() + self.R

    def update(self, rows: np.ndarray, z: np.ndarray) -> None:
        if len(rows) == 0:
            return
        x, P = self.x[rows], self.P[rows]
        S = P[..., :2, :2] + self.R  # (k, K, 2, 2)
        det = S[..., 0, 0] * S[..., 1, 1] - S[..., 0, 1] * S[..., 1, 0]
        S_inv = np.stack([np.stack([S[..., 1, 1], -S[..., 0, 1]], -1), np.stack([-S[..., 1, 0], S[..., 0, 0]], -1)], -2) / det[..., None, None]
        K = P[..., :, :2] @ S_inv
        v = np.asarray(z, float)[:, None, :] - x[..., :2]
        self.x[rows] = x + np.einsum("nkij,nkj->nki", K, v)
        I_KH = np.eye(STATE_DIM) - K @ self.H
        self.P[rows] = I_KH @ P @ np.swapaxes(I_KH, -1, -2) + K @ self.R @ np.swapaxes(K, -1, -2)
        if len(self.models) > 1:
            d2 = np.einsum("nki,nkij,nkj->nk", v, S_inv, v)
            log_w = -0.5 * d2 - 0.5 * np.log(det) + np.log(np.maximum(self.mu[rows], 1e-300))
            w = np.exp(log_w - log_w.max(1, keepdims=True))
            self.mu[rows] = w / w.sum(1, keepdims=True)


MOTION_MODELS = ("cv", "imm", "imm-ca", "imm-ctrv")


def make_bank(motion_model: str, dt: float, accel_std: float, meas_std: float, speed_std: float, turn_rate_std: float = 0.5):
    """The filter bank of a motion model: ``cv``; ``imm`` (still / CV / manoeuvring CV);
    ``imm-ca`` (IMM of CV and constant acceleration); ``imm-ctrv`` (IMM of CV and constant turn rate)."""
    if motion_model == "cv":
        return ConstantVelocityBank(dt, accel_std, meas_std, speed_std)
    if motion_model == "imm":
        return IMMBank(dt, accel_std, meas_std, speed_std)
    if motion_model == "imm-ca":
        return ManoeuvreIMMBank(("cv", "ca"), dt, accel_std, meas_std, speed_std, turn_rate_std)
    if motion_model == "imm-ctrv":
        return ManoeuvreIMMBank(("cv", "ctrv"), dt, accel_std, meas_std, speed_std, turn_rate_std)
    raise ValueError(f"motion_model must be one of {', '.join(MOTION_MODELS)}; got {motion_model!r}")
