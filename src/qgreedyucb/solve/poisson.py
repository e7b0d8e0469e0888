"""Sparse LUs of deterministic policies' Poisson matrices, built from the MDP's arrays.

The trade-off curve's solvers evaluate thousands of policies of one MDP. Each evaluation
factors the unichain Poisson matrix (:func:`.evaluate.poisson_matrix`: ``I - P`` with the
reference state's column replaced by the gain's column of ones). Built here straight from
the policy's successor arrays (every row has the same few entries), without a transition
matrix in between; and factored in one of two orderings, whichever gave the sparser factors
on the first policy:

- the states in index order with the reference last and the diagonal kept as pivot where
  it is not small: a queue's states in index order make a banded matrix, and the gain's
  dense column placed last fills nothing (at B = 10,000, C = 50: 52,000 nonzeros in the
  factors and 6.5 ms, against COLAMD's 84,000 and 21 ms);
- SuperLU's COLAMD with partial pivoting, SciPy's default, for systems whose index order
  is no good (any MDP the user labels freely).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from ..mdp import TabularMDP

SINGULAR = 1e-13  # a pivot this far below the largest: the matrix is singular
PIVOT = 0.01  # the index order's pivot threshold: the diagonal unless 100x below the column's


class Singular(Exception):
    """The policy's Poisson matrix is singular (several recurrent classes)."""


class PoissonFactors:
    """Factor the Poisson matrices of deterministic policies of ``mdp`` (reference state
    ``reference``); :meth:`factor` returns a :class:`Factor`."""

    def __init__(self, mdp: TabularMDP, reference: int) -> None:
        S = mdp.n_states
        self.mdp, self.ref = mdp, reference
        self.order = np.r_[np.delete(np.arange(S), reference), reference]
        self.pos = np.empty(S, dtype=np.int64)
        self.pos[self.order] = np.arange(S)
        self.banded: bool | None = None  # decided on the first policy

    def matrix(self, policy: np.ndarray) -> sp.csc_matrix:
        """The Poisson matrix of ``policy`` with the states relabelled (:attr:`order`: the
        reference last)."""
        mdp, pos, ref = self.mdp, self.pos, self.ref
        S, K = mdp.n_states, mdp.next_state.shape[2]
        rows = self.order  # row i of the relabelled matrix is state order[i]
        succ = mdp.next_state[rows, policy[rows]]
        prob = mdp.next_prob[rows, policy[rows]]
        cols = np.empty((S, K + 2), dtype=np.int64)
        vals = np.empty((S, K + 2))
        cols[:, 0] = np.arange(S)
        vals[:, 0] = 1.0
        vals[S - 1, 0] = 0.0  # the reference's own h is the gain's unknown
        cols[:, 1 : K + 1] = pos[succ]
        vals[:, 1 : K + 1] = np.where((succ == ref) | (prob <= 0), 0.0, -prob)
        cols[:, K + 1] = S - 1
        vals[:, K + 1] = 1.0
        A = sp.csr_matrix(
            (vals.ravel(), cols.ravel(), np.arange(0, S * (K + 2) + 1, K + 2)), shape=(S, S)
        )
        A.sum_duplicates()
        A.eliminate_zeros()
        return A.tocsc()

    def _lu(self, A: sp.csc_matrix, banded: bool) -> Any:
        try:
            if banded:
                lu = spla.splu(A, permc_spec="NATURAL", diag_pivot_thresh=PIVOT)
            else:
                lu = spla.splu(A)
        except RuntimeError as exc:  # exactly singular
            raise Singular(str(exc)) from None
        # singular but for rounding (several recurrent classes): a pivot at rounding's level
        pivots = np.abs(lu.U.diagonal())
        if not pivots.min() > SINGULAR * pivots.max():
            raise Singular(f"a pivot {pivots.min():.3g} against {pivots.max():.3g}")
        return lu

    def factor(self, policy: np.ndarray) -> Factor:
        """The LU of ``policy``'s Poisson matrix; :class:`Singular` when there is none."""
        A = self.matrix(np.asarray(policy, dtype=np.int64))
        if self.banded is None:
            lus = [self._lu(A, banded) for banded in (True, False)]
            sizes = [lu.L.nnz + lu.U.nnz for lu in lus]
            self.banded = sizes[0] <= sizes[1]
            return Factor(lus[0 if self.banded else 1], self.order)
        return Factor(self._lu(A, self.banded), self.order)


class Factor:
    """One policy's LU: the Poisson system's solution and the stationary law."""

    def __init__(self, lu: Any, order: np.ndarray) -> None:
        self.lu, self.order = lu, order

    def solve(self, costs: np.ndarray) -> np.ndarray:
        """(S, k) solutions of ``g + h = c + P h`` for (S, k) costs ``c``: ``h`` with the
        gain in the reference's row, in the states' own order."""
        x = np.empty_like(costs, dtype=np.float64)
        x[self.order] = self.lu.solve(np.ascontiguousarray(costs[self.order], dtype=np.float64))
        return x

    def solve_transposed(self, rhs: np.ndarray) -> np.ndarray:
        """(S, k) solutions of the transposed system for (S, k) right-hand sides, in the
        states' own order."""
        x = np.empty_like(rhs, dtype=np.float64)
        x[self.order] = self.lu.solve(
            np.ascontiguousarray(rhs[self.order], dtype=np.float64), trans="T"
        )
        return x

    def stationary(self) -> np.ndarray:
        """(S,) the stationary law: the transposed system's solution for the reference's
        unit vector (its column is the normalization)."""
        unit = np.zeros(len(self.order))
        unit[self.order[-1]] = 1.0  # the reference comes last in the factored order
        return self.solve_transposed(unit)
