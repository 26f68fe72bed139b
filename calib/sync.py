"""Steps 2-3 of CHESS: rate normalisation and resampling (section III-A.1), then the time offset by generalised
cross-correlation of the complex screw signal ``theta + i d`` (section III-A.2).

Time offset convention: an eye sample stamped ``t`` was taken at hand-stream time ``t + offset_s``; an eye
stream that lags the hand (late stamps) has ``offset_s < 0``. Hence ``eye_signal(t) = hand_signal(t + offset_s)``
and the correlation ``c(tau) = sum_t hand(t + tau) eye(t)`` peaks at ``tau = offset_s``.

Estimator. The paper correlates with FFT pruning and interpolates the correlation with a Hilbert transform [31].
Plain (generalised) cross-correlation assumes two complete, equally long records; real recordings start and stop
at different times and have gaps, and the angular speed has a large positive mean, so the raw correlation is
dominated by how much the records overlap at each lag rather than by how well they match. We use instead the
masked normalised cross-correlation of Padfield ("Masked object registration in the Fourier domain", IEEE TIP
2012): at every lag the mean and the energy of both signals are taken over that lag's own overlap only, so each
lag gets a true correlation coefficient in [-1, 1], invalid samples (gaps, filter edges) contribute nothing, and
lags whose overlap is shorter than a minimum are not considered. All sums are computed with FFTs of size
``next_fast_len``, which keeps 1e6 samples to a few seconds.

The imaginary part is by default ``theta_rate * d_rate`` (= ``v . omega``, also invariant) rather than the
paper's ``d``, which has kinks wherever the rotation slows down; see :func:`resample_to_grid`.

Sub-sample refinement is a three-point parabola on the correlation coefficient around the best lag. The screw
signals carry motion below a few Hz while the grid runs at the faster stream's rate divided down to no less than
four times the slower one's (125 Hz for 500 Hz and 30 Hz, :func:`default_grid_rate_hz`), so the main lobe spans tens
of grid samples or more and is locally a parabola to high accuracy: on noise-free simulations with offsets off the
grid the whole chain is biased by under 0.01 ms, below 1 % of a grid period even at 30-60 Hz (tested),
whereas a Hilbert-envelope fit assumes a band-pass signal with a carrier, which the low-pass screw signals are
not. The curvature of that parabola and the residual at the peak give a one-sigma of the offset; on the
benchmark (500 Hz hand, 30 Hz eye, eq. (17) noise) it matches the rms error to within about 1.5x.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from fractions import Fraction

import numpy as np
import scipy.fft
from numpy.typing import NDArray
from scipy.interpolate import CubicSpline
from scipy.signal import resample_poly

from calib import se3
from calib.errors import InsufficientMotionError, TimeOffsetError
from calib.screw import ScrewSignal, screw_invariants
from calib.stats import mad_sigma
from calib.streams import PoseStream
from common.timing import BRIDGE_PERIODS
from common.units import NS_PER_S

log = logging.getLogger(__name__)
FloatArray = NDArray[np.float64]
ComplexArray = NDArray[np.complex128]
BoolArray = NDArray[np.bool_]

#: Half length of scipy's default resample_poly FIR, in zero crossings of the upsampled rate.
_FIR_HALF_ZEROS = 10
#: a stream with at least this many samples per span of its relative motions goes onto its own uniform grid by linear
#: interpolation, not a cubic spline (:func:`resample_signal`)
LINEAR_MIN_STEP = 50
#: a stream whose valid grid signal covers less than this fraction of its extent has dropped samples throughout
#: (every gap of more than ``BRIDGE_PERIODS`` invalidates the resampling filter's support around it, about 0.3 s
#: each side at 30 Hz): it is bridged for the correlation (:func:`bridge_gaps`), else a few valid grid samples
#: correlate by chance (a camera that delivered a third of its frames, in bursts: 0.03 s of 26 s valid, a peak of
#: 1.00 at 307 ms from the offset)
MIN_GRID_COVERAGE = 0.5
#: :func:`bridge_gaps` interpolates the poses across gaps up to this long; longer ones stay gaps
MAX_BRIDGED_GAP_S = 1.0
#: the correlation grid runs at the faster stream's rate divided by the largest integer that keeps it at least this
#: many times the slower stream's rate (:func:`default_grid_rate_hz`)
GRID_PER_SLOW_RATE = 4.0


@dataclass(frozen=True, eq=False)
class GridSignal:
    """One complex screw signal on the uniform grid ``t = n / grid_rate_hz`` (seconds since ``origin_ns``).

    Attributes
    ----------
    n0 : int
        Grid index of ``values[0]``.
    values : (L,) complex128
        ``theta_rate + 1j * d_scale * translation`` (rad/s); meaningful only where ``valid``.
    valid : (L,) bool
    grid_rate_hz : float
    up, down : int
        ``resample_poly`` factors from the stream's own uniform grid (``grid_rate_hz * down / up``).
    """

    n0: int
    values: ComplexArray
    valid: BoolArray
    grid_rate_hz: float
    up: int
    down: int


@dataclass(frozen=True, eq=False)
class ResampledPair:
    """Hand and eye screw signals on one common uniform grid (section III-A.1).

    Attributes
    ----------
    grid_rate_hz : float
    t0_s : float
        Time of sample 0, seconds since ``origin_ns`` (hand-stream clock for the hand, eye clock for the eye).
    origin_ns : int
    hand, eye : (L,) complex128
        ``theta_rate + 1j * d_scale * u`` (rad/s) of each stream, ``u`` the translational invariant
        (``ScrewSignal.translation_rate(translation)``: ``d_rate`` or ``klein_rate``).
    hand_valid, eye_valid : (L,) bool
        Samples covered by data (not across gaps, not within a filter half-length of a gap or an end).
    d_scale : float
        Weight ``w`` of the translational invariant against ``theta_rate``; see :func:`screw_scale`.
    translation : str
        ``"d"`` or ``"klein"``.
    """

    grid_rate_hz: float
    t0_s: float
    origin_ns: int
    hand: ComplexArray
    hand_valid: BoolArray
    eye: ComplexArray
    eye_valid: BoolArray
    d_scale: float
    translation: str = "klein"

    @property
    def t_s(self) -> FloatArray:
        """(L,) grid times, seconds since ``origin_ns``."""
        return self.t0_s + np.arange(len(self.hand)) / self.grid_rate_hz


@dataclass(frozen=True, eq=False)
class TimeOffsetEstimate:
    """Result of :func:`estimate_time_offset`.

    Attributes
    ----------
    offset_s : float
        An eye sample stamped ``t`` was taken at hand-stream time ``t + offset_s``.
    peak : float
        Normalised correlation (0..1) at the main peak.
    ambiguity : float
        Highest correlation outside the main lobe divided by ``peak`` (0 = unique, 1 = fully ambiguous).
    secondary_lag_s : float
        Lag of that secondary maximum (NaN when the search range holds only the main lobe).
    sigma_s : float
        Rough one-sigma of ``offset_s`` from the peak curvature and the residual at the peak.
    curvature_per_s2 : float
        Second derivative of the normalised correlation at the peak (1/s^2, negative): the peak's sharpness.
    lags_s : (K,) float64
        Lags of the searched correlation curve (s).
    correlation : (K,) float64
        Normalised correlation at ``lags_s`` (NaN where the overlap is too short).
    overlap_s : float
        Overlap of the valid signals at the peak (s).
    grid_rate_hz, span_s : float
        Grid of the correlation and nominal span of the relative motions.
    resampled : ResampledPair
    hand_signal, eye_signal : ScrewSignal
    bridged : tuple of str
        The streams (``"hand"``, ``"eye"``) whose gaps were bridged for the correlation (:func:`bridge_gaps`); their
        signals above are the bridged ones.
    """

    offset_s: float
    peak: float
    ambiguity: float
    secondary_lag_s: float
    sigma_s: float
    curvature_per_s2: float
    lags_s: FloatArray
    correlation: FloatArray
    overlap_s: float
    grid_rate_hz: float
    span_s: float
    resampled: ResampledPair
    hand_signal: ScrewSignal
    eye_signal: ScrewSignal
    bridged: tuple[str, ...] = ()


def bridge_gaps(stream: PoseStream, max_gap_s: float = MAX_BRIDGED_GAP_S) -> PoseStream:
    """The stream on a uniform grid at its nominal rate, its poses interpolated across gaps up to ``max_gap_s``
    (:func:`calib.se3.interpolate_poses`; no grid point inside a longer gap).

    For the correlation only: across a gap the interpolated motion is the chord of the real one, which smooths the
    screw signal there but does not shift it in time, so the peak lands close to the offset (the joint refinement,
    on the real samples, takes it from there).
    """
    t = stream.t_s(int(stream.t_ns[0]))
    grid = np.arange(0.0, t[-1] + 1e-12, 1.0 / stream.rate_hz)
    i = np.clip(np.searchsorted(t, grid, side="right") - 1, 0, len(t) - 2)
    grid = grid[(t[i + 1] - t[i]) <= max_gap_s]
    t_ns = stream.t_ns[0] + np.rint(grid * NS_PER_S).astype(np.int64)
    notes = (*stream.notes, f"gaps up to {max_gap_s:g} s bridged by interpolation")
    return PoseStream(t_ns=t_ns, poses=se3.interpolate_poses(t, stream.poses, grid), name=stream.name, notes=notes)


def _grid_coverage(valid: BoolArray, stream: PoseStream, fs: float) -> float:
    """The fraction of the stream's extent that its valid grid signal covers."""
    return float(np.count_nonzero(valid)) / max(1.0, stream.duration_s * fs)


