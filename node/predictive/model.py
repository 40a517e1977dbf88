"""The status model of the parallel communications layer: LMS estimation and the one-step prediction.

Status s(t) = [d, v, a] (distance to the vehicle ahead in m, own speed in m/s, own acceleration in
m/s^2), w(t) = [d, v] (paper Sec. 2, "SDR Implementation"). The model is the 2x3 matrix A of eq. "lms",

    A(t) = [w(t), ..., w(t-n+1)] . [s(t-1), ..., s(t-n)]^+      (n = lms_window = 100),

with ^+ the Moore-Penrose pseudo-inverse: the right pseudo-inverse S^T (S S^T)^-1 when the 3 x n matrix
S has full row rank (the paper's case), and the minimum-norm least-squares solution when it has not
(e.g. an acceleration that is exactly zero over the whole window), so the fit never fails.

Prediction (paper eq. for s-bar(t), with N_input = 1): [d, v](t) = A s(t-1). The model does not
predict the acceleration: it is held at its last known value, a(t) = a(t-1) (a modelling choice of
ours; eq. "lms" only maps s(t-1) to w(t)). Before the first agreed model both ends use HOLD_MODEL,
the zero-order hold [d, v](t) = [d, v](t-1), i.e. the conventional receiver that shows the last
received status (the paper starts from a random model; a hold is what both ends can agree on without
a message).

Regularised variant (PredictiveConfig.lms_ridge = lambda > 0, our addition, not the paper's): over a
100 ms window d and v are nearly constant, so the rows of S are almost collinear and eq. "lms" fits the
sensor noise (a model that drifts within tens of ms). The ridge solution around the kinematic prior A0
= KINEMATIC_MODEL (d held, v integrating the held acceleration over 1 ms),

    A = A0 + (W - A0 S) S^T (S S^T + lambda I)^-1,

keeps the directions the window really excites and falls back to A0 in the others; lambda -> 0 gives
eq. "lms" again.

`predict` is the one function both ends call for every predicted millisecond. It works on Python
floats (IEEE 754 doubles) in a fixed order of operations, with no BLAS or FMA in the way, so the source
and destination that start from the same status and model get bit-identical predictions.
"""
from __future__ import annotations

import math

import numpy as np

Status = tuple[float, float, float]  # d (m), v (m/s), a (m/s^2)
Model = tuple[float, float, float, float, float, float]  # A row-major: a00 a01 a02 a10 a11 a12

HOLD_MODEL: Model = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0)
KINEMATIC_MODEL: Model = (1.0, 0.0, 0.0, 0.0, 1.0, 1e-3)  # v(t) = v(t-1) + a(t-1) * 1 ms


def predict(model: Model, status: Status) -> Status:
    """One slot of the model prediction: [d, v](t) = A s(t-1), a(t) = a(t-1) (eq. "lms" model)."""
    a00, a01, a02, a10, a11, a12 = model
    d, v, a = status
    return (a00 * d + a01 * v + a02 * a, a10 * d + a11 * v + a12 * a, a)


def estimate_model(samples: np.ndarray, ridge: float = 0.0) -> Model:
    """LMS model of eq. "lms" from n+1 consecutive 1 ms statuses, oldest first (shape (n+1, 3)).

    The pairs (s(t-1), w(t)) are the consecutive rows; A = W S^+ with S = the n earlier statuses
    (3 x n) and W = the [d, v] of the n later ones (2 x n). Raises ValueError if the samples are not
    a finite (n+1, 3) array with n >= 3, or if the fit is not finite.
    """
    samples = np.asarray(samples, dtype=np.float64)
    if samples.ndim != 2 or samples.shape[1] != 3 or samples.shape[0] < 4:
        raise ValueError(f"estimate_model: samples must have shape (n+1, 3) with n >= 3, got {samples.shape}")
    if not np.isfinite(samples).all():
        raise ValueError("estimate_model: samples must be finite")
    s = samples[:-1].T
    w = samples[1:, :2].T
    if ridge > 0:
        prior = np.array(KINEMATIC_MODEL).reshape(2, 3)
        a = prior + np.linalg.solve(s @ s.T + ridge * np.eye(3), s @ (w - prior @ s).T).T
    else:
        a = w @ np.linalg.pinv(s)
    model = tuple(float(x) for x in a.ravel())
    if not all(math.isfinite(x) for x in model):
        raise ValueError("estimate_model: the LMS fit is not finite")
    return model
