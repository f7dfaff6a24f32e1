"""
The lifted snapshot pairs a Koopman fit regresses on, and their sharing between fits.

psi(theta(j)) of every delay state of a smoothed window, relative to its newest position
(:mod:`koopman_nav.prediction.edmd` fits K on them). Candidates that differ only in their
truncation rank fit the same pairs: inside :class:`shared_snapshots` they are built once.
"""

from __future__ import annotations

import contextvars
import functools

from koopman_nav.prediction.config import KoopmanConfig
from koopman_nav.prediction.observables import LinearLift, make_lift
from koopman_nav.prediction.smoothing import LENGTH_CACHE_SIZE
import numpy as np
from numpy.typing import NDArray


@functools.lru_cache(maxsize=64)
def cached_lift(name: str, lags: tuple[int, ...], ts: float, constant: bool) -> LinearLift:
    """:func:`make_lift`, built once per configuration (its matrices are read-only)."""
    return make_lift(name, lags, ts, constant)


@functools.lru_cache(maxsize=LENGTH_CACHE_SIZE)
def _delay_index(length: int, lags: tuple[int, ...]) -> NDArray[np.intp]:
    """Row indices (length - max(lags), len(lags)) that gather delay states from a window."""
    index = np.arange(max(lags), length)[:, None] - np.asarray(lags)[None, :]
    index.setflags(write=False)
    return index


@functools.lru_cache(maxsize=LENGTH_CACHE_SIZE)
def _lift_gather_index(length: int, lags: tuple[int, ...]) -> NDArray[np.intp]:
    """Flat indices that gather [theta, 1] rows from [positions.ravel(), 1.0] in one take."""
    rows = _delay_index(length, lags)
    flat = (3 * rows[:, :, None] + np.arange(3)).reshape(rows.shape[0], -1)
    index = np.hstack([flat, np.full((rows.shape[0], 1), 3 * length)])
    index.setflags(write=False)
    return index


def _lifted_states(relative: NDArray[np.float64], lift: LinearLift, lags: tuple[int, ...]
                   ) -> NDArray[np.float64]:
    """psi(theta(j)) for every delay state of the window, row-wise."""
    if lift.is_identity_plus_constant:  # psi_p with the constant: one gather, the fit's case
        extended = np.empty(relative.size + 1)
        extended[:-1] = relative.ravel()
        extended[-1] = 1.0
        return extended[_lift_gather_index(relative.shape[0], lags)]
    index = _delay_index(relative.shape[0], lags)
    return lift.transform(relative[index].reshape(index.shape[0], -1))


# The snapshots built so far inside the innermost shared_snapshots block, or None outside.
_SHARED: contextvars.ContextVar[dict | None] = contextvars.ContextVar('shared_snapshots',
                                                                      default=None)


class Snapshots:
    """
    The snapshot pairs of one fit window and their Gram matrix psi_x^T psi_x.

    Candidates that differ only in their rank (the warm-up's 3 and 5) fit the same pairs.
    """

    __slots__ = ('origin', 'lift', 'psi_x', 'psi_y', 'exponent', 'gram')

    def __init__(self, origin: NDArray[np.float64], lift: LinearLift, psi_x: NDArray[np.float64],
                 psi_y: NDArray[np.float64], exponent: float | None) -> None:
        self.origin, self.lift, self.exponent = origin, lift, exponent
        self.psi_x, self.psi_y = psi_x, psi_y
        self.gram = psi_x.T @ psi_x


def snapshots(smoothed: NDArray[np.float64], config: KoopmanConfig) -> Snapshots:
    """
    Return the lifted snapshot pairs of the newest ``config.window_samples`` of ``smoothed``.

    Inside :class:`shared_snapshots`, those already built of the same array and layout.
    """
    shared = _SHARED.get()
    if shared is None:
        return _snapshots(smoothed, config)
    key = (id(smoothed), snapshot_layout(config))
    entry = shared.get(key)
    if entry is None:  # the entry keeps the array alive, so its id stays its own
        entry = shared[key] = (smoothed, _snapshots(smoothed, config))
    return entry[1]


def _snapshots(smoothed: NDArray[np.float64], config: KoopmanConfig) -> Snapshots:
    window = smoothed[-config.window_samples:]
    origin = window[-1].copy()
    lags = config.delay_lags
    lift = cached_lift(config.lifting, lags, config.ts, config.constant_observable)
    if lift.is_identity_plus_constant:  # psi_p with the constant: one gather, the fit's case
        extended = np.empty(window.size + 1)  # [relative positions, 1]
        np.subtract(window, origin, out=extended[:-1].reshape(window.shape))
        extended[-1] = 1.0
        psi = extended[_lift_gather_index(window.shape[0], lags)]
    else:
        psi = _lifted_states(window - origin, lift, lags)
    if config.snapshots == 'all':
        psi_x, psi_y, exponent = psi[:-1], psi[1:], None
    elif config.snapshots == 'strided':
        stride = config.stride_samples or config.kappa_samples
        psi_x, psi_y, exponent = psi[:-stride], psi[stride:], 1.0 / stride
    else:
        kappa = config.kappa_samples
        strided = psi[::-1][::kappa][:config.history_vectors][::-1]
        psi_x, psi_y, exponent = strided[:-1], strided[1:], 1.0 / kappa
    return Snapshots(origin, lift, psi_x, psi_y, exponent)


def snapshot_layout(config: KoopmanConfig) -> tuple:
    """Return what :func:`snapshots` reads of ``config``: equal layouts give equal snapshots."""
    return (config.window_samples, config.delay_lags, config.lifting, config.ts,
            config.constant_observable, config.snapshots, config.stride_samples,
            config.kappa_samples, config.history_vectors)


class shared_snapshots:  # noqa: N801 (used as a context manager, like a function)
    """
    Let the fits inside the ``with`` block share their :func:`snapshots` per smoothed window.

    A fit of the same ``smoothed`` array (the same object, unchanged inside the block) with an
    equal :func:`snapshot_layout` reuses the lifted pairs and their Gram matrix: the ranked
    candidates of the warm-up differ only in their rank.
    """

    __slots__ = ('_token',)

    def __enter__(self) -> None:
        self._token = _SHARED.set({})

    def __exit__(self, *_: object) -> None:
        _SHARED.reset(self._token)