def _noise_density(x: FloatArray, valid: BoolArray, rate_hz: float) -> float:
    """Noise power density (variance x seconds) of a rate signal, from robust second differences.

    The motion is smooth at the sample rate, so ``x[i] - 2 x[i+1] + x[i+2]`` is noise (variance ``6 sigma^2``
    for white noise); dividing by the rate turns the per-sample variance into a density comparable across
    streams of different rates.
    """
    ok = valid[:-2] & valid[1:-1] & valid[2:]
    if np.count_nonzero(ok) < 10:
        return 0.0
    d2 = (x[:-2] - 2.0 * x[1:-1] + x[2:])[ok]
    sigma = float(np.sqrt(np.mean(d2 * d2) / 6.0))
    return sigma * sigma / rate_hz


def screw_scale(
    sig_hand: ScrewSignal, sig_eye: ScrewSignal, method: str = "noise", translation: str = "klein"
) -> float:
    """Weight ``w`` of the translational invariant ``u`` in ``theta_rate + 1j * w * u``.

    ``u`` is ``sig.translation_rate(translation)`` (``d_rate`` or ``klein_rate``); written for ``d`` below.

    The real part of the complex correlation is the sum of the ``theta`` and the ``w^2``-weighted ``d``
    correlations. Each channel's contribution to the error of the peak is its noise times the slope of the
    other signal, so the variance of the delay is smallest with inverse-noise weights (as in weighted least
    squares): ``method="noise"`` sets ``w = sigma_theta / sigma_d`` from the noise densities of both streams
    (robust second differences). ``d`` is typically far noisier than ``theta`` (the screw axis is ill defined
    while the rotation is slow), so it gets a small weight; the paper adds both unweighted, which lets the
    length unit decide. ``method="spread"`` (also the fallback when the streams are noise free) equalises the
    robust spreads (1.4826 MAD) of the two channels instead. Returns 0 when ``d`` does not vary.
    """
    if method not in ("noise", "spread"):
        raise ValueError(f"method must be 'noise' or 'spread', got {method!r}")
    if method == "noise":
        n_theta = sum(_noise_density(s.theta_rate, s.valid, s.rate_hz) for s in (sig_hand, sig_eye))
        n_d = sum(_noise_density(s.translation_rate(translation), s.valid, s.rate_hz) for s in (sig_hand, sig_eye))
        if n_theta > 0.0 and n_d > 0.0:
            return float(np.sqrt(n_theta / n_d))
    theta = np.concatenate([sig_hand.theta_rate[sig_hand.valid], sig_eye.theta_rate[sig_eye.valid]])
    d = np.concatenate([s.translation_rate(translation)[s.valid] for s in (sig_hand, sig_eye)])
    s_theta, s_d = mad_sigma(theta), mad_sigma(d)
    if s_d <= 1e-12 * s_theta or s_d == 0.0:
        return 0.0
    return s_theta / s_d


