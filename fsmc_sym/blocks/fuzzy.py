"""Dynamic fuzzy logic system (DFLS): memberships, basis (10), lag (9), adaptation (17).

Implements, in CasADi expressions that work for both ``SX`` and ``MX``:

* the Gaussian and triangular memberships of the three sets N, Z, P of each
  input (equations.md section 4, the paper's Fig. 1);
* the fuzzy basis (10) over the full 3^n rule grid, rule order
  ``itertools.product(range(3), repeat=n)`` (input 1 varies slowest), computed
  in factorized form ``p = kron_j(mu_j / sum(mu_j))`` -- O(3^n) work;
* the adaptive law (17) with ``dfls_substeps`` repetitions per plant step
  (equations.md section 7).

For ``MX`` graphs (the large rule bases, more than 81 rules per subsystem) the basis
is never formed: :func:`fuzzy_basis_blocked` gives the two Kronecker factors
``p = kron(prefix, inner)`` (``inner`` the 27 products of the last three inputs) and
:func:`dfls_update_blocked` evaluates ``Theta' p`` and the update (17) from them,
with ``Theta`` read as a 27 x 3^(n-3) matrix (the formulation of the hand-written C
of ``bench/handwritten/chain_controller.c``). The results equal those of
:func:`fuzzy_basis` / :func:`dfls_update` up to rounding (another order of the
same products and sums), not bit for bit; ``SX`` graphs use the latter unchanged.
"""

from __future__ import annotations

from collections.abc import Sequence

import casadi as ca
import numpy as np

__all__ = [
    "MEMBERSHIPS",
    "memberships",
    "normalized_memberships",
    "fuzzy_basis",
    "fuzzy_basis_with_sqnorm",
    "fuzzy_basis_blocked",
    "dfls_update",
    "dfls_update_blocked",
    "is_scalar_ginv",
    "BLOCK_INPUTS",
]

#: Inputs whose 3^3 = 27 basis products form one block (the inner factor) of the MX
#: formulation: the last three.
BLOCK_INPUTS = 3

#: Names of the supported membership function families.
MEMBERSHIPS = ("gaussian", "triangular")


def memberships(xj, phi: float, sigma: float, kind: str = "gaussian"):
    """Membership grades of input ``xj`` in the sets (N, Z, P).

    Parameters
    ----------
    xj : casadi.SX or casadi.MX (scalar)
        The input value.
    phi : float
        Partition parameter: the set centers are ``-phi, 0, +phi``.
    sigma : float
        Width of the Gaussian sets (ignored for triangular sets).
    kind : {"gaussian", "triangular"}
        Membership family.

    Returns
    -------
    casadi.SX or casadi.MX
        A 3x1 column ``[mu_N, mu_Z, mu_P]``.
    """
    if kind == "gaussian":
        inv = 1.0 / sigma
        grades = [ca.exp(-0.5 * ((xj - c) * inv) ** 2) for c in (-phi, 0.0, phi)]
    elif kind == "triangular":
        inv = 1.0 / phi
        grades = [_clip01(-xj * inv), 1.0 - _clip01(ca.fabs(xj) * inv), _clip01(xj * inv)]
    else:  # validated upstream; keep a clear message for direct callers
        raise ValueError(f"membership kind must be one of {MEMBERSHIPS}, got {kind!r}")
    return ca.vertcat(*grades)


def normalized_memberships(xj, phi: float, sigma: float, kind: str = "gaussian"):
    """Memberships of one input divided by their sum (one Kronecker factor).

    For Gaussian sets the exponents are shifted by their maximum before
    ``exp`` (``mu_c / sum mu = exp(a_c - max a) / sum exp(a - max a)``): the
    same quotient, but it cannot underflow to 0/0 far from every center
    (|x - c| > ~38 sigma). A NaN input still gives NaN.
    """
    if kind == "triangular":
        return memberships(xj, phi, sigma, kind)  # a partition of unity: the sum is 1
    inv = 1.0 / sigma
    a = [-0.5 * ((xj - c) * inv) ** 2 for c in (-phi, 0.0, phi)]
    amax = ca.fmax(a[0], ca.fmax(a[1], a[2]))
    ex = [ca.exp(v - amax) for v in a]
    return ca.vertcat(*ex) / (ex[0] + ex[1] + ex[2])


