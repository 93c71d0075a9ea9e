"""Reduced-rank extrapolation (RRE) of window-end states, per lattice of a batch (NumPy).

For states x_0 .. x_m taken W steps apart and their changes u_i = x_(i+1) - x_i, RRE picks
weights gamma with sum 1 that minimise ||sum_i gamma_i u_i|| and returns
x = sum_i gamma_i x_(i+1). If the W-step map is linear, x_(i+1) = A x_i + b, the combined change
is the residual of x as a fixed point, so this is GMRES on (I - A) x = b in disguise: m states
remove up to m slow modes at once. The lattice-Boltzmann map of a Stokes flow is linear up to
the tiny rho u u term, so the extrapolated state is a much better start than the last one.

Everything is float64 and done in a fixed order, so the result does not depend on threads.
"""

from __future__ import annotations

import numpy as np

MAX_WEIGHT_SUM = 1e7
"""Extrapolations whose weights have sum |gamma_i| above this are refused (ill-conditioned)."""


def rre_weights(gram: np.ndarray) -> np.ndarray | None:
    """Weights gamma (sum 1) minimising gamma^T G gamma for the Gram matrix G of the changes.

    Solves the constrained problem through its KKT system (G may be singular: the changes of a
    linear iteration become dependent once the slow modes are spanned), with G scaled to unit
    diagonal. Returns None when a change vanishes or the weights are too large to trust.
    """
    gram = np.asarray(gram, dtype=np.float64)
    m = gram.shape[0]
    scale = np.sqrt(np.diag(gram)) if m else np.zeros(0)
    if m < 1 or not np.all(scale > 0) or not np.all(np.isfinite(gram)):
        return None
    constraint = 1.0 / scale  # sum(gamma) = sum(beta / scale) with gamma = beta / scale
    kkt = np.zeros((m + 1, m + 1))
    kkt[:m, :m] = gram / np.outer(scale, scale)
    kkt[:m, m] = constraint
    kkt[m, :m] = constraint
    right = np.zeros(m + 1)
    right[m] = 1.0
    beta = np.linalg.lstsq(kkt, right, rcond=1e-14)[0][:m]
    gamma = beta / scale
    total = gamma.sum()
    if not np.isfinite(total) or total == 0.0:
        return None
    gamma = gamma / total
    if np.abs(gamma).sum() > MAX_WEIGHT_SUM:
        return None
    return gamma


class Extrapolator:
    """Collects window-end states [9, n_cells] of a batch and extrapolates each lattice.

    Args:
        depth: changes per extrapolation (states kept: depth + 1).
        cell_starts: int [B + 1]: lattice b owns cells ``cell_starts[b] .. cell_starts[b+1]-1``.
    """

    def __init__(self, depth: int, cell_starts: np.ndarray) -> None:
        if depth < 1:
            raise ValueError(f"depth must be >= 1, got {depth}")
        self.depth = depth
        self.cell_starts = np.asarray(cell_starts, dtype=np.int64)
        self.batch_size = len(self.cell_starts) - 1
        self.states: list[np.ndarray] = []
        self._changes: list[np.ndarray] = []
        self._gram = np.zeros((self.batch_size, depth, depth))

    @property
    def full(self) -> bool:
        """Whether ``depth`` changes have been collected."""
        return len(self._changes) == self.depth

    @property
    def nbytes(self) -> int:
        """Host memory held by the kept states and changes."""
        return sum(a.nbytes for a in self.states) + sum(a.nbytes for a in self._changes)

    def restart(self, state: np.ndarray) -> None:
        """Forget the collected states; ``state`` becomes x_0."""
        self.states = [np.array(state, dtype=np.float64)]
        self._changes = []
        self._gram[:] = 0.0

    def add(self, state: np.ndarray) -> None:
        """Append the next window-end state (W steps after the last one)."""
        if not self.states:
            self.restart(state)
            return
        if self.full:
            raise RuntimeError("the extrapolator is full; call extrapolate() and restart()")
        state = np.array(state, dtype=np.float64)
        change = state - self.states[-1]
        k = len(self._changes)
        self._changes.append(change)
        self.states.append(state)
        starts = self.cell_starts[:-1]
        for i, other in enumerate(self._changes):
            products = np.einsum("qn,qn->n", change, other)
            dots = np.add.reduceat(products, starts) if products.size else np.zeros(0)
            self._gram[:, k, i] = dots
            self._gram[:, i, k] = dots

    def extrapolate(self, which: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(state [9, n_cells], done [B]): the RRE state of each selected lattice.

        Lattices not selected (``which`` False), or whose weights are refused, keep the last
        state; ``done`` says which were extrapolated.
        """
        if len(self._changes) < 1:
            raise RuntimeError("need at least two states to extrapolate")
        m = len(self._changes)
        out = self.states[-1].copy()
        done = np.zeros(self.batch_size, dtype=bool)
        for b in range(self.batch_size):
            if which is not None and not which[b]:
                continue
            gamma = rre_weights(self._gram[b, :m, :m])
            if gamma is None:
                continue
            lo, hi = self.cell_starts[b], self.cell_starts[b + 1]
            combined = np.zeros_like(out[:, lo:hi])
            for weight, state in zip(gamma, self.states[1:], strict=True):
                combined += weight * state[:, lo:hi]
            out[:, lo:hi] = combined
            done[b] = True
        return out, done