#: the largest denominator of a resampling's up/down ratio (:func:`resample_signal`), and so the largest divisor of
#: the faster stream's rate that :func:`default_grid_rate_hz` chooses
MAX_RESAMPLE_DENOMINATOR = 32


def _resample_factors(grid_rate_hz: float, rate_hz: float, max_denominator: int) -> tuple[int, int]:
    ratio = Fraction(grid_rate_hz / rate_hz).limit_denominator(max_denominator)
    if ratio.numerator == 0:
        raise TimeOffsetError(
            f"the correlation grid's {grid_rate_hz:.3f} Hz is below 1/{max_denominator} of the {rate_hz:.1f} Hz "
            "stream's rate: it cannot be resampled onto it"
        )
    return ratio.numerator, ratio.denominator


def resample_signal(
    sig: ScrewSignal,
    grid_rate_hz: float,
    d_scale: float,
    *,
    translation: str = "klein",
    max_denominator: int = MAX_RESAMPLE_DENOMINATOR,
) -> GridSignal:
    """Put one screw signal on the grid ``n / grid_rate_hz`` (seconds since ``sig.origin_ns``).

    The signal is first interpolated linearly (across timestamp jitter) onto its own uniform grid at
    ``grid_rate_hz * down / up`` ~ its nominal rate, starting on a point of the common grid, then converted with
    ``scipy.signal.resample_poly`` (zero-stuffing by ``up``, eq. (6), anti-aliasing Kaiser FIR, keeping every
    ``down``-th sample), ``up / down = Fraction(grid / rate).limit_denominator(max_denominator)``.
    Own-grid points between two samples more than ``BRIDGE_PERIODS`` nominal periods apart, or next to an
    invalid relative motion, are invalid; they are filled linearly for the filter, and every output sample whose FIR
    support touches them (or runs past either end) is marked invalid.
    """
    if not (np.isfinite(grid_rate_hz) and grid_rate_hz > 0):
        raise ValueError(f"grid_rate_hz must be positive, got {grid_rate_hz}")
    t, ok = sig.t_s, sig.valid
    if np.count_nonzero(ok) < 2:
        raise InsufficientMotionError(f"{sig.name}: fewer than 2 valid relative motions")
    up, down = _resample_factors(grid_rate_hz, sig.rate_hz, max_denominator)
    own_rate = grid_rate_hz * down / up
    n0 = math.ceil(t[0] * grid_rate_hz - 1e-9)
    m = int(np.floor((t[-1] - n0 / grid_rate_hz) * own_rate + 1e-9)) + 1
    g = n0 / grid_rate_hz + np.arange(m) / own_rate
    i = np.clip(np.searchsorted(t, g, side="right") - 1, 0, len(t) - 2)
    own_valid = ok[i] & ok[i + 1] & ((t[i + 1] - t[i]) <= BRIDGE_PERIODS / sig.rate_hz)
    tv = t[ok]
    u = d_scale * sig.translation_rate(translation)[ok]
    if len(tv) >= 4 and sig.step < LINEAR_MIN_STEP:
        # Cubic: linear interpolation at a constant fractional position delays a signal by a few percent of a
        # sample period at the motion's frequencies (0.2 ms at 20 Hz); a cubic spline makes that negligible.
        # A stream with LINEAR_MIN_STEP samples or more per span is interpolated linearly: the span's boxcar keeps
        # its signal below 1 / span, where linear interpolation errs by under (pi / step)^2 / 2 = 5e-4 of it.
        spline = CubicSpline(tv, np.stack([sig.theta_rate[ok], u], axis=1), axis=0)
        own = spline(g).T
    else:
        own = np.stack([np.interp(g, tv, sig.theta_rate[ok]), np.interp(g, tv, u)])
    if up == down == 1:
        out, half = own, 0.0
    else:
        out = resample_poly(own, up, down, axis=1, padtype="line")
        half = _FIR_HALF_ZEROS * max(up, down) / up  # FIR half-length in own-grid samples
    n_out = out.shape[1]
    pos = np.arange(n_out) * (down / up)  # output sample -> own-grid position
    lo = np.floor(pos - half + 1e-9).astype(np.int64)
    hi = np.ceil(pos + half - 1e-9).astype(np.int64)
    bad = np.concatenate([[0], np.cumsum(~own_valid)])
    inside = (lo >= 0) & (hi <= m - 1)
    lo_c, hi_c = np.clip(lo, 0, m - 1), np.clip(hi, 0, m - 1)
    out_valid = inside & ((bad[hi_c + 1] - bad[lo_c]) == 0)
    values = (out[0] + 1j * out[1]).astype(np.complex128)
    return GridSignal(n0=n0, values=values, valid=out_valid, grid_rate_hz=grid_rate_hz, up=up, down=down)


