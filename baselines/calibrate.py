"""What a detector's scores mean, measured on a labelled tuning sequence: the settings of the score-aware
rules of :class:`baselines.kitti3d.Box3DConfig`.

* Existence (``score_scale``, ``score_offset``): a logistic regression of "this detection is a real
  object" on its score, ``P(real) = sigmoid(score_scale * (score - score_offset))``.  A detection is
  real when it lies within ``max_distance_m`` (BEV centre) of a labelled box of its class or of the
  neighbour class (Van for Car, as the KITTI devkit ignores those); false otherwise, unless it is a
  false one the devkit would ignore (mostly inside a DontCare region, or at most 25 px tall), which is
  left out.
* Noise (``score_noise_slope``, ``position_std`` at ``score_noise_ref``): the centre error of the real
  detections, per axis, modelled as normal with ``log var = a + b * score`` (maximum likelihood), so
  that the std is ``exp(a / 2 + b / 2 * score)``: ``score_noise_slope = -b / 2``.
* ``detection_probability``: the share of the labelled boxes (not truncated, occluded <= 2) that have a
  detection within ``max_distance_m``; ``log(1 - detection_probability)`` is the existence log-odds of
  a frame without one (``miss_log_odds``).
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import minimize

from trackcmp.readers.kitti_tracking import boxes_to_lidar

from .boxes import bev_distance, image_box_overlap
from .mot import NEIGHBOUR_CLASSES


def label_detections(detections: np.ndarray, calib, labels: np.ndarray, object_type: str = "Car", max_distance_m: float = 2.0):
    """(scores, real (1) / false (0) / ignored (-1), squared BEV centre error of the real ones (NaN otherwise)) of one type's detections."""
    dets = detections[detections["type"] == object_type]
    gt = labels[np.isin(labels["type"], [object_type, *NEIGHBOUR_CLASSES.get(object_type, ())])]
    dontcare = labels[labels["type"] == "DontCare"]
    db, gb = boxes_to_lidar(dets, calib), boxes_to_lidar(gt, calib)
    real = np.zeros(len(dets), np.int64)
    err2 = np.full(len(dets), np.nan)
    for f in np.unique(dets["frame"]):
        di, gi = np.flatnonzero(dets["frame"] == f), np.flatnonzero(gt["frame"] == f)
        if len(gi):
            d = bev_distance(db[di], gb[gi]).min(axis=1)
            hit = d <= max_distance_m
            real[di[hit]] = 1
            err2[di[hit]] = d[hit] ** 2
        free = di[real[di] == 0]
        if len(free):
            small = dets["bbox"][free, 3] - dets["bbox"][free, 1] <= 25.0
            dc = dontcare[dontcare["frame"] == f]
            if len(dc):
                small |= image_box_overlap(dets["bbox"][free], dc["bbox"]).max(axis=1) > 0.5
            real[free[small]] = -1
    return dets["score"].astype(float), real, err2


def detection_probability(detections: np.ndarray, calib, labels: np.ndarray, object_type: str = "Car", max_distance_m: float = 2.0) -> float:
    gt = labels[(labels["type"] == object_type) & (labels["truncated"] <= 0) & (labels["occluded"] <= 2)]
    dets = detections[detections["type"] == object_type]
    gb, db = boxes_to_lidar(gt, calib), boxes_to_lidar(dets, calib)
    hit = 0
    for f in np.unique(gt["frame"]):
        gi, di = np.flatnonzero(gt["frame"] == f), np.flatnonzero(dets["frame"] == f)
        if len(di):
            hit += int(np.sum(bev_distance(gb[gi], db[di]).min(axis=1) <= max_distance_m))
    return hit / max(len(gt), 1)


def fit_scores(detections: np.ndarray, calib, labels: np.ndarray, object_type: str = "Car", noise_ref: float | None = None) -> dict:
    """The fits above for one object type: score_scale, score_offset, score_noise_slope, score_noise_ref,
    position_std (the per-axis centre std at score_noise_ref; default ref: the median score of the real detections),
    detection_probability, and the counts they rest on."""
    s, real, err2 = label_detections(detections, calib, labels, object_type)
    used = real >= 0
    x, y = s[used], real[used].astype(float)
    if y.min(initial=1) == y.max(initial=0):
        raise ValueError(f"{object_type}: need both real and false detections to calibrate the scores ({int(y.sum())} real of {len(y)})")

    def nll(p):
        z = p[0] * (x - p[1])
        return float(np.sum(np.logaddexp(0.0, z) - y * z))

    scale, offset = minimize(nll, [1.0 / max(np.std(x), 1e-9), float(np.median(x))], method="Nelder-Mead",
                             options={"xatol": 1e-6, "fatol": 1e-9, "maxiter": 4000}).x
    ok = real == 1
    sr, e = s[ok], err2[ok] / 2.0  # per-axis squared error (the BEV distance squared is the sum of two axes)

    def nll_noise(p):
        lv = p[0] + p[1] * sr
        return float(np.sum(lv + e * np.exp(-lv)))

    a, b = minimize(nll_noise, [float(np.log(np.mean(e))), 0.0], method="Nelder-Mead", options={"xatol": 1e-8, "fatol": 1e-10, "maxiter": 4000}).x
    ref = float(np.median(sr)) if noise_ref is None else float(noise_ref)
    return {
        "score_scale": float(scale), "score_offset": float(offset),
        "score_noise_slope": float(max(-b / 2.0, 0.0)), "score_noise_ref": ref, "position_std": float(np.exp((a + b * ref) / 2.0)),
        "detection_probability": detection_probability(detections, calib, labels, object_type),
        "real": int(ok.sum()), "false": int(np.sum(real == 0)), "ignored": int(np.sum(real == -1)),
    }