def fuzzy_basis(x, phi: Sequence[float], sigma: Sequence[float], kind: str = "gaussian"):
    """Fuzzy basis vector p(x) of (10) over the full 3^n grid.

    Uses the factorization of the full-grid denominator::

        p(x) = kron(q_1(x_1), kron(q_2(x_2), ...)),  q_j = mu_j / sum(mu_j)

    so that rule ``l`` with set indices ``(s_1, ..., s_n)`` (``itertools.product``
    order, input 1 slowest) has ``p_l = prod_j q_j[s_j]``.

    Parameters
    ----------
    x : casadi.SX or casadi.MX
        The n inputs (the plant state in equations.md layout).
    phi, sigma : sequence of float
        Per-input partition parameter and Gaussian width.
    kind : {"gaussian", "triangular"}
        Membership family.

    Returns
    -------
    casadi.SX or casadi.MX
        Column of length 3^n.
    """
    return _kron_basis(x, phi, sigma, kind)[0]


def fuzzy_basis_with_sqnorm(x, phi: Sequence[float], sigma: Sequence[float],
                            kind: str = "gaussian"):
    """The basis p(x) of (10) and its squared norm ``p'p``.

    ``p'p`` is computed from the factors, ``prod_j q_j'q_j`` (the squared norm
    of a Kronecker product is the product of the squared norms): O(3 n)
    operations instead of a 3^n-long dot product.
    """
    p, factors = _kron_basis(x, phi, sigma, kind)
    return p, _sqnorm(factors)


def _sqnorm(factors):
    """``p'p = prod_j q_j'q_j`` of ``p = kron(q_1, ..., q_n)``."""
    sq = ca.dot(factors[0], factors[0])
    for q in factors[1:]:
        sq = sq * ca.dot(q, q)
    return sq


def _kron_basis(x, phi, sigma, kind):
    """p = kron(q_1, ..., q_n) and the factors [q_1, ..., q_n]."""
    n = x.shape[0]
    factors = [normalized_memberships(x[j], phi[j], sigma[j], kind) for j in range(n)]
    p = factors[n - 1]
    for j in range(n - 2, -1, -1):
        # vec(p q') = kron(q, p): q varies slowest, as input j must.
        p = ca.reshape(ca.mtimes(p, factors[j].T), -1, 1)
    return p, factors


def _kron_left(factors):
    """kron(f_1, ..., f_k) built left to right, as the hand-written C does.

    Entry ``3 o + s`` of each partial product is ``prev[o] * f_j[s]`` (the first
    factor varies slowest, :func:`fuzzy_basis`'s rule order).
    """
    v = factors[0]
    for q in factors[1:]:
        v = ca.reshape(ca.mtimes(q, v.T), -1, 1)      # column o of q v' is prev[o] q
    return v


def fuzzy_basis_blocked(x, phi: Sequence[float], sigma: Sequence[float],
                        kind: str = "gaussian"):
    """The basis p(x) of (10) as two Kronecker factors, and ``p'p``.

    ``p = kron(prefix, inner)``: ``prefix`` (length 3^(n-3)) is the Kronecker
    product of the normalized memberships of inputs 1..n-3, ``inner`` (length 27)
    that of the last :data:`BLOCK_INPUTS` inputs, both built left to right, so
    that rule ``l = 27 o + t`` has ``p_l = prefix[o] inner[t]`` (the rule order of
    :func:`fuzzy_basis`). The products ``prefix[o] inner[t]`` are never formed as a
    vector: :func:`dfls_update_blocked` uses the factors. Needs n >= 4.

    Returns
    -------
    (prefix, inner, pp)
        Columns of length 3^(n-3) and 27, and ``p'p = prod_j q_j'q_j``.
    """
    n = x.shape[0]
    if n <= BLOCK_INPUTS:
        raise ValueError(f"the blocked basis needs n > {BLOCK_INPUTS} inputs, got {n}")
    factors = [normalized_memberships(x[j], phi[j], sigma[j], kind) for j in range(n)]
    return (_kron_left(factors[:n - BLOCK_INPUTS]), _kron_left(factors[n - BLOCK_INPUTS:]),
            _sqnorm(factors))


def is_scalar_ginv(ginv) -> bool:
    """Whether G^-1 is a scalar (a number or a 1 x 1 CasADi expression)."""
    if isinstance(ginv, (ca.SX, ca.MX)):
        return ginv.is_scalar()
    return bool(np.isscalar(ginv) or np.ndim(ginv) == 0)