def resample_to_grid(
    sig_hand: ScrewSignal,
    sig_eye: ScrewSignal,
    grid_rate_hz: float,
    *,
    d_scale: float | None = None,
    translation: str = "klein",
    max_denominator: int = MAX_RESAMPLE_DENOMINATOR,
) -> ResampledPair:
    """Both screw signals on one common grid at ``grid_rate_hz`` (see :func:`resample_signal`).

    ``d_scale`` defaults to :func:`screw_scale`. Both signals must share ``origin_ns``. ``translation`` picks the
    imaginary part: ``"klein"`` (default) ``theta_rate * d_rate ~ v . omega``, or ``"d"``, the paper's ``d_rate``.
    Both are frame invariant; ``d`` has kinks where the rotation slows (its axis swings), which alias
    differently in the two streams: on noise-free simulations it biases the offset by 0.2 ms (20 Hz hand,
    60 Hz eye) where the smooth ``klein`` form stays below 0.01 ms.
    """
    if sig_hand.origin_ns != sig_eye.origin_ns:
        raise ValueError(f"signals have different origins: {sig_hand.origin_ns} and {sig_eye.origin_ns} ns")
    w = screw_scale(sig_hand, sig_eye, translation=translation) if d_scale is None else float(d_scale)
    gh = resample_signal(sig_hand, grid_rate_hz, w, translation=translation, max_denominator=max_denominator)
    ge = resample_signal(sig_eye, grid_rate_hz, w, translation=translation, max_denominator=max_denominator)
    start = min(gh.n0, ge.n0)
    length = max(gh.n0 + len(gh.values), ge.n0 + len(ge.values)) - start

    def place(gs: GridSignal) -> tuple[ComplexArray, BoolArray]:
        vals = np.zeros(length, dtype=np.complex128)
        valid = np.zeros(length, dtype=bool)
        a = gs.n0 - start
        vals[a : a + len(gs.values)] = gs.values
        valid[a : a + len(gs.values)] = gs.valid
        return vals, valid

    hand, hand_valid = place(gh)
    eye, eye_valid = place(ge)
    return ResampledPair(
        grid_rate_hz=float(grid_rate_hz),
        t0_s=start / grid_rate_hz,
        origin_ns=sig_hand.origin_ns,
        hand=hand,
        hand_valid=hand_valid,
        eye=eye,
        eye_valid=eye_valid,
        d_scale=w,
        translation=translation,
    )


