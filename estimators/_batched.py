"""N ESKFs whose IMU steps run in one compiled call: the batched vector env's estimator.

Each vehicle keeps its own ``Eskf`` object (the same class, options and code as alone), but its nominal state,
attitude matrix, covariance and accumulated transition live in rows of shared (N, ...) arrays, and its rest test
reads a row of a shared ring buffer of IMU samples (``RingRestDetector``). An IMU tick of all N filters is then
one call of ``eskf_propagate_batch`` (``estimators/_kernels.c``: the per-filter ``eskf_propagate`` code, row by
row) plus a few array writes, with no Python loop over the vehicles. Everything that happens at range epochs
(5 Hz by default: the range updates, the cell likelihood and its EP window, the zero-velocity update, the NLOS
test, the clock states) runs through the filter's own ``process`` with its state synchronized in and out
(``process``), so each vehicle's estimate has the bits of the same filter run alone.

What differs from a filter alone: no per-IMU-tick smoother records are kept (``Eskf.keeps_ticks`` is False; its
``smoothed_trajectory`` says so), which the online estimate never reads.
"""

from __future__ import annotations

import math

import numpy as np

from ._eskf import _G_Z, _NOMINAL, Eskf
from ._kernels import eskf_propagate_batch
from ._messages import ImuSample, Message
from ._registry import check_time
from ._stationary import RingRestDetector

_STATE, _COV, _PHI = 1, 2, 4  # eskf_propagate_batch's mode bits


