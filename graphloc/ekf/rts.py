"""Rauch-Tung-Striebel smoothing of the EKF's forward run.

The forward pass records one node per prediction: the posterior (mean, covariance) the node
ends with, and the transition into it (Jacobian F, dt, the predicted mean). The predicted
covariance is not stored: it is F P F^T + dt Q again, recomputed in the backward pass.
Backward, with C = P_k F^T P_{k+1|k}^{-1}:

    x_k^s = x_k + C (x_{k+1}^s - x_{k+1|k})        (angle differences wrapped)
    P_k^s = P_k + C (P_{k+1}^s - P_{k+1|k}) C^T
"""

from __future__ import annotations

import numpy as np

from graphloc.ekf.fastpath import EYE, F_FLAT
from graphloc.ekf.state import ANGLES, wrap

CHUNK = 256  # nodes whose gains are solved in one call (~1 MB of 15x15s)


class RtsHistory:
    """The forward run, lean: float64 arrays appended to lists. Per node a 15x15 covariance,
    two 15-vectors and the 42 entries in which F differs from the identity (~2.5 kB)."""

    def __init__(self, process_noise: np.ndarray, compact: bool = False):
        """``compact``: every F is the EKF's (the identity but for the entries the
        prediction fills), so only those are kept."""
        self.Q = np.array(process_noise, dtype=float)
        self.compact = compact
        self.x_post: list[np.ndarray] = []
        self.p_post: list[np.ndarray] = []
        self.f: list[np.ndarray | None] = []  # F of the step into node k, its non-identity part
        self.dt: list[float] = []
        self.q_scale: list[float] = []  # pose-block scale of Q (dynamic process noise)
        # the augmented states' noise (GNSS biases, yaw offsets: filter.py)
        self.q_augmented: list[np.ndarray | None] = []
        self.x_prior: list[np.ndarray | None] = []

    def __len__(self) -> int:
        return len(self.f)

    @property
    def current(self) -> int:
        """Index of the node the filter is in now."""
        return len(self.f) - 1

    def open(self, f: np.ndarray | None = None, dt: float = 0.0, q_scale: float = 1.0,
             x_prior: np.ndarray | None = None, q_augmented: np.ndarray | None = None) -> None:
        """Start a node: the first (at initialization) or one reached by a prediction.
        ``q_augmented``: the noise of any augmented states over the step (F is then
        whole)."""
        self.f.append(None if f is None else f.take(F_FLAT) if self.compact else f.copy())
        self.dt.append(dt)
        self.q_scale.append(q_scale)
        self.q_augmented.append(None if q_augmented is None else q_augmented.copy())
        self.x_prior.append(None if x_prior is None else x_prior.copy())

    def close(self, x: np.ndarray, p: np.ndarray) -> None:
        """The posterior the open node ends with (the filter never mutates P in place)."""
        self.x_post.append(x.copy())
        self.p_post.append(p)

    def _q(self, k: int) -> np.ndarray:
        """Q of the step into node k, such that dt Q is its noise."""
        extra = self.q_augmented[k]
        if self.q_scale[k] == 1.0 and extra is None:
            return self.Q
        q = self.Q.copy()
        q[:6, :6] *= self.q_scale[k]
        if extra is not None:  # the 15's noise is dt Q, the augmented states' their own
            n = len(q)
            full = np.zeros((n + len(extra), n + len(extra)))
            full[:n, :n] = q
            if self.dt[k] > 0.0:  # (a step of 0 s adds no noise: theirs is 0 too)
                full[n:, n:] = extra / self.dt[k]
            q = full
        return q

    def smooth(self) -> tuple[list[np.ndarray], list[np.ndarray]]:
        """Smoothed means and covariances of every node, CHUNK nodes at a time backwards:
        the chunk's predicted covariances and gains first (they depend on the forward run
        only: one batched solve for the chunk), then the recursion through it."""
        n = len(self.x_post)
        if n == 0:
            return [], []
        xs: list[np.ndarray] = [np.empty(0)] * n
        ps: list[np.ndarray] = [np.empty(0)] * n
        xs[-1], ps[-1] = self.x_post[-1], self.p_post[-1]
        pi = np.pi
        for hi in range(n - 1, 0, -CHUNK):  # nodes hi - 1 down to lo
            lo = max(hi - CHUNK, 0)
            nodes = range(hi - 1, lo - 1, -1)
            priors, gains = self._priors_and_gains(nodes)
            # ndarray.dot rather than @ on these 15x15s: the same BLAS product (same bits),
            # with less call overhead (~0.3 us a product, four per node)
            for k, p_prior, c in zip(nodes, priors, gains, strict=True):
                d = xs[k + 1] - self.x_prior[k + 1]
                for a in ANGLES:
                    v = d.item(a)
                    if not -pi <= v <= pi:
                        d[a] = wrap(v)
                x = self.x_post[k] + c.dot(d)
                for a in ANGLES:
                    v = x.item(a)
                    if not -pi <= v <= pi:
                        x[a] = wrap(v)
                xs[k] = x
                ps[k] = self.p_post[k] + c.dot(ps[k + 1] - p_prior).dot(c.T)
        return xs, ps

    def _priors_and_gains(self, nodes: range) -> tuple[list[np.ndarray], list[np.ndarray]]:
        """For each node k: P_(k+1|k) = F P_k F^T + dt Q and the gain C = P_k F^T
        P_(k+1|k)^-1, as solve(P_(k+1|k), F P_k)^T (P_(k+1|k) symmetric), all the nodes' in
        one np.linalg.solve: the LAPACK call of a solve each, without the wrapper's ~10 us a
        call. Should one P_(k+1|k) be singular, each goes alone, the singular ones by the
        pseudo-inverse."""
        f_full = EYE.copy()  # compact F filled in place: the identity elsewhere
        f_full_t = f_full.T  # a view: follows the refills
        priors, fps = [], []
        for k in nodes:
            f: np.ndarray = self.f[k + 1]  # type: ignore[assignment]  # (only node 0 has no F)
            if self.compact:
                f_full.put(F_FLAT, f)
                f, f_t = f_full, f_full_t
            else:
                f_t = f.T
            fp = f.dot(self.p_post[k])
            q = self._q(k + 1)
            priors.append(fp.dot(f_t) + self.dt[k + 1] * q)
            fps.append(fp)
        try:
            solved = np.linalg.solve(np.array(priors), np.array(fps))
        except np.linalg.LinAlgError:
            return priors, [_gain(p, fp) for p, fp in zip(priors, fps, strict=True)]
        # (each gain a matrix of its own, as a solve of one would give: the products with it
        # then see the same memory layout)
        return priors, [g.copy().T for g in solved]


def _gain(p_prior: np.ndarray, fp: np.ndarray) -> np.ndarray:
    try:
        return np.linalg.solve(p_prior, fp).T
    except np.linalg.LinAlgError:
        return (np.linalg.pinv(p_prior) @ fp).T