def masked_ncc(
    a: ComplexArray, a_valid: BoolArray, b: ComplexArray, b_valid: BoolArray, max_lag: int, min_overlap: int
) -> tuple[NDArray[np.int64], FloatArray, NDArray[np.int64]]:
    """Masked normalised cross-correlation ``rho[k]`` of ``a[n + k]`` against ``b[n]``, ``|k| <= max_lag``.

    ``rho[k] = Re sum (a - mean_a)(b - mean_b)^* / sqrt(sum |a - mean_a|^2 sum |b - mean_b|^2)`` with every sum
    and mean over the overlap ``a_valid[n + k] & b_valid[n]`` of that lag (Padfield 2012), i.e. the sum of the
    correlations of the real and of the imaginary parts. Lags overlapping by fewer than ``min_overlap`` samples
    get NaN. Returns ``(lags, rho, overlap)``; computed with 16 real FFTs of size ``next_fast_len``.
    """
    n = len(a)
    if not (len(a_valid) == len(b) == len(b_valid) == n):
        raise ValueError("signals and masks must have the same length")
    # A lag of n samples or more overlaps nothing (NaN anyway): a search range beyond the signals costs no memory.
    max_lag = min(max_lag, n)
    ma, mb = a_valid.astype(np.float64), b_valid.astype(np.float64)
    # Centre on the global means first: the per-lag formula then subtracts small numbers (less cancellation).
    ca = np.where(a_valid, a - a[a_valid].mean(), 0.0)
    cb = np.where(b_valid, b - b[b_valid].mean(), 0.0)
    nfft = scipy.fft.next_fast_len(n + max_lag + 1, real=True)

    def fwd(x: FloatArray) -> ComplexArray:
        return scipy.fft.rfft(x, nfft, workers=-1)

    lags = np.arange(-max_lag, max_lag + 1, dtype=np.int64)
    idx = lags % nfft

    def corr(fx: ComplexArray, fy: ComplexArray) -> FloatArray:
        return scipy.fft.irfft(fx * np.conj(fy), nfft, workers=-1)[idx]

    f_ma, f_mb = fwd(ma), fwd(mb)
    f_ar, f_ai = fwd(ca.real), fwd(ca.imag)
    f_br, f_bi = fwd(cb.real), fwd(cb.imag)
    overlap = np.rint(corr(f_ma, f_mb)).astype(np.int64)
    s_ar, s_ai = corr(f_ar, f_mb), corr(f_ai, f_mb)
    s_br, s_bi = corr(f_ma, f_br), corr(f_ma, f_bi)
    s_ab = scipy.fft.irfft(f_ar * np.conj(f_br) + f_ai * np.conj(f_bi), nfft, workers=-1)[idx]
    del f_ar, f_ai, f_br, f_bi
    s_aa = corr(fwd(np.abs(ca) ** 2), f_mb)
    s_bb = corr(f_ma, fwd(np.abs(cb) ** 2))
    rho = np.full(len(lags), np.nan)
    use = overlap >= max(min_overlap, 2)
    cnt = overlap[use].astype(np.float64)
    num = s_ab[use] - (s_ar[use] * s_br[use] + s_ai[use] * s_bi[use]) / cnt
    var_a = s_aa[use] - (s_ar[use] ** 2 + s_ai[use] ** 2) / cnt
    var_b = s_bb[use] - (s_br[use] ** 2 + s_bi[use] ** 2) / cnt
    tiny = 1e-12 * (float(np.max(s_aa[use], initial=0.0)) * float(np.max(s_bb[use], initial=0.0)))
    den = var_a * var_b
    good = den > max(tiny, 1e-300)
    vals = np.full(len(cnt), np.nan)
    vals[good] = num[good] / np.sqrt(den[good])
    rho[use] = np.clip(vals, -1.0, 1.0)
    return lags, rho, overlap


def _main_lobe(rho: FloatArray, k: int) -> tuple[int, int]:
    """Indices bounding the main lobe around ``rho[k]``: past half the peak, up to the first local minimum."""
    half = 0.5 * rho[k]
    r = np.where(np.isfinite(rho), rho, -2.0)  # below any correlation coefficient
    below = np.flatnonzero(~(r[k:] >= half))
    right = len(r) - 1 if below.size == 0 else k + int(below[0])
    rising = np.flatnonzero(np.diff(r[right:]) > 0)
    right = len(r) - 1 if rising.size == 0 else right + int(rising[0])
    below_l = np.flatnonzero(~(r[: k + 1][::-1] >= half))
    left = 0 if below_l.size == 0 else k - int(below_l[0])
    rising_l = np.flatnonzero(np.diff(r[: left + 1][::-1]) > 0)
    left = 0 if rising_l.size == 0 else left - int(rising_l[0])
    return left, right


def default_span_s(hand: PoseStream, eye: PoseStream) -> float:
    """Span of the relative motions: 0.2 s, at least three periods of the slower stream.

    Differencing over ``k`` samples divides the pose noise on the rates by ``k`` while the motion of a hand-held
    or robot capture (below a few Hz) passes a 0.2 s boxcar almost untouched (gain 0.76 at 2 Hz). The span
    acts as the prefilter of the generalised cross-correlation: the median error of the benchmark case
    (500 Hz hand, 30 Hz eye with eq. (17) noise) falls from 2.8 ms at one eye period to 0.7 ms at 0.2 s.
    """
    return max(0.2, 3.0 / min(hand.rate_hz, eye.rate_hz))


