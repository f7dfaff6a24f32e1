"""
EDMD fit and rollout of a Koopman operator on a delay-embedded position window.

Pure numerics behind :mod:`koopman_nav.prediction.koopman`. Data is row-wise (one sample per
row), operators column-wise (z' = K z), as in pykoopman. Coordinates are relative to an origin
(the newest smoothed position), so fits are translation invariant.

The fit is EDMD (Williams et al. 2015) with the paper's pseudo-inverse,
K_tilde = Psi_Y^T pinv(Psi_X^T), optionally truncated to rank r (projected DMD). A truncated fit
factors as K = U W^T with U, W of r columns, and the lifted rollout then runs on the r-dimensional
state w = W^T psi(theta): the same numbers at a fraction of the cost.
"""

from __future__ import annotations

from dataclasses import dataclass
import functools
import math

from koopman_nav.prediction.config import KoopmanConfig
from koopman_nav.prediction.observables import LinearLift
from koopman_nav.prediction.snapshots import snapshots
import numpy as np
from numpy.typing import NDArray
import scipy.linalg
from scipy.linalg import lapack

_syevr = lapack.dsyevr
_geev = lapack.dgeev


class FitError(RuntimeError):
    """A Koopman fit or rollout that is unusable; the message says why."""


@dataclass(frozen=True)
class KoopmanModel:
    """
    A fitted Koopman predictor, in coordinates relative to ``origin``.

    The rollout state s is theta for the 'lifted' rollout and the last max(lags) + 1 positions
    for the 'shift' rollout; one step is the affine map s' = F s + g. A rank-truncated lifted fit
    also carries the reduced form w' = R w + h, w_0 = E s + e, positions p = C w, and then the
    full matrices are only formed when asked for.

    Attributes
    ----------
    factors: (u, w), K_tilde = u w^T with u, w of shape (n_psi, rank).
    fractional_operator: K = K_tilde^(1/stride) when the snapshots were strided, else None.
    lift, lags, rollout_mode: what the fit used.
    origin: (3,) position [m] subtracted from every position before the fit.
    singular_values: singular values of the snapshot matrix, largest first.
    reduced: (M, [[E, e], [0, 1]], [C, 0]) of the reduced rollout (see
        :func:`_reduced_rollout`), or None.

    """

    factors: tuple[NDArray[np.float64], NDArray[np.float64]]
    fractional_operator: NDArray[np.float64] | None
    lift: LinearLift
    lags: tuple[int, ...]
    rollout_mode: str
    origin: NDArray[np.float64]
    singular_values: NDArray[np.float64]
    reduced: tuple[NDArray[np.float64], ...] | None = None

    @property
    def rank(self) -> int:
        """Singular values kept by the fit."""
        return self.factors[0].shape[1]

    @functools.cached_property
    def operator_kappa(self) -> NDArray[np.float64]:
        """(n_psi, n_psi) K_tilde at the snapshot spacing (K itself for 'all' snapshots)."""
        u, w = self.factors
        return u @ w.T

    @property
    def operator(self) -> NDArray[np.float64]:
        """(n_psi, n_psi) one-step Koopman operator K at Ts."""
        if self.fractional_operator is not None:
            return self.fractional_operator
        return self.operator_kappa

    @functools.cached_property
    def _rollout_map(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        return _rollout_map(self.operator, self.lift, self.lags, self.rollout_mode)

    @property
    def rollout_matrix(self) -> NDArray[np.float64]:
        """F (n_s, n_s) of the one-step rollout map s' = F s + g."""
        return self._rollout_map[0]

    @property
    def rollout_offset(self) -> NDArray[np.float64]:
        """Return g (n_s,) of the one-step rollout map."""
        return self._rollout_map[1]

    @functools.cached_property
    def _position_maps(self) -> dict[int, tuple[NDArray[np.float64], NDArray[np.float64]]]:
        """Return the rollout maps of :func:`position_map` built so far, by horizon."""
        return {}

    @property
    def spectral_radius(self) -> float:
        """
        Largest |eigenvalue| of the fitted one-step dynamics (above 1: they grow).

        That of the reduced rollout map when there is one (r x r), else that of K (the long
        'shift' rollout state has the same dynamics at a far larger size).
        """
        return _spectral_radius(self.reduced[0][:-1, :-1] if self.reduced is not None
                                else self.operator)


def _spectral_radius(matrix: NDArray[np.float64]) -> float:
    """Return the largest |eigenvalue| of a square matrix (inf if LAPACK fails)."""
    # LAPACK's dgeev directly: numpy's wrapper costs twice the solve on a 5 x 5 matrix.
    real, imaginary, _, _, info = _geev(matrix, compute_vl=0, compute_vr=0)
    if info != 0:
        return math.inf
    return float(np.hypot(real, imaginary).max())


def truncated_regression(x: NDArray[np.float64], y: NDArray[np.float64], rank: int,
                         rcond: float, gram: NDArray[np.float64] | None = None
                         ) -> tuple[NDArray[np.float64], NDArray[np.float64],
                                    NDArray[np.float64], int]:
    """
    Least squares K^T = pinv_r(x) y, with the pseudo-inverse truncated to ``rank``.

    Works on the Gram matrix x^T x (d x d) instead of x (n x d): its eigenvectors are x's right
    singular vectors and its eigenvalues their squares, and the symmetric eigensolver on it is
    faster than an SVD of x, the largest cost of the fit (docs/design/prediction.md, "Gram
    matrix"). Singular values below
    ``rcond`` times the largest are dropped. ``gram``: x^T x, when the caller has it.

    Returns
    -------
    (u, w, singular_values, kept): K^T = w u^T, i.e. K = u w^T, with u, w of shape (d, kept);
    the singular values largest first (only the top ``rank`` are computed when rank > 0).

    """
    if gram is None:
        gram = x.T @ x
    dim = gram.shape[0]
    if 0 < rank < dim:
        # Only the top `rank` eigenpairs: LAPACK's MRRR driver is faster than a full solve, and
        # called directly because scipy.linalg.eigh's checks cost as much as they save here.
        eigenvalues, eigenvectors, _, _, info = _syevr(gram, range='I', il=dim - rank + 1,
                                                       iu=dim)
        if info != 0:
            raise FitError(f'symmetric eigensolver failed (LAPACK info {info})')
        eigenvalues, eigenvectors = eigenvalues[:rank], eigenvectors[:, :rank]
    else:
        eigenvalues, eigenvectors = np.linalg.eigh(gram)
    eigenvalues, eigenvectors = eigenvalues[::-1], eigenvectors[:, ::-1]
    singular_values = np.sqrt(np.maximum(eigenvalues, 0.0))  # np.clip's wrapper costs more
    if not singular_values[0] > 0.0:
        raise FitError('snapshot matrix is zero')
    kept = int(np.count_nonzero(singular_values > rcond * singular_values[0]))
    if rank > 0:
        kept = min(kept, rank)
    basis = eigenvectors[:, :kept]
    # K^T = basis diag(1/s^2) basis^T x^T y  =>  K = u basis^T with u = y^T x basis diag(1/s^2)
    u = (y.T @ (x @ basis)) / eigenvalues[:kept]
    return u, basis, singular_values, kept


def fractional_power(matrix: NDArray[np.float64], exponent: float,
                     max_phase_rad: float = math.pi) -> NDArray[np.float64]:
    """
    Real part of matrix^exponent, by eigendecomposition (Schur-Pade when that is ill-posed).

    The eigendecomposition is far cheaper than ``scipy.linalg.fractional_matrix_power``
    (docs/design/prediction.md, "Fractional power"); the two agree to 1e-10 when the
    eigenvectors are well conditioned, and the Schur-Pade algorithm takes over when they are
    not. Raises FitError when an eigenvalue that matters (above 1e-3 of the largest) turns by
    more than ``max_phase_rad`` per application: its principal root would then alias the motion.
    """
    eigenvalues, eigenvectors = np.linalg.eig(matrix)
    if max_phase_rad < math.pi:
        magnitude = np.abs(eigenvalues)
        significant = magnitude > 1e-3 * magnitude.max()
        worst = float(np.abs(np.angle(eigenvalues[significant])).max(initial=0.0))
        if worst > max_phase_rad:
            raise FitError(f'an eigenvalue turns {worst:.2f} rad per snapshot, beyond '
                           f'max_eigen_phase_rad = {max_phase_rad:.2f}: snapshots too far apart')
    if np.linalg.cond(eigenvectors) < 1e8:
        powered = (eigenvectors * eigenvalues.astype(complex) ** exponent) @ np.linalg.inv(
            eigenvectors)
    else:
        powered = scipy.linalg.fractional_matrix_power(matrix, exponent)
    result = np.real(powered)
    if not np.isfinite(result).all():
        raise FitError('fractional matrix power is not finite')
    return result


def fit_koopman(smoothed: NDArray[np.float64], config: KoopmanConfig) -> KoopmanModel:
    """
    Fit the Koopman operator on a smoothed window (L, 3), newest last; FitError if unusable.

    ``smoothed`` must hold at least ``config.min_samples`` rows; the newest
    ``config.window_samples`` are used.
    """
    pairs = snapshots(smoothed, config)
    psi_x, psi_y, exponent, lift = pairs.psi_x, pairs.psi_y, pairs.exponent, pairs.lift
    if psi_x.shape[0] < 2:
        raise FitError(f'only {psi_x.shape[0]} snapshot pair(s)')
    u, w, singular_values, kept = truncated_regression(psi_x, psi_y, config.rank, config.rcond,
                                                       pairs.gram)
    if not (np.isfinite(u).all() and np.isfinite(w).all()):
        raise FitError('Koopman operator is not finite')
    fractional = None
    if exponent is not None:
        fractional = fractional_power(u @ w.T, exponent, config.max_eigen_phase_rad)
    reduced = None
    if exponent is None and config.rollout == 'lifted' and kept < lift.dim:
        # The growth guard first: it needs only the reduced transition, and a fit it rejects
        # (a third of the warm-up's) then builds nothing else.
        if lift.is_identity_plus_constant:  # psi = [theta; 1]: W^T L and W^T c are W^T's columns
            encoder = np.ascontiguousarray(w.T[:, :lift.state_dim])
            encoder_offset = w[lift.state_dim]
        else:
            encoder, encoder_offset = w.T @ lift.matrix, w.T @ lift.offset
        transition = encoder @ u[:lift.state_dim]
        _check_growth(_spectral_radius(transition), config)
        reduced = _reduced_rollout(u, encoder, encoder_offset, transition)
    model = KoopmanModel(factors=(u, w), fractional_operator=fractional, lift=lift,
                         lags=config.delay_lags, rollout_mode=config.rollout,
                         origin=pairs.origin, singular_values=singular_values, reduced=reduced)
    if reduced is None:
        _check_growth(model.spectral_radius, config)
    return model


def _check_growth(radius: float, config: KoopmanConfig) -> None:
    """Raise FitError when the fitted dynamics grow faster than ``max_growth_per_s``."""
    if math.isfinite(config.max_growth_per_s):
        limit = config.max_growth_per_s ** config.ts
        if radius > limit:
            raise FitError(f'unstable fit: spectral radius {radius:.4f} per step exceeds '
                           f'max_growth_per_s ** ts = {limit:.4f}')


def _rollout_map(operator: NDArray[np.float64], lift: LinearLift, lags: tuple[int, ...],
                 rollout: str) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """
    Return the affine map s' = F s + g one rollout step applies to the rollout state s.

    'lifted': s = theta and theta' = psi^-1(K psi(theta)), affine since psi is.
    'shift': s = [p(k); p(k-1); ...; p(k - max lag)]; the newest position is the first block of
    psi^-1(K psi(theta(s))) and the others shift by one sample, so the delayed blocks stay the
    positions they are.
    """
    n_theta = lift.state_dim
    step_matrix = operator[:n_theta] @ lift.matrix
    step_offset = operator[:n_theta] @ lift.offset
    if rollout == 'lifted':
        return step_matrix, step_offset
    n_state = 3 * (max(lags) + 1)
    rollout_matrix = np.zeros((n_state, n_state))
    for block, lag in enumerate(lags):
        rollout_matrix[:3, 3 * lag:3 * lag + 3] = step_matrix[:3, 3 * block:3 * block + 3]
    rollout_matrix[3:, :-3] = np.eye(n_state - 3)
    rollout_offset = np.zeros(n_state)
    rollout_offset[:3] = step_offset[:3]
    return rollout_matrix, rollout_offset


def _reduced_rollout(u: NDArray[np.float64], encoder: NDArray[np.float64],
                     encoder_offset: NDArray[np.float64], transition: NDArray[np.float64]
                     ) -> tuple[NDArray[np.float64], ...]:
    """
    (M, [[E, e], [0, 1]], [C, 0]) of the reduced rollout on w_mu = W^T psi(theta_mu).

    From K = u w^T: theta' = P u w (P the first n_theta rows), so w' = W^T psi(theta') =
    W^T (L P u w + c) = R w + h, with w_0 = E theta_0 + e and positions p = C w. M is the
    augmented [[R, h], [0, 1]] that :func:`_orbit_readout` raises to powers; the other two
    act on the augmented [theta_0; 1] and [w; 1]. Given E = W^T L, e = W^T c and R = E P u.
    """
    readout = np.zeros((3, u.shape[1] + 1))
    readout[:, :-1] = u[:3]
    return (_augmented(transition, encoder_offset), _augmented(encoder, encoder_offset),
            readout)


def _augmented(matrix: NDArray[np.float64], offset: NDArray[np.float64]) -> NDArray[np.float64]:
    """Return [[A, b], [0, 1]]: the affine map x' = A x + b as one linear map on [x; 1]."""
    rows, columns = matrix.shape
    augmented = np.zeros((rows + 1, columns + 1))
    augmented[:rows, :columns] = matrix
    augmented[:rows, columns] = offset
    augmented[rows, columns] = 1.0
    return augmented


def rollout_state(smoothed: NDArray[np.float64], model: KoopmanModel, config: KoopmanConfig
                  ) -> NDArray[np.float64]:
    """Return the rollout state s of the newest sample of ``smoothed`` (L, 3), origin-relative."""
    if config.rollout == 'lifted':
        return (smoothed[lag_rows(config.delay_lags)] - model.origin).reshape(-1)
    return (smoothed[::-1][:max(config.delay_lags) + 1] - model.origin).reshape(-1)


@functools.lru_cache(maxsize=64)
def lag_rows(lags: tuple[int, ...]) -> NDArray[np.intp]:
    """Return the rows -1 - lags of a window: the delayed positions of its newest sample."""
    rows = -1 - np.asarray(lags)
    rows.setflags(write=False)
    return rows


def _orbit_readout(augmented: NDArray[np.float64], readout: NDArray[np.float64], count: int
                   ) -> NDArray[np.float64]:
    """
    Rows [R; R M; R M^2; ...; R M^(count - 1)] (3 count, n + 1) of readout R (3, n + 1).

    By doubling: with M^m, the blocks m .. 2m - 1 are the blocks 0 .. m - 1 times M^m, so
    log2(count) matrix products instead of count dependent steps.
    """
    rows = readout.shape[0]
    filled = rows
    while filled < 3 * count:
        filled *= 2
    blocks = np.empty((filled, readout.shape[1]))  # every doubling in place, no concatenation
    blocks[:rows] = readout
    power = augmented
    while rows < 3 * count:
        np.matmul(blocks[:rows], power, out=blocks[rows:2 * rows])
        rows *= 2
        if rows < 3 * count:
            power = power @ power
    return blocks[:3 * count]


# A full rollout state up to this size is rolled out by doubling; above it (the long 'shift'
# state) squaring the matrix costs more than stepping.
_DOUBLING_MAX_STATE = 40


def position_map(model: KoopmanModel, steps: int
                 ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """
    Return (A, b): the positions after 1 .. ``steps`` rollout steps are (A s + b) (3 steps,).

    Relative to the origin, row-major. The rollout is affine in its start state s, so a fit's
    map is built once per horizon and each prediction is then one matrix-vector product
    (docs/design/prediction.md, "Rollout map"): the reduced fits' positions C w_mu, mu = 0 ..
    steps - 1, from [w_0; 1] = [[E, e], [0, 1]] [s; 1]; the full ones' the first rows of
    [[F, g], [0, 1]]^mu [s; 1], mu = 1 .. steps.
    """
    maps = model._position_maps
    cached = maps.get(steps)
    if cached is None:
        if model.reduced is not None:
            augmented, encoder, readout = model.reduced
            affine = _orbit_readout(augmented, readout, steps) @ encoder
        else:
            augmented = _augmented(model.rollout_matrix, model.rollout_offset)
            affine = _orbit_readout(augmented, augmented[:3], steps)
        cached = maps[steps] = affine[:, :-1], affine[:, -1]
    return cached


def uses_position_map(model: KoopmanModel) -> bool:
    """Tell whether the model's rollout runs as one affine map (:func:`position_map`)."""
    if model.reduced is not None:
        return True
    lags = model.lags
    size = 3 * len(lags) if model.rollout_mode == 'lifted' else 3 * (max(lags) + 1)
    return size <= _DOUBLING_MAX_STATE


def rollout(model: KoopmanModel, state: NDArray[np.float64], steps: int) -> NDArray[np.float64]:
    """
    Positions (steps, 3) [m] after 1 .. ``steps`` rollout steps from ``state``.

    Raises FitError if they are not finite.
    """
    with np.errstate(over='ignore', invalid='ignore'):  # a wild fit overflows: caught below
        predictions = _rollout_positions(model, state, steps)
    if not np.isfinite(predictions).all():
        raise FitError('rollout is not finite')
    return predictions


def _rollout_positions(model: KoopmanModel, state: NDArray[np.float64], steps: int
                       ) -> NDArray[np.float64]:
    if model.reduced is not None or state.size <= _DOUBLING_MAX_STATE:
        matrix, offset = position_map(model, steps)
        return (matrix @ state + offset).reshape(steps, 3) + model.origin
    predictions = np.empty((steps, 3))
    matrix, offset = model.rollout_matrix, model.rollout_offset
    for step in range(steps):
        state = matrix @ state + offset
        predictions[step] = state[:3]
    predictions += model.origin
    return predictions


def check_speed(last_position: NDArray[np.float64], predictions: NDArray[np.float64], ts: float,
                max_speed_m_s: float) -> None:
    """Raise FitError if any predicted step is faster than ``max_speed_m_s``."""
    steps = np.empty_like(predictions)
    steps[0] = predictions[0] - last_position
    np.subtract(predictions[1:], predictions[:-1], out=steps[1:])
    fastest = math.sqrt(float(np.einsum('ij,ij->i', steps, steps).max())) / ts
    if fastest > max_speed_m_s:
        raise FitError(f'rollout speed {fastest:.3g} m/s exceeds max_speed_m_s = '
                       f'{max_speed_m_s:g}')
