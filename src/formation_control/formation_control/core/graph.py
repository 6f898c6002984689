"""Interaction graph and formation, eq. (5): ``z = (B ⊗ I₂)ᵀ r``.

The graph is given by its incidence matrix ``B ∈ {-1, 0, 1}^{N×M}``: column
``l`` has ``+1`` at the edge's positive end ``i`` and ``-1`` at its negative end
``j``, and edge ``l`` measures ``z_l = r_i - r_j``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["Graph", "GraphError"]


class GraphError(ValueError):
    """The incidence matrix or the desired formation is invalid."""


@dataclass(frozen=True)
class Graph:
    """A connected undirected graph with an orientation and a desired formation.

    Attributes
    ----------
    incidence : ``(N, M)`` array, the incidence matrix ``B``.
    z_star : ``(M, 2)`` array, desired relative positions ``z_l*``.
    positive, negative : ``(M,)`` int arrays, the two ends of each edge.
    """

    incidence: np.ndarray
    z_star: np.ndarray
    positive: np.ndarray = field(init=False)
    negative: np.ndarray = field(init=False)
    _incidence_op: object = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        B = np.asarray(self.incidence, dtype=float)
        z_star = np.asarray(self.z_star, dtype=float)
        if B.ndim != 2 or B.shape[0] < 2 or B.shape[1] < 1:
            raise GraphError(f"incidence must be an N×M matrix with N ≥ 2, M ≥ 1 (got {B.shape})")
        n_nodes, n_edges = B.shape
        if not np.all(np.isin(B, (-1.0, 0.0, 1.0))):
            raise GraphError("incidence entries must be -1, 0 or +1")
        for col in range(n_edges):
            column = B[:, col]
            if np.count_nonzero(column == 1) != 1 or np.count_nonzero(column == -1) != 1:
                raise GraphError(f"incidence column {col + 1} must have exactly one +1 and one -1")
            if np.count_nonzero(column) != 2:
                raise GraphError(f"incidence column {col + 1} must have exactly two non-zeros")
        if z_star.shape != (n_edges, 2):
            raise GraphError(f"z_star must have shape ({n_edges}, 2) (got {z_star.shape})")
        positive = np.argmax(B == 1, axis=0)
        negative = np.argmax(B == -1, axis=0)
        object.__setattr__(self, "incidence", B)
        object.__setattr__(self, "z_star", z_star)
        object.__setattr__(self, "positive", positive)
        object.__setattr__(self, "negative", negative)
        if n_nodes * n_edges <= 4096:
            op = B
        else:
            import scipy.sparse

            op = scipy.sparse.csr_matrix(B)
        object.__setattr__(self, "_incidence_op", op)
        if not self._connected():
            raise GraphError("the graph is not connected")
        residual = self.formation_residual()
        if residual > 1e-9 * max(1.0, float(np.abs(z_star).max())):
            raise GraphError(
                "z_star is not consistent with the graph: it is not in the range of "
                f"(B ⊗ I2)ᵀ (residual {residual:.3g}); the formation is unreachable"
            )

    @property
    def n_nodes(self) -> int:
        return int(self.incidence.shape[0])

    @property
    def n_edges(self) -> int:
        return int(self.incidence.shape[1])

    def _connected(self) -> bool:
        seen = {0}
        frontier = [0]
        while frontier:
            node = frontier.pop()
            for l in range(self.n_edges):
                a, b = int(self.positive[l]), int(self.negative[l])
                other = b if a == node else a if b == node else None
                if other is not None and other not in seen:
                    seen.add(other)
                    frontier.append(other)
        return len(seen) == self.n_nodes

    def formation_residual(self) -> float:
        """Distance of ``z*`` from the range of ``(B ⊗ I₂)ᵀ`` (0 when reachable)."""
        Bt = self.incidence.T
        r, *_ = np.linalg.lstsq(Bt, self.z_star, rcond=None)
        return float(np.linalg.norm(Bt @ r - self.z_star))

    def desired_positions(self) -> np.ndarray:
        """Front-point positions ``(N, 2)`` realizing ``z*``, centred at the origin."""
        r, *_ = np.linalg.lstsq(self.incidence.T, self.z_star, rcond=None)
        return r - r.mean(axis=0)

    def relative(self, r: np.ndarray) -> np.ndarray:
        """Edge vectors ``z_l = r_{+} - r_{-}`` ``(M, 2)`` from positions ``r (N, 2)``, eq. (5)."""
        return r[self.positive] - r[self.negative]

    def laplacian_op(self):
        """``L = B Bᵀ`` (dense when small, else sparse): ``L r = (B ⊗ I₂)(B ⊗ I₂)ᵀ r``."""
        B = self._incidence_op
        return B @ B.T

    def incident_edges(self, node: int) -> list[tuple[int, float]]:
        """``[(l, b_il)]`` for the edges incident to ``node`` (0-based)."""
        return [
            (l, float(self.incidence[node, l]))
            for l in range(self.n_edges)
            if self.incidence[node, l] != 0
        ]

    def incidence_sum(self, edge_values: np.ndarray) -> np.ndarray:
        """``(B ⊗ I₂) x`` for edge values ``x (M, 2)``: per node ``Σ_l b_il x_l`` ``(N, 2)``.

        Costs O(N + M): a sparse product (a dense one for small graphs, where
        it is faster).
        """
        return self._incidence_op @ edge_values