def default_grid_rate_hz(
    hand: PoseStream, eye: PoseStream, max_grid_rate_hz: float = 1000.0, max_divisor: int = MAX_RESAMPLE_DENOMINATOR
) -> float:
    """Rate of the correlation grid: the faster stream's rate (capped at ``max_grid_rate_hz``) divided by the
    largest integer that keeps it at least :data:`GRID_PER_SLOW_RATE` times the slower stream's rate, at most
    ``max_divisor`` (:func:`resample_signal`'s ``max_denominator``: a slower stream of a frame every few seconds,
    a camera starved of CPU, would otherwise ask for a grid the faster stream cannot be resampled onto).

    The screw signals carry the motion below ``1 / span`` (a few Hz), and the slower stream nothing above its
    Nyquist rate; the correlation's peak is a parabola over many grid periods at any of these rates (module
    docstring), so a finer grid adds cost (FFTs of the whole grid), not precision: on the benchmark's 500 Hz /
    30 Hz case a 125 Hz grid gives the offset error of the 500 Hz one (median 0.73 against 0.72 ms over 20
    seeds, differences 0.16 ms rms against errors of 0.9 ms rms).
    """
    fast = float(min(max(hand.rate_hz, eye.rate_hz), max_grid_rate_hz))
    slow = min(hand.rate_hz, eye.rate_hz)
    return fast / max(1, min(max_divisor, math.floor(fast / (GRID_PER_SLOW_RATE * slow))))


#: a correlation peak below this is refused (the pipeline's strict mode uses these defaults: one rule)
MIN_PEAK = 0.3
#: a second peak above this fraction of the main one makes the offset ambiguous: refused
MAX_AMBIGUITY = 0.9


def estimate_time_offset(
    hand: PoseStream,
    eye: PoseStream,
    *,
    max_offset_s: float | None = None,
    grid_rate_hz: float | None = None,
    min_peak: float = MIN_PEAK,
    max_ambiguity: float = MAX_AMBIGUITY,
    span_s: float | None = None,
    d_scale: float | None = None,
    translation: str = "klein",
    min_overlap_fraction: float = 0.5,
    min_angular_speed_std: float = 0.01,
    max_grid_rate_hz: float = 1000.0,
) -> TimeOffsetEstimate:
    """Time offset between a hand stream and an eye stream from their screw invariants (CHESS steps 1-3).

    Parameters
    ----------
    hand : PoseStream
        ``base_T_hand`` poses on the hand-stream clock.
    eye : PoseStream
        ``target_T_eye`` poses on the eye clock.
    max_offset_s : float, optional
        Search ``|offset| <= max_offset_s``; default half the duration of the shorter stream.
    grid_rate_hz : float, optional
        Rate of the common grid; default :func:`default_grid_rate_hz` (the faster stream's rate, capped at
        ``max_grid_rate_hz``, divided down to a few times the slower stream's rate).
    min_peak : float
        Refuse when the normalised correlation at the peak is below this.
    max_ambiguity : float
        Refuse when a secondary peak outside the main lobe reaches this fraction of the main peak.
    span_s : float, optional
        Span of the relative motions (see :func:`calib.screw.screw_invariants`); default
        :func:`default_span_s`. The same span is used for both streams so that both are smoothed alike.
    d_scale : float, optional
        Weight of the translational invariant against ``theta`` (default :func:`screw_scale`; 0 correlates
        ``theta`` alone).
    translation : {"klein", "d"}
        Translational invariant of the imaginary part (see :func:`resample_to_grid`); ``"d"`` is the paper's.
    min_overlap_fraction : float
        A lag is searched only if the valid signals overlap by this fraction of the shorter valid signal.
    min_angular_speed_std : float
        Refuse (``InsufficientMotionError``) when either stream's angular speed varies less than this (rad/s).

    Returns
    -------
    TimeOffsetEstimate
        ``offset_s`` such that an eye sample stamped ``t`` was taken at hand-stream time ``t + offset_s``.

    Raises
    ------
    InsufficientMotionError
        The streams barely rotate (or are too short for the span).
    TimeOffsetError
        The correlation peak is weak, ambiguous, at the edge of the search range, or no lag overlaps enough.
    """
    if not 0.0 < min_overlap_fraction <= 1.0:
        raise ValueError(f"min_overlap_fraction must be in (0, 1], got {min_overlap_fraction}")
    if max_offset_s is not None and not (np.isfinite(max_offset_s) and max_offset_s > 0):
        raise ValueError(f"max_offset_s must be positive, got {max_offset_s}")
    span = default_span_s(hand, eye) if span_s is None else float(span_s)
    origin_ns = int(min(hand.t_ns[0], eye.t_ns[0]))
    sig_h = screw_invariants(hand, origin_ns, span)
    sig_e = screw_invariants(eye, origin_ns, span)
    for sig in (sig_h, sig_e):
        _require_rotation(sig, min_angular_speed_std)
    fs = default_grid_rate_hz(hand, eye, max_grid_rate_hz) if grid_rate_hz is None else grid_rate_hz
    pair = resample_to_grid(sig_h, sig_e, fs, d_scale=d_scale, translation=translation)
    coverage = {"hand": _grid_coverage(pair.hand_valid, hand, fs), "eye": _grid_coverage(pair.eye_valid, eye, fs)}
    streams = {"hand": hand, "eye": eye}
    bridged = tuple(
        name
        for name in ("hand", "eye")
        if coverage[name] < MIN_GRID_COVERAGE and len(streams[name].gaps(BRIDGE_PERIODS))
    )
    if bridged:
        if "hand" in bridged:
            sig_h = screw_invariants(bridge_gaps(hand), origin_ns, span)
        if "eye" in bridged:
            sig_e = screw_invariants(bridge_gaps(eye), origin_ns, span)
        pair = resample_to_grid(sig_h, sig_e, fs, d_scale=d_scale, translation=translation)
        log.info("bridged the gaps of %s for the correlation (valid grid coverage %s)", ", ".join(bridged),
                 ", ".join(f"{name} {coverage[name]:.0%}" for name in bridged))  # fmt: skip
    if max_offset_s is None:
        max_offset_s = 0.5 * min(hand.duration_s, eye.duration_s)
    lags, rho, overlap, min_overlap = _correlate(pair, fs, max_offset_s, min_overlap_fraction)
    lags_s = lags / fs
    peak = _correlation_peak(rho, lags, fs, min_peak=min_peak, max_ambiguity=max_ambiguity,
                             max_offset_s=max_offset_s, min_overlap_s=min_overlap / fs)  # fmt: skip
    offset_s, peak_refined, ambiguity, curv = peak.offset_s, peak.peak, peak.ambiguity, peak.curvature
    k = peak.index
    overlap_s = float(overlap[k]) / fs
    curvature_per_s2 = curv * fs * fs
    sigma_s = _offset_sigma(pair, int(lags[k]), curvature_per_s2, block_s=max(1.0, 5.0 * span))
    log.info("time offset %+.4f s (peak %.3f, ambiguity %.2f, sigma %.2g s, grid %.1f Hz, span %.3f s)",
             offset_s, peak_refined, ambiguity, sigma_s, fs, span)  # fmt: skip
    return TimeOffsetEstimate(
        offset_s=float(offset_s),
        peak=float(peak_refined),
        ambiguity=ambiguity,
        secondary_lag_s=peak.secondary_lag_s,
        sigma_s=sigma_s,
        curvature_per_s2=float(curvature_per_s2),
        lags_s=lags_s,
        correlation=rho,
        overlap_s=overlap_s,
        grid_rate_hz=fs,
        span_s=span,
        resampled=pair,
        hand_signal=sig_h,
        eye_signal=sig_e,
        bridged=bridged,
    )


