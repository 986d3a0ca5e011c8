"""Kalman filters for object centroids in the world frame: x = [px, py, vx, vy] (m, m, m/s, m/s).

Two banks of filters, one per motion model, with one interface (``add``, ``remove``, ``predict``,
``update``, ``positions``, ``position_covs``, ``innovation_covs``):

* :class:`ConstantVelocityBank` -- constant velocity with white-noise acceleration.  The equations
  are exactly those of ``filterpy.kalman.KalmanFilter`` with the matrices of :func:`cv_model`
  (Joseph-form update; the test suite checks the two agree), but all tracks are stepped at once
  with stacked numpy arrays: a Python filter object per track would cost ~20 us each per frame,
  and the 50-object budget is 2 ms for the whole frame.
* :class:`IMMBank` -- going beyond: one ``filterpy.kalman.IMMEstimator`` per track mixing a
  nearly-still model, the constant-velocity model and a manoeuvring (high-noise) CV model, so that
  pedestrians who stop and cars that brake are followed without inflating every track's noise.

Q and R are tied to the frame period ``dt`` (seconds): ``Q = G G^T sigma_a^2`` with
``G = [dt^2/2, dt]`` per axis (white-noise acceleration of std ``sigma_a`` m/s^2) and
``R = sigma_z^2 I`` (centroid std ``sigma_z`` m).
"""

from __future__ import annotations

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


def make_cv_filter(z, dt: float, accel_std: float, meas_std: float, speed_std: float) -> KalmanFilter:
    """A ``filterpy`` constant-velocity filter born at position z (2,)."""
    F, Q, Hm, R = cv_model(dt, accel_std, meas_std)
    kf = KalmanFilter(dim_x=4, dim_z=2)
    x, P = initial_state(z, meas_std, speed_std)
    kf.x, kf.P = x[0].reshape(4, 1), P[0]
    kf.F, kf.Q, kf.H, kf.R = F, Q, Hm, R
    return kf


class ConstantVelocityBank:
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

    def positions(self) -> np.ndarray:
        return self.x[:, :2]

    def velocities(self) -> np.ndarray:
        return self.x[:, 2:]

    def position_covs(self) -> np.ndarray:
        return self.P[:, :2, :2]

    def innovation_covs(self) -> np.ndarray:
        return self.P[:, :2, :2] + self.R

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


class IMMBank:
    """One ``filterpy`` IMMEstimator per track over {nearly still, CV, manoeuvring CV}.

    still: velocity is damped to ~0 each frame with a small position noise (a parked car, a waiting pedestrian).
    cv: the constant-velocity model with ``accel_std``.
    manoeuvre: constant velocity with ``manoeuvre_factor`` times the acceleration noise.
    """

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


def make_bank(motion_model: str, dt: float, accel_std: float, meas_std: float, speed_std: float):
    if motion_model == "cv":
        return ConstantVelocityBank(dt, accel_std, meas_std, speed_std)
    if motion_model == "imm":
        return IMMBank(dt, accel_std, meas_std, speed_std)
    raise ValueError(f"motion_model must be 'cv' or 'imm'; got {motion_model!r}")