class BatchedEskf:
    """``n`` slots, each holding one ``Eskf`` (``adopt``) or nothing.

    Args:
        n: the number of vehicles.
        imu_rate_hz: the IMU rate, to size the rest test's ring buffer to its window.
    """

    def __init__(self, n: int, imu_rate_hz: float = 200.0) -> None:
        self.n = int(n)
        self.imu_rate_hz = float(imu_rate_hz)
        self.x = np.zeros((n, 16))
        self.R = np.zeros((n, 3, 3))
        self.P = np.zeros((n, 15, 15))
        self.phi = np.zeros((n, 15, 15))
        self.t = np.zeros(n)
        self.hold_w, self.hold_a = np.zeros((n, 3)), np.zeros((n, 3))  # the held (last) IMU sample
        self.has_imu = np.zeros(n, bool)
        self.mode = np.zeros(n, np.uint8)  # eskf_propagate_batch's mode of each slot (0: empty)
        self.settled = np.ones(n, bool)  # Eskf.settled of each slot's filter
        self.n_rejected = np.zeros(n, np.int64)  # each filter's n_rejected and last NIS, as of its last range
        self.nis_last = np.zeros(n)
        self.filters: list[Eskf | None] = [None] * n
        self._P_rows = [self.P[i] for i in range(n)]  # the views the filters hold (identity tells a reassignment)
        self._phi_rows = [self.phi[i] for i in range(n)]
        self.qc = np.zeros((n, 15))  # each filter's continuous noise densities²
        self._ring: np.ndarray | None = None  # (n, L, 7): [t, ω, a] per IMU sample, for the rest tests
        self._count = np.zeros(n, np.int64)

    @staticmethod
    def supports(estimator: object) -> bool:
        """Whether ``estimator`` can join a batch: a fresh ``Eskf`` itself (not a subclass) without covariance
        blocks (``cov_block_s`` 0, the default)."""
        return (type(estimator) is Eskf and estimator.config.cov_block_s == 0 and estimator._imu is None
                and not estimator._ticks_t)

    def adopt(self, i: int, eskf: Eskf) -> None:
        """Put the fresh filter ``eskf`` in slot ``i`` (its state moves into the shared rows)."""
        if not self.supports(eskf):
            raise TypeError(f"slot {i}: a BatchedEskf holds fresh Eskf filters with cov_block_s=0, got {eskf!r}")
        self.qc[i] = eskf._qc
        self.x[i] = eskf._x
        eskf._x = self.x[i]
        eskf._q, eskf._b_g, eskf._v, eskf._b_a, eskf._p = (eskf._x[a:b] for a, b in _NOMINAL)
        self.R[i] = eskf._R
        eskf._R = self.R[i]
        self._P_rows[i][...] = eskf._P
        eskf._P = self._P_rows[i]
        self._phi_rows[i][...] = eskf._phi_acc
        eskf._phi_acc = self._phi_rows[i]
        self.t[i] = eskf._t
        self.has_imu[i] = False
        self._count[i] = 0
        if eskf._rest is not None:
            eskf._rest = RingRestDetector(eskf._rest, self._ring_for(eskf._rest.window_s), self._count, i)
        eskf.keeps_ticks = False
        self.filters[i] = eskf
        self._pull(i)

    def release(self, i: int) -> None:
        """Empty slot ``i``."""
        self.filters[i] = None
        self.mode[i] = 0
        self.settled[i] = True

    def imu(self, rows: np.ndarray, t: np.ndarray, w: np.ndarray, a: np.ndarray) -> None:
        """One IMU sample for each filter in ``rows`` (int indices): ``t`` (n,) [s], ``w``, ``a`` (n, 3), read at
        ``rows`` — what ``Eskf.process(ImuSample(t[i], w[i], a[i]))`` does for each, in one compiled call."""
        every = len(rows) == self.n  # all slots (as a rule): slices instead of gathers
        sel = slice(None) if every else rows
        tr, wr, ar, t_now = t[sel], w[sel], a[sel], self.t[sel]
        if not (np.isfinite(wr).all() and np.isfinite(ar).all() and (tr >= t_now - 1e-9).all()):
            bad = ~(np.isfinite(wr).all(axis=1) & np.isfinite(ar).all(axis=1)) | (tr < t_now - 1e-9)
            i = int(rows[np.argmax(bad)])  # the filter's own checks raise the error they raise alone
            check_time(float(self.t[i]), float(t[i]), "IMU sample")
            self.process(i, ImuSample(float(t[i]), w[i], a[i]))
        if not self.settled[sel].all():
            for i in rows[~self.settled[rows]].tolist():  # an epoch to close first (5 Hz): the filter's own code
                self._push(i)
                self.filters[i]._settle(float(t[i]))
                self._pull(i)
            t_now = self.t[sel]
        go = (tr - t_now > 0.0) & self.has_imu[sel]
        if every:
            dt, mode = tr - t_now, np.where(go, self.mode, 0).astype(np.uint8)
        else:
            dt, mode = np.zeros(self.n), np.zeros(self.n, np.uint8)
            dt[rows], mode[rows] = tr - t_now, np.where(go, self.mode[rows], 0)
        eskf_propagate_batch(self.x, self.R, self.P, self.phi, self.hold_w, self.hold_a, dt, mode, self.qc, _G_Z)
        self.t[sel] = np.maximum(t_now, tr)
        self.hold_w[sel], self.hold_a[sel] = wr, ar
        self.has_imu[sel] = True
        if self._ring is not None:
            count = self._count[sel]
            if not count.all():
                for i in rows[count == 0].tolist():  # an episode's first sample: the rest test's start time
                    if (f := self.filters[i]) is not None and f._rest is not None:
                        f._rest._t_first = float(t[i])
            self._ring[rows, count % self._ring.shape[1]] = np.column_stack([tr, wr, ar])
            self._count[sel] += 1

    def process(self, i: int, *messages: Message) -> None:
        """Any other messages for filter ``i`` (an epoch's ranges, say), in order, through its own ``process``."""
        self._push(i)
        process = self.filters[i].process
        for message in messages:
            process(message)
        self._pull(i)

    def filter(self, i: int) -> Eskf:
        """Filter ``i``, its scalar state brought up to date (its arrays are the shared rows)."""
        self._push(i)
        return self.filters[i]

    # -- internals ----------------------------------------------------------------------------
    def _ring_for(self, window_s: float) -> np.ndarray:
        size = math.ceil(window_s * self.imu_rate_hz * 1.25) + 8  # the window, with room for stamp jitter
        if self._ring is None or self._ring.shape[1] < size:
            ring = np.zeros((self.n, size, 7))
            if self._ring is not None:  # keep the other slots' samples in their places (k % L changes with L)
                for j in range(self.n):
                    old, count = self._ring[j], int(self._count[j])
                    keep = np.arange(max(count - len(old), 0), count)
                    ring[j, keep % size] = old[keep % len(old)]
            self._ring = ring
            for f in self.filters:
                if f is not None and isinstance(f._rest, RingRestDetector):
                    f._rest._rings = ring
        return self._ring

    def _push(self, i: int) -> None:
        """Filter ``i``'s scalar state from the shared rows into the object."""
        f = self.filters[i]
        f._t = float(self.t[i])
        f._imu = (self.hold_w[i].copy(), self.hold_a[i].copy()) if self.has_imu[i] else None

    def _pull(self, i: int) -> None:
        """Back into the shared rows after the filter's own code ran: a covariance or transition it replaced
        is copied into its row (a record that kept the row itself gets a copy first)."""
        f = self.filters[i]
        self.t[i] = f._t
        if f._P is not self._P_rows[i]:
            self._P_rows[i][...] = f._P
            f._P = self._P_rows[i]
        row = self._phi_rows[i]
        if f._phi_acc is not row:
            if f._epochs and f._epochs[-1][5] is row:
                f._epochs[-1][5] = row.copy()
            row[...] = f._phi_acc
            f._phi_acc = row
        self.mode[i] = _STATE | _COV | (_PHI if f.config.smoother or f._cs is not None else 0)
        self.settled[i] = f.settled
        self.n_rejected[i] = f.n_rejected
        self.nis_last[i] = f.nis[-1] if f.nis else 0.0