def _correlate(
    pair: ResampledPair, fs: float, max_offset_s: float, min_overlap_fraction: float
) -> tuple[NDArray[np.int64], FloatArray, NDArray[np.int64], int]:
    """The masked normalised cross-correlation of the two grid signals over ``|lag| <= max_offset_s``: lags
    (grid periods), correlation, overlap (grid samples) per lag, and the overlap a lag needed."""
    n_h, n_e = int(np.count_nonzero(pair.hand_valid)), int(np.count_nonzero(pair.eye_valid))
    if min(n_h, n_e) < 3:
        raise InsufficientMotionError(f"valid grid samples: hand {n_h}, eye {n_e}: the streams are too short")
    max_lag = int(np.floor(max_offset_s * fs + 1e-9))
    if max_lag < 2:
        raise TimeOffsetError(
            f"the offset search range of +-{max_offset_s:g} s spans fewer than 2 periods of the {fs:.1f} Hz "
            f"correlation grid: search at least +-{2.0 / fs:.3f} s, or give the offset if it is known"
        )
    min_overlap = max(3, int(np.ceil(min_overlap_fraction * min(n_h, n_e))))
    lags, rho, overlap = masked_ncc(pair.hand, pair.hand_valid, pair.eye, pair.eye_valid, max_lag, min_overlap)
    if not np.any(np.isfinite(rho)):
        raise TimeOffsetError(
            f"no lag within +-{max_offset_s:.3f} s overlaps the valid signals by {min_overlap / fs:.1f} s "
            f"(hand {n_h / fs:.1f} s, eye {n_e / fs:.1f} s valid)"
        )
    return lags, rho, overlap, min_overlap


def _require_rotation(sig: ScrewSignal, min_angular_speed_std: float) -> None:
    """Refuse a stream whose angular speed barely varies: its screw invariants carry no timing."""
    speed_std = float(np.std(sig.theta_rate[sig.valid])) if np.any(sig.valid) else 0.0
    if speed_std < min_angular_speed_std:
        raise InsufficientMotionError(
            f"{sig.name}: angular speed std {speed_std:.4f} rad/s (need {min_angular_speed_std:g}): "
            "the streams barely move, the time offset is unobservable"
        )


@dataclass(frozen=True)
class _Peak:
    """The correlation's main peak: grid index, sub-sample offset (s), height, curvature per grid period squared
    (< 0) and the highest secondary peak outside the main lobe (fraction of the main one, and its lag)."""

    index: int
    offset_s: float
    peak: float
    curvature: float
    ambiguity: float
    secondary_lag_s: float


