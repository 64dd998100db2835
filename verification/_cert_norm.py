"""The weighted block norm |.|_W of the closed-loop certificate, and its rigorous bounds.

``|d|_W = max_B ||(W^-1 d)_B||_2`` where the blocks B (of size 1 or 2) are the
diagonal blocks of the real Schur form of the float Jacobian at the target,
each 2 x 2 block turned into a rotation-scaling block (whose 2-norm is |lambda|)
and the strictly upper part scaled down by a diagonal similarity. W is an exact
float matrix; every bound below is an arb upper bound (docs/certificate.md, section 3).
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from ._cert_arb import flint_module, norm2_up, sq_up

__all__ = ["BlockNorm", "make_block_norm"]


@dataclass(frozen=True)
class BlockNorm:
    """The norm |.|_W: W (exact floats), an enclosure of W^-1 and the blocks.

    Attributes
    ----------
    W : numpy.ndarray (d, d)
        Exact float matrix (columns: scaled real Schur/eigen basis).
    Winv : flint.arb_mat
        Rigorous enclosure of W^-1.
    blocks : tuple of tuple of int
        Index sets (size 1 or 2) of the blocks.
    q_float : float
        Float estimate of ||A||_W at the target (for choosing budgets).
    """

    W: np.ndarray
    Winv: object
    blocks: tuple[tuple[int, ...], ...]
    q_float: float

    def vec_norm(self, y: list) -> object:
        """Upper bound of max_B ||y_B||_2 for arb entries y (already in W coordinates)."""
        fl = flint_module()
        best = fl.arb(0)
        for b in self.blocks:
            best = best.max(norm2_up([y[j] for j in b]))
        return best.upper()

    def coords(self, d: list) -> list:
        """Enclosure of W^-1 d (d: list of arb)."""
        fl = flint_module()
        col = fl.arb_mat([[x] for x in d])
        y = self.Winv * col
        return [y[i, 0] for i in range(y.nrows())]

    def dist(self, d: list) -> object:
        """Upper bound of |d|_W."""
        return self.vec_norm(self.coords(d))

    def dual(self, a: list) -> object:
        """Upper bound of sup_{|d|_W <= 1} |a' d| = sum_B ||(a' W)_B||_2 (a: list of arb)."""
        fl = flint_module()
        d = len(a)
        aw = [sum((a[i] * fl.arb(float(self.W[i, j])) for i in range(d)), fl.arb(0))
              for j in range(d)]
        tot = fl.arb(0)
        for b in self.blocks:
            tot += norm2_up([aw[j] for j in b])
        return tot.upper()

    def mat_norm(self, M) -> object:
        """Upper bound of the induced norm of an interval matrix already in W coordinates."""
        fl = flint_module()
        best = fl.arb(0)
        for bi in self.blocks:
            row = fl.arb(0)
            for bj in self.blocks:
                row += _block_2norm([[M[i, j] for j in bj] for i in bi])
            best = best.max(row.upper())
        return best.upper()

    def box_radius(self, R) -> list:
        """Per-coordinate radius of the box hull of the W-ball of radius R."""
        fl = flint_module()
        d = self.W.shape[0]
        out = []
        for i in range(d):
            s = fl.arb(0)
            for b in self.blocks:
                s += norm2_up([fl.arb(float(self.W[i, j])) for j in b])
            out.append((s.upper() * R).upper())
        return out


def _block_2norm(B: list[list]) -> object:
    """Upper bound of the spectral norm of a 1x1, 1x2, 2x1 or 2x2 interval block."""
    fl = flint_module()
    rows, cols = len(B), len(B[0])
    F = sum((sq_up(B[i][j]) for i in range(rows) for j in range(cols)), fl.arb(0)).upper()
    if rows == 1 or cols == 1:
        return F.sqrt().upper()
    det = B[0][0] * B[1][1] - B[0][1] * B[1][0]
    dlo = abs(det).lower()
    d2 = fl.arb(0) if dlo <= 0 else (dlo * dlo).lower()
    disc = (F * F - 4 * d2)
    disc = disc.upper() if disc.upper() > 0 else fl.arb(0)
    return ((F + disc.sqrt()) / 2).upper().sqrt().upper()


def _float_block_norm(T: np.ndarray, blocks) -> float:
    best = 0.0
    for bi in blocks:
        row = 0.0
        for bj in blocks:
            row += np.linalg.norm(T[np.ix_(bi, bj)], 2)
        best = max(best, row)
    return best


def _eigen_basis(A: np.ndarray):
    """(q, cond, W, blocks) from the real eigenvector basis (None if defective or complex
    eigenvalues cannot be paired)."""
    lam, V = np.linalg.eig(A)
    d = A.shape[0]
    tol = 1e-10 * max(1.0, float(np.abs(lam).max()))
    cols, blocks, used = [], [], set()
    for i in range(d):
        if i in used:
            continue
        used.add(i)
        if abs(lam[i].imag) <= tol:
            group = [j for j in range(d) if j not in used and abs(lam[j].imag) <= tol
                     and abs(lam[j] - lam[i]) <= 1e-7 * max(1.0, abs(lam[i]))]
            used.update(group)
            if group:   # a repeated real eigenvalue: an orthonormal basis of its eigenspace
                # imported here: a verification that needs no norm need not import scipy
                import scipy.linalg

                ns = scipy.linalg.null_space(A - lam[i].real * np.eye(d), rcond=1e-7)
                if ns.shape[1] != len(group) + 1:
                    return None
                vs = list(ns.T)
            else:
                v = V[:, i].real if np.linalg.norm(V[:, i].real) > 1e-8 else V[:, i].imag
                vs = [v / np.linalg.norm(v)]
            for v in vs:
                blocks.append((len(cols),))
                cols.append(v)
            continue
        j = next((j for j in range(d) if j not in used and abs(lam[j] - lam[i].conj()) <= tol),
                 None)
        if j is None:
            return None
        used.add(j)
        v = V[:, i]
        blocks.append((len(cols), len(cols) + 1))
        sc = np.linalg.norm(v.real) or 1.0
        cols += [v.real / sc, v.imag / sc]
    W = np.column_stack(cols)
    cond = float(np.linalg.cond(W))
    if not np.isfinite(cond) or cond > 1e8:
        return None
    blocks = tuple(blocks)
    return (_float_block_norm(np.linalg.solve(W, A @ W), blocks), cond, W, blocks)


def make_block_norm(A: np.ndarray) -> BlockNorm:
    """Build |.|_W from the float Jacobian A at the target.

    Real Schur form A = Q T Q', each 2x2 diagonal block brought to
    rotation-scaling form by its eigenvector basis, then the diagonal scaling
    delta^j (delta chosen among a few values to minimize the float norm).
    """
    # imported here: a verification that needs no norm need not import scipy
    import scipy.linalg

    fl = flint_module()
    T, Q = scipy.linalg.schur(A, output="real")
    d = A.shape[0]
    blocks, i = [], 0
    while i < d:
        if i + 1 < d and abs(T[i + 1, i]) > 1e-12 * max(1.0, np.abs(T).max()):
            blocks.append((i, i + 1))
            i += 2
        else:
            blocks.append((i,))
            i += 1
    S = np.eye(d)
    for b in blocks:
        if len(b) == 2:
            _, V = np.linalg.eig(T[np.ix_(b, b)])
            v = V[:, 0]
            Sb = np.column_stack([v.real, v.imag])
            Sb /= np.linalg.norm(Sb[:, 0])
            # a nearly defective pair: keep the Schur block (its norm may exceed |lambda|)
            S[np.ix_(b, b)] = Sb if np.linalg.cond(Sb) < 1e3 else np.eye(2)
    cands = []
    for delta in (1.0, 0.5, 0.3, 0.2, 0.1, 0.05, 0.03, 0.01):
        scale = np.ones(d)
        for bi, b in enumerate(blocks):
            scale[list(b)] = delta ** bi
        Wc = (Q @ S) * scale[None, :]
        qf = _float_block_norm(np.linalg.solve(Wc, A @ Wc), blocks)
        cands.append((qf, float(np.linalg.cond(Wc)), Wc))
    eig = _eigen_basis(A)
    if eig is not None:
        cands.append(eig)
    # the best contraction within a quarter of its gap to 1, then the best conditioned W
    qbest = min(c[0] for c in cands)
    ok = [c for c in cands if c[0] <= qbest + 0.25 * max(0.0, 1.0 - qbest)]
    qf, _, W, *rest = min(ok, key=lambda c: c[1])
    if rest:
        blocks = rest[0]
    if os.environ.get("FSMC_CERT_DEBUG"):
        print("norm candidates (q, cond):", [(round(c[0], 4), f"{c[1]:.2g}") for c in cands])
    Winv = fl.arb_mat([[float(x) for x in row] for row in W]).inv()
    return BlockNorm(W=W, Winv=Winv, blocks=tuple(blocks), q_float=float(qf))
