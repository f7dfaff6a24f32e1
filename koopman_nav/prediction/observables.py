"""
Lifting functions (observables) psi of the delay-embedded obstacle state, with exact inverses.

The state is the delay embedding theta(k) = [p(k - l_0); p(k - l_1); ...; p(k - l_{n-1})] of the
obstacle position p [m] at sample lags l_0 = 0 < l_1 < ... (the paper: lags 0, 3, 6, i.e.
T_theta = 3 Ts). The paper's three lifts are

- ``p``:   psi_p(theta)   = theta                         (positions),
- ``pv``:  psi_pv(theta)  = [theta; v_0; ...; v_{n-2}]    (positions and velocities),
- ``pva``: psi_pva(theta) = [theta; v...; a_0; ...; a_{n-3}]  (and accelerations),

with v_j = (p(k - l_j) - p(k - l_{j+1})) / ((l_{j+1} - l_j) Ts) [m/s] and
a_j = (v_j - v_{j+1}) / ((l_{j+2} - l_j) Ts / 2) [m/s^2], finite differences of the delayed
positions. Optionally a constant observable 1 is appended, so the operator can carry an offset
(a circle's centre, a line's velocity) without it being a fixed point of the data.

Every lift here is affine in theta, psi(theta) = L theta + c, and its first rows are theta itself,
so the inverse is exact: psi^-1(z) = z[:3 n]. Data is row-wise: theta has shape (n_samples, 3 n).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

LIFTING_NAMES = ('p', 'pv', 'pva')
"""The lifting functions of the paper, in order of richness."""


@dataclass(frozen=True)
class LinearLift:
    """
    An affine lift psi(theta) = matrix @ theta + offset whose first rows are theta.

    Attributes
    ----------
    name: 'p', 'pv' or 'pva'.
    matrix: (n_psi, 3 n_lags) linear part.
    offset: (n_psi,) constant part (1 in the last row when the constant observable is on).

    """

    name: str
    matrix: NDArray[np.float64]
    offset: NDArray[np.float64]
    is_identity_plus_constant: bool = field(default=False, init=False)
    is_identity: bool = field(default=False, init=False)

    def __post_init__(self) -> None:
        n_state = self.matrix.shape[1]
        identity = np.eye(n_state)
        object.__setattr__(self, 'is_identity', self.matrix.shape[0] == n_state
                           and np.array_equal(self.matrix, identity) and not self.offset.any())
        object.__setattr__(self, 'is_identity_plus_constant',
                           self.matrix.shape[0] == n_state + 1
                           and np.array_equal(self.matrix[:n_state], identity)
                           and not self.matrix[n_state].any()
                           and np.array_equal(self.offset, np.eye(n_state + 1)[n_state]))

    @property
    def state_dim(self) -> int:
        """Dimension of theta, 3 n_lags."""
        return self.matrix.shape[1]

    @property
    def dim(self) -> int:
        """Dimension of psi."""
        return self.matrix.shape[0]

    def transform(self, theta: NDArray[np.float64]) -> NDArray[np.float64]:
        """psi(theta) for row-wise theta (n, 3 n_lags) -> (n, n_psi); a 1-D theta gives 1-D psi."""
        # Fast paths for psi_p (with or without the constant): the fit calls this on every refit.
        if self.is_identity:
            return theta.copy()
        if self.is_identity_plus_constant:
            ones = np.ones(theta.shape[:-1] + (1,))
            return np.concatenate([theta, ones], axis=-1)
        return theta @ self.matrix.T + self.offset

    def inverse(self, psi: NDArray[np.float64]) -> NDArray[np.float64]:
        """psi^-1: the theta rows of psi (n, n_psi) -> (n, 3 n_lags); exact for any psi(theta)."""
        return psi[..., :self.state_dim]


def make_lift(name: str, lags: tuple[int, ...], ts: float, constant: bool) -> LinearLift:
    """
    Build the lift ``name`` ('p', 'pv', 'pva') for ``lags`` [samples] at period ``ts`` [s].

    Raises ValueError for an unknown name, unsorted lags, or too few lags for the differences.
    """
    if name not in LIFTING_NAMES:
        raise ValueError(f'lifting: expected one of {LIFTING_NAMES}, got {name!r}')
    lags = tuple(int(lag) for lag in lags)
    if len(lags) < 1 or lags[0] != 0 or any(b <= a for a, b in zip(lags, lags[1:])):
        raise ValueError(f'delay_lags: expected strictly increasing sample lags starting at 0, '
                         f'got {lags}')
    needed = {'p': 1, 'pv': 2, 'pva': 3}[name]
    if len(lags) < needed:
        raise ValueError(f'lifting {name!r} needs at least {needed} delay lags, got {lags}')
    n_state = 3 * len(lags)
    eye3 = np.eye(3)
    identity = np.eye(n_state)
    blocks = [identity]
    velocity_rows = []
    if name in ('pv', 'pva'):
        for j in range(len(lags) - 1):
            row = np.zeros((3, n_state))
            spacing_s = (lags[j + 1] - lags[j]) * ts
            row[:, 3 * j:3 * j + 3] = eye3 / spacing_s
            row[:, 3 * (j + 1):3 * (j + 1) + 3] = -eye3 / spacing_s
            velocity_rows.append(row)
        blocks.extend(velocity_rows)
    if name == 'pva':
        for j in range(len(lags) - 2):
            spacing_s = 0.5 * (lags[j + 2] - lags[j]) * ts
            blocks.append((velocity_rows[j] - velocity_rows[j + 1]) / spacing_s)
    matrix = np.vstack(blocks)
    offset = np.zeros(matrix.shape[0])
    if constant:
        matrix = np.vstack([matrix, np.zeros((1, n_state))])
        offset = np.append(offset, 1.0)
    matrix.setflags(write=False)
    offset.setflags(write=False)
    return LinearLift(name=name, matrix=matrix, offset=offset)