def _correlation_peak(
    rho: FloatArray,
    lags: NDArray[np.int64],
    fs: float,
    *,
    min_peak: float,
    max_ambiguity: float,
    max_offset_s: float,
    min_overlap_s: float,
) -> _Peak:
    """The main peak of the normalised correlation ``rho`` over integer ``lags`` of the ``fs`` grid, refined by a
    parabola through its neighbours; refuses a weak, edge or ambiguous peak (:class:`TimeOffsetError`)."""
    lags_s = lags / fs
    k = int(np.nanargmax(rho))
    peak = float(rho[k])
    if peak < min_peak:
        raise TimeOffsetError(
            f"correlation peak {peak:.2f} below {min_peak:g} (at {lags_s[k]:+.3f} s): the screw motions of the "
            "two streams do not match"
        )
    if k == 0 or k == len(rho) - 1 or not (np.isfinite(rho[k - 1]) and np.isfinite(rho[k + 1])):
        raise TimeOffsetError(
            f"correlation peak {peak:.2f} at {lags_s[k]:+.3f} s is on the edge of the searched lags "
            f"(+-{max_offset_s:.3f} s, overlap >= {min_overlap_s:.1f} s): widen max_offset_s"
        )
    c_m, c_0, c_p = float(rho[k - 1]), peak, float(rho[k + 1])
    curv = c_m - 2.0 * c_0 + c_p  # per grid period squared, < 0 at a maximum
    frac = 0.5 * (c_m - c_p) / curv if curv < 0 else 0.0
    frac = float(np.clip(frac, -0.5, 0.5))
    offset_s = (lags[k] + frac) / fs
    slope = 0.5 * (c_p - c_m)
    peak_refined = min(1.0, c_0 + 0.5 * slope * frac)  # parabola's maximum
    left, right = _main_lobe(rho, k)
    outside = np.concatenate([rho[:left], rho[right + 1 :]])
    if outside.size and np.any(np.isfinite(outside)):
        j = int(np.nanargmax(np.concatenate([rho[:left], np.full(right + 1 - left, -np.inf), rho[right + 1 :]])))
        ambiguity = max(0.0, float(rho[j]) / peak)
        secondary_lag_s = float(lags_s[j])
    else:
        ambiguity, secondary_lag_s = 0.0, float("nan")
    if ambiguity >= max_ambiguity:
        raise TimeOffsetError(
            f"second peak at {secondary_lag_s:+.3f} s is {ambiguity:.2f} of the main peak at {offset_s:+.3f} s "
            f"(max {max_ambiguity:g}): the motion is too repetitive for the search range +-{max_offset_s:.3f} s"
        )
    return _Peak(k, float(offset_s), float(peak_refined), curv, ambiguity, secondary_lag_s)


def _offset_sigma(pair: ResampledPair, lag: int, curvature_per_s2: float, block_s: float) -> float:
    """One-sigma of the offset (s) from the residual at the peak and the curvature of the correlation.

    Near the true lag ``tau0`` the correlation ``J(tau) = sum (h(t + tau) - mu_h)(e(t) - mu_e)^*`` has slope
    ``J'(tau0) = sum h'(t + tau0) r(t)^*`` where ``r = (e - mu_e) - a (h - mu_h)`` is what the shifted hand signal
    does not explain (noise of both streams), so the peak moves by ``delta = -J' / J''``. ``J''`` is the measured
    curvature (``rho''`` times the energies), and the variance of ``J'`` is summed over blocks of ``block_s``
    (longer than the correlation time of the noise, which span differencing and resampling make coloured).
    """
    n = len(pair.hand)
    fs = pair.grid_rate_hz
    lo, hi = max(0, -lag), min(n, n - lag)
    h = pair.hand[lo + lag : hi + lag]
    hv = pair.hand_valid[lo + lag : hi + lag]
    e = pair.eye[lo:hi]
    m = hv & pair.eye_valid[lo:hi]
    m[1:-1] &= hv[:-2] & hv[2:]
    m[0] = m[-1] = False
    if np.count_nonzero(m) < 10 or not curvature_per_s2 < 0:
        return float("inf")
    dh = np.zeros_like(h)
    dh[1:-1] = 0.5 * (h[2:] - h[:-2]) * fs
    hc = h[m] - h[m].mean()
    ec = e[m] - e[m].mean()
    var_h = float(np.sum(np.abs(hc) ** 2))
    var_e = float(np.sum(np.abs(ec) ** 2))
    a = float(np.real(np.vdot(hc, ec))) / var_h
    prod = np.zeros(len(h))
    prod[m] = np.real(dh[m] * np.conj(ec - a * hc))
    block = max(1, round(block_s * fs))
    prod = np.concatenate([prod, np.zeros(-len(prod) % block)])
    var_slope = float(np.sum(prod.reshape(-1, block).sum(axis=1) ** 2))
    curvature_raw = -curvature_per_s2 * np.sqrt(var_h * var_e)
    return float(np.sqrt(var_slope) / curvature_raw)