def dfls_update_blocked(theta, ghat, prefix, inner, S, *, alpha: float, beta: float,
                        bbar: float, ginv, pp, substeps: int = 1, leakage: float = 0.0):
    """Adaptive law (17) as :func:`dfls_update`, from the factors of p (MX graphs).

    ``Theta`` (length M = 27 K) is read as the 27 x K matrix ``A`` (column o is
    ``Theta[27 o : 27 o + 27]``), so that with ``p = kron(prefix, inner)``::

        Theta' p       = inner' (A prefix)         (27 partial sums over K columns, then 27 terms)
        Theta + c p    = A + (c inner) prefix'     (a rank-1 update, one pass over Theta)

    with ``c = substeps beta S bbar g^-1`` (the closed-form substeps of
    :func:`dfls_update`; the sigma-modification scales A first). No vector of
    length M but Theta's own copy is formed. The numbers equal those of
    :func:`dfls_update` with ``p = kron(prefix, inner)`` up to rounding.

    Parameters
    ----------
    theta, ghat, S, alpha, beta, bbar, substeps, leakage
        As in :func:`dfls_update`.
    prefix, inner : casadi column
        The factors of :func:`fuzzy_basis_blocked`.
    ginv : float or casadi scalar
        A scalar G^-1 (G = g I); other G use :func:`dfls_update`.
    pp : casadi scalar
        ``p'p`` (required: p itself is never formed).

    Returns
    -------
    (theta_next, ghat_next)
    """
    if not is_scalar_ginv(ginv):
        raise ValueError("dfls_update_blocked needs a scalar G^-1")
    nb, K = inner.shape[0], prefix.shape[0]
    A = ca.reshape(theta, nb, K)
    q = ca.dot(inner, ca.mtimes(A, prefix))                         # Theta' p
    g = ginv if isinstance(ginv, (ca.SX, ca.MX)) else float(ginv)
    unit = not isinstance(g, (ca.SX, ca.MX)) and g == 1.0
    w = pp if unit else g * pp                                        # p' G^-1 p
    sb = S * bbar
    lam = 1.0 - leakage
    steps = substeps if leakage == 0.0 else sum(lam ** i for i in range(substeps))
    coef = beta * sb if unit else (beta * sb) * g
    if steps != 1:
        coef = steps * coef
    base = A if leakage == 0.0 else (lam ** substeps) * A
    theta_next = ca.reshape(ca.mac(coef * inner, prefix.T, base), -1, 1)
    dq = beta * sb * w
    drive = (alpha + beta * w) * sb
    return theta_next, _lag_substeps(ghat, q, dq, drive, beta, substeps, leakage)


def dfls_update(theta, ghat, p, S, *, alpha: float, beta: float, bbar: float,
                ginv, substeps: int = 1, pp=None, leakage: float = 0.0):
    """Adaptive law (17), repeated ``substeps`` times with p and S held.

    One repetition is::

        Theta <- Theta + beta G^-1 p S bbar
        ghat  <- ghat - (1 - beta)(ghat - Theta' p) + (alpha + beta p' G^-1 p) S bbar

    where the ghat line uses the Theta of before the repetition. Because p and
    S are held, ``Theta' p`` grows by the same ``beta p'G^-1p S bbar`` each
    repetition, so the repetitions are evaluated in closed form for Theta
    (one vector update of ``substeps`` increments) and as a scalar recursion
    for ghat -- the same numbers up to rounding, at O(3^n) cost instead of
    O(substeps 3^n).

    Parameters
    ----------
    theta : casadi column (M)
        Consequents Theta_i(k).
    ghat : casadi scalar
        Lagged output ghat_i(k).
    p : casadi column (M)
        Fuzzy basis at x_k.
    S : casadi scalar
        Sliding variable S_i(k).
    alpha, beta, bbar : float
        Design constants of subsystem i.
    ginv : float, numpy.ndarray (M,) or numpy.ndarray (M, M)
        G_i^{-1}: a scalar (G = g I), its diagonal, or the full matrix.
    substeps : int
        Number of DFLS repetitions per plant step (``round(Ts / tau)``).
    pp : casadi scalar, optional
        ``p'p`` if already known (see :func:`fuzzy_basis_with_sqnorm`); used
        for a scalar G^-1, where ``p'G^-1p = g^-1 p'p``.
    leakage : float
        sigma in [0, 1) of the sigma-modification (L4) of docs/law_variants.md:
        ``Theta <- (1 - sigma) Theta + beta G^-1 p S bbar``. 0 (default) is the
        paper's (17), and then no leakage operation enters the graph.

    Returns
    -------
    (theta_next, ghat_next)
    """
    if leakage != 0.0:
        return _leaky_update(theta, ghat, p, S, alpha=alpha, beta=beta, bbar=bbar,
                             ginv=ginv, substeps=substeps, pp=pp, leakage=leakage)
    gp = _ginv_times(ginv, p)
    w = _p_ginv_p(ginv, p, gp, pp)         # p' G^-1 p
    sb = S * bbar
    dtheta = (beta * sb) * gp              # beta G^-1 p S bbar
    q = ca.dot(theta, p)                   # Theta' p
    dq = beta * sb * w                     # growth of Theta'p per repetition
    drive = (alpha + beta * w) * sb
    theta_next = theta + dtheta if substeps == 1 else theta + substeps * dtheta
    return theta_next, _lag_substeps(ghat, q, dq, drive, beta, substeps)


