"""Honest covariance of the joint refinement: a robust sandwich with a HAC (Newey-West) middle, floored by blocks.

The refinement's residuals are not white on real data: a board detection's error persists over many frames
(lighting, blur, the same corners seen at the same angle), marker-tracker errors wander, and the fixed frame of an
odometry stream drifts. They are also heavy-tailed (median 1.0 deg, rms 2.0 deg on a Vicon + camera set). The
Gauss-Newton covariance ``s^2 (J^T W J)^-1`` assumes independent, equal-variance residuals and is then too small
by the square root of the number of samples in one correlation time. Here, with ``J_k`` the (m, n) Jacobian of
sample k's m residuals (scaled by the noise levels), ``psi`` the Huber influence function and the samples in
time order (docs/uncertainty.md has the justification)::

    A = sum_k J_k^T diag(psi'(r_k)) J_k                          # curvature of the robust objective
    g_k = J_k^T psi(r_k)                                         # score of sample k, (n,)
    B = G_0 + sum_{l=1..L} (1 - l / (L + 1)) (G_l + G_l^T),      G_l = sum_k g_k g_{k-l}^T   (Bartlett kernel)
    cov = K / (K - n) * A^-1 B A^-1

The bandwidth L (in samples) is Andrews' (1991) AR(1) plug-in rule on the standardised scores, so white residuals
get L of a few samples (and the plain robust sandwich) while residuals correlated over a second at 30 Hz get L of
tens to a hundred. ``A`` and ``B`` use the residuals themselves, so heavy tails and uneven noise are accounted
for as they are (the Huber ``psi`` bounds what a gross outlier can do).

Andrews' rule minimises the mean squared error of ``B``, not the coverage of the interval, and an AR(1) fit
misses correlation that is weak at lag one but long (slowly varying, pose-dependent errors of real pose
sources). So a second estimate of ``B`` from :data:`DEFAULT_BLOCKS` contiguous blocks of samples (the
cluster-robust or batch-means sandwich, ``B_blk = G / (G - 1) sum_c S_c S_c^T`` with ``S_c`` the score sum of
block c) is computed as well, and each parameter's sigma is the larger of the two (the HAC covariance scaled per
parameter, so its correlations are kept). For white noise both estimate the same thing and the larger is a few
percent conservative.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from calib.stats import weighted_gram

log = logging.getLogger(__name__)
FloatArray = NDArray[np.float64]

#: the bandwidth never exceeds this fraction of the samples (a longer one estimates nothing)
MAX_BANDWIDTH_FRACTION = 0.25
#: AR(1) coefficients of the scores are capped here (a random walk would make the plug-in rule infinite)
MAX_AR1 = 0.99
#: contiguous blocks of the batch-means sandwich (a block needs MIN_BLOCK_SAMPLES samples; else it is skipped)
DEFAULT_BLOCKS = 10
MIN_BLOCK_SAMPLES = 20


@dataclass(frozen=True)
class CovarianceEstimate:
    """Covariance of the refinement's parameters, honest and white-noise.

    Attributes
    ----------
    covariance : (n, n) the reported covariance: the HAC sandwich, each sigma raised to the block sandwich's where
        that is larger (module docstring).
    hac_covariance, block_covariance : (n, n) the two sandwiches (block: None when too few samples).
    white_covariance : (n, n) Gauss-Newton ``s^2 (J^T W J)^-1`` with Huber weights W (assumes white residuals).
    information : (n, n) ``J^T W J`` of the scaled residuals at the solution (W: Huber weights).
    bandwidth_samples : HAC bandwidth L in samples of the slow stream.
    score_ar1 : median lag-one autocorrelation of the standardised per-sample scores.
    inflation : (n,) per parameter, honest sigma over white-noise sigma.
    samples : number of samples K.
    """

    covariance: FloatArray
    white_covariance: FloatArray
    information: FloatArray
    bandwidth_samples: int
    score_ar1: float
    inflation: FloatArray
    samples: int
    hac_covariance: FloatArray | None = None
    block_covariance: FloatArray | None = None

    @property
    def effective_samples(self) -> float:
        """Samples worth of independent information: ``K / median(inflation^2)``."""
        finite = self.inflation[np.isfinite(self.inflation) & (self.inflation > 0)]
        if finite.size == 0:
            return float("nan")
        return float(self.samples / np.median(finite**2))


def andrews_bandwidth(scores: FloatArray) -> tuple[int, float]:
    """Andrews' (1991) AR(1) plug-in bandwidth for the Bartlett kernel, and the median AR(1) coefficient.

    ``scores`` : (K, n) per-sample scores in time order. Each column is standardised, an AR(1) fitted
    (``rho_a``, innovation variance ``s_a^2``), and ``L = 1.1447 (alpha K)^(1/3)`` with
    ``alpha = sum 4 rho^2 s^4 / ((1 - rho)^6 (1 + rho)^2) / sum s^4 / (1 - rho)^4``.
    """
    k = scores.shape[0]
    sd = scores.std(axis=0)
    use = sd > 0
    if k < 4 or not np.any(use):
        return 1, 0.0
    z = (scores[:, use] - scores[:, use].mean(axis=0)) / sd[use]
    rho = np.sum(z[1:] * z[:-1], axis=0) / np.maximum(np.sum(z[:-1] ** 2, axis=0), 1e-300)
    rho = np.clip(rho, -MAX_AR1, MAX_AR1)
    s2 = 1.0 - rho**2  # innovation variance of a unit-variance AR(1)
    num = np.sum(4.0 * rho**2 * s2**2 / ((1.0 - rho) ** 6 * (1.0 + rho) ** 2))
    den = np.sum(s2**2 / (1.0 - rho) ** 4)
    alpha = float(num / den) if den > 0 else 0.0
    bandwidth = 1.1447 * (alpha * k) ** (1.0 / 3.0)
    cap = max(1, int(MAX_BANDWIDTH_FRACTION * k))
    return int(min(max(np.ceil(bandwidth), 1), cap)), float(np.median(rho))


def long_run_covariance(scores: FloatArray, bandwidth: int) -> FloatArray:
    """Newey-West (Bartlett kernel) long-run covariance ``B`` of (K, n) scores in time order."""
    out = scores.T @ scores
    for lag in range(1, min(bandwidth, scores.shape[0] - 1) + 1):
        gamma = scores[lag:].T @ scores[:-lag]
        out += (1.0 - lag / (bandwidth + 1.0)) * (gamma + gamma.T)
    return np.asarray(out, dtype=np.float64)


def _inverse(a: FloatArray) -> FloatArray:
    try:
        return np.asarray(np.linalg.inv(a), dtype=np.float64)
    except np.linalg.LinAlgError:
        return np.full(a.shape, np.inf)


def block_long_run_covariance(scores: FloatArray, blocks: int) -> FloatArray:
    """Batch-means (cluster-robust) ``B``: ``G / (G - 1) sum_c S_c S_c^T`` over ``G`` contiguous blocks."""
    edges = np.linspace(0, scores.shape[0], blocks + 1).round().astype(int)
    sums = np.add.reduceat(scores, edges[:-1], axis=0)
    return np.asarray(blocks / (blocks - 1.0) * (sums.T @ sums), dtype=np.float64)


def observed_residuals(jac: FloatArray, residuals: FloatArray) -> int:
    """How many of the (R, n) Jacobian's rows are residuals: a row of zeros with a zero residual is padding (the
    corner-level fit pads every frame to the largest corner count, :func:`calib.refine_corners._per_frame`), and
    counting it in the degrees of freedom would shrink the residual variance by the padded share (a third of the
    rows where a frame sees 23 of a board's 35 corners)."""
    padding = ~np.any(jac != 0.0, axis=1) & (residuals == 0.0)
    return int(len(residuals) - np.count_nonzero(padding))


def sandwich_covariance(
    jac: FloatArray,
    residuals: FloatArray,
    huber: float,
    *,
    bandwidth: int | None = None,
    blocks: int = DEFAULT_BLOCKS,
) -> CovarianceEstimate:
    """Robust HAC covariance of a Huber least-squares fit (see the module docstring).

    Parameters
    ----------
    jac : (K, m, n) Jacobian of the scaled residuals, per sample (in time order), residual component, parameter.
    residuals : (K, m) scaled residuals at the solution (unit noise where the noise model holds).
    huber : Huber threshold on each scaled residual component.
    bandwidth : HAC bandwidth in samples; default :func:`andrews_bandwidth`.
    blocks : contiguous blocks of the batch-means sandwich whose sigmas floor the HAC ones (0: HAC only; fewer
        than ``blocks * MIN_BLOCK_SAMPLES`` samples: HAC only).
    """
    k, _, n = jac.shape
    absr = np.maximum(np.abs(residuals), 1e-300)
    weights = np.minimum(1.0, huber / absr)  # IRLS weights: psi(r) / r
    inlier = (np.abs(residuals) <= huber).astype(np.float64)  # psi'(r)
    flat_j = jac.reshape(-1, n)
    # one BLAS product each (calib.stats.weighted_gram; BLAS on one thread: common/threads.py)
    information = weighted_gram(flat_j, weights.reshape(-1))
    dof = max(observed_residuals(flat_j, residuals.reshape(-1)) - n, 1)
    s2 = float(np.sum(weights * residuals**2) / dof)
    white = s2 * _inverse(information)
    curvature = weighted_gram(flat_j, inlier.reshape(-1))
    scores = np.einsum("kmn,km->kn", jac, weights * residuals)  # g_k = J_k^T psi(r_k)
    if bandwidth is None:
        bandwidth, ar1 = andrews_bandwidth(scores)
    else:
        ar1 = andrews_bandwidth(scores)[1]
    a_inv = _inverse(curvature)
    middle = long_run_covariance(scores, bandwidth) * (k / max(k - n, 1))
    hac = a_inv @ middle @ a_inv.T
    hac = 0.5 * (hac + hac.T)
    cov, block = hac, None
    if blocks >= 2 and k >= blocks * MIN_BLOCK_SAMPLES:
        block = a_inv @ block_long_run_covariance(scores, blocks) @ a_inv.T
        block = 0.5 * (block + block.T)
        sd_hac = np.sqrt(np.clip(np.diag(hac), 0.0, None))
        with np.errstate(divide="ignore", invalid="ignore"):
            raise_by = np.where(sd_hac > 0, np.sqrt(np.clip(np.diag(block), 0.0, None)) / sd_hac, 1.0)
        scale = np.maximum(raise_by, 1.0)
        cov = hac * scale[:, None] * scale[None, :]
    sd_white = np.sqrt(np.clip(np.diag(white), 0.0, None))
    sd = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    with np.errstate(divide="ignore", invalid="ignore"):
        inflation = np.where(sd_white > 0, sd / sd_white, np.nan)
    log.debug("HAC covariance: %d samples, bandwidth %d, score AR(1) %.2f", k, bandwidth, ar1)
    return CovarianceEstimate(
        covariance=np.asarray(cov, dtype=np.float64),
        white_covariance=np.asarray(white, dtype=np.float64),
        information=np.asarray(information, dtype=np.float64),
        bandwidth_samples=int(bandwidth),
        score_ar1=ar1,
        inflation=np.asarray(inflation, dtype=np.float64),
        samples=int(k),
        hac_covariance=np.asarray(hac, dtype=np.float64),
        block_covariance=None if block is None else np.asarray(block, dtype=np.float64),
    )


def hand_frame_sigmas(cov: FloatArray, hand_R_eye: FloatArray) -> tuple[FloatArray, FloatArray]:
    """One-sigma rotation and translation of ``X = X0 exp(xi)`` along the hand frame's axes.

    ``cov`` : (>= 6, >= 6) covariance whose first six parameters are the twist ``xi = (v, omega)`` in the eye
    frame; the perturbation in the hand frame is ``R xi`` (to first order), so its covariance is
    ``R cov R^T``. Returns (rotation (3,) rad, translation (3,) m).
    """
    r = np.asarray(hand_R_eye, dtype=np.float64)
    cov_v = r @ cov[0:3, 0:3] @ r.T
    cov_w = r @ cov[3:6, 3:6] @ r.T
    return np.sqrt(np.clip(np.diag(cov_w), 0.0, None)), np.sqrt(np.clip(np.diag(cov_v), 0.0, None))


#: order of :func:`hand_frame_covariance`'s rows
HAND_FRAME_ORDER = ("rotation_x_rad", "rotation_y_rad", "rotation_z_rad", "translation_x_m", "translation_y_m",
                    "translation_z_m", "time_offset_s")  # fmt: skip


def hand_frame_covariance(cov: FloatArray, hand_R_eye: FloatArray, offset_index: int | None) -> FloatArray:
    """(7, 7) covariance of X's rotation and translation along the hand axes and of the offset
    (:data:`HAND_FRAME_ORDER`; the offset row is zero when it was not estimated)."""
    n = cov.shape[0]
    m = np.zeros((7, n))
    r = np.asarray(hand_R_eye, dtype=np.float64)
    m[0:3, 3:6] = r
    m[3:6, 0:3] = r
    if offset_index is not None:
        m[6, offset_index] = 1.0
    return np.asarray(m @ cov @ m.T, dtype=np.float64)
