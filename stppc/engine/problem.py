"""The kernel arrays of a batch of runs (:class:`Problem`), as the problem builder
(:func:`stppc.config.scenario.build_problem`) fills them and the integrators read them."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Problem"]


@dataclass
class Problem:
    """Kernel arrays for a batch of B parameter sets with N agents of order n."""

    gains: np.ndarray  # (B, N, n, NG)
    agent: np.ndarray  # (B, N, NA)
    scen: np.ndarray  # (B, NS)
    flags: np.ndarray  # (B, NF) int64
    dist: np.ndarray  # (B, N, n, M, 6)
    indptr: np.ndarray  # (B, N+1)
    indices: np.ndarray  # (B, nnz)
    weights: np.ndarray  # (B, nnz)
    pins: np.ndarray  # (B, N)
    t_end: float
    dt: float
    sample_dt: float

    @property
    def batch(self) -> int:
        return self.gains.shape[0]

    @property
    def n_agents(self) -> int:
        return self.gains.shape[1]

    @property
    def order(self) -> int:
        return self.gains.shape[2]

    def member(self, b: int) -> Problem:
        """The single-run problem of batch member b."""
        sl = slice(b, b + 1)
        return Problem(self.gains[sl], self.agent[sl], self.scen[sl], self.flags[sl],
                       self.dist[sl], self.indptr[sl], self.indices[sl], self.weights[sl],
                       self.pins[sl], self.t_end, self.dt, self.sample_dt)

    def args(self, b: int):
        return (self.gains[b], self.agent[b], self.scen[b], self.flags[b], self.dist[b],
                self.indptr[b], self.indices[b], self.weights[b], self.pins[b])