def _p_ginv_p(ginv, p, gp, pp):
    """p' G^-1 p, from ``pp = p'p`` when G^-1 is a scalar (``g^-1 p'p``; a symbolic g^-1
    in campaign builds)."""
    if pp is not None and is_scalar_ginv(ginv):
        return ginv * pp if isinstance(ginv, (ca.SX, ca.MX)) else float(ginv) * pp
    return ca.dot(p, gp)


def _lag_substeps(ghat, q0, dq, drive, beta, substeps, leakage=0.0):
    """ghat after ``substeps`` repetitions of the lag of (17) with p and S held:
    ``g <- g - (1 - beta)(g - q_j) + drive``, where ``q_j = Theta_j' p`` is ``q0 + j dq``
    (paper's law) or ``l^j q0 + (1 + l + ... + l^(j-1)) dq`` with ``l = 1 - leakage``
    (the sigma-modification (L4))."""
    lam = 1.0 - leakage
    g = ghat
    for j in range(substeps):
        if leakage == 0.0:
            qj = q0 if j == 0 else q0 + j * dq
        else:
            lj, cj = lam ** j, sum(lam ** i for i in range(j))
            qj = q0 if j == 0 else lj * q0 + cj * dq
        g = g - (1.0 - beta) * (g - qj) + drive
    return g


def _leaky_update(theta, ghat, p, S, *, alpha, beta, bbar, ginv, substeps, pp, leakage):
    """Adaptive law (17) with the sigma-modification (L4), ``substeps`` repetitions.

    One repetition (ghat uses the Theta of before it)::

        Theta <- (1 - sigma) Theta + beta G^-1 p S bbar
        ghat  <- ghat - (1 - beta)(ghat - Theta' p) + (alpha + beta p' G^-1 p) S bbar

    With p and S held, after j repetitions ``Theta_j = l^j Theta_0 + c_j dTheta`` with
    ``l = 1 - sigma`` and ``c_j = 1 + l + ... + l^(j-1)``; Theta is formed once from
    ``l^s`` and ``c_s``, ghat as a scalar recursion on ``Theta_j' p``.
    """
    gp = _ginv_times(ginv, p)
    w = _p_ginv_p(ginv, p, gp, pp)
    sb = S * bbar
    dtheta = (beta * sb) * gp
    q0 = ca.dot(theta, p)
    dq = beta * sb * w
    drive = (alpha + beta * w) * sb
    lam = 1.0 - leakage
    ls, cs = lam ** substeps, sum(lam ** i for i in range(substeps))
    return ls * theta + cs * dtheta, _lag_substeps(ghat, q0, dq, drive, beta, substeps,
                                                   leakage)


def _clip01(v):
    """Clip to [0, 1], propagating NaN (unlike fmin/fmax)."""
    return ca.if_else(v > 1, 1, ca.if_else(v < 0, 0, v))


def _ginv_times(ginv, p):
    """G^-1 p for a scalar, diagonal (1-D) or full (2-D) G^-1.

    A CasADi G^-1 (campaign builds with a symbolic G scale) is 1 x 1 or M x 1
    (multiplied entrywise) or M x M (matrix product).
    """
    if isinstance(ginv, (ca.SX, ca.MX)):
        return ginv * p if ginv.size2() == 1 else ca.mtimes(ginv, p)
    if is_scalar_ginv(ginv):
        g = float(ginv)
        return p if g == 1.0 else g * p  # 1.0 * p == p exactly: skip a 3^n pass
    arr = np.asarray(ginv, dtype=float)
    if arr.ndim == 1:
        return ca.DM(arr) * p
    return ca.mtimes(ca.DM(arr), p)
