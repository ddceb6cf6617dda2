"""Compiled element loops of the director beam (paper eqs. (2)-(4)), on flat arrays.

Layout: control point a owns 12 consecutive coordinates ``[r, d1, d2, d3]``; ``eldof[e]`` lists
the 12(p+1) coordinates of element e. ``N``, ``dN`` are (elements, gauss, p+1) tables, ``w`` the
xi-weights, ``J`` = |r0'| at the Gauss points; ``kG[e, g]``, ``kK[e, g]`` the stiffnesses at each point
(zero where a point of a combined rule serves only the other strains). Strains (paper, after eq. (2)):
``Gamma_i = r'.d_i / J`` and ``K_i = 1/2 eps_ijk d_k.d_j' / J = (d_k.d_j' - d_j.d_k') / (2 J)``
for cyclic (i, j, k). The material law is quadratic (docs/model.md#material-law) with stiffnesses
``(EA, GA, GA)`` for Gamma and ``(G I_p, E I_2, E I_3)`` for K.
"""

from __future__ import annotations

import numba as nb
import numpy as np

# cyclic (i, j, k) for K_i = (d_k . d_j' - d_j . d_k') / (2 J)
_CYC = np.array([[0, 1, 2], [1, 2, 0], [2, 0, 1]], dtype=np.int64)
# the six orthonormality pairs g_ij = d_i . d_j - delta_ij, i <= j (paper, before eq. (4))
PAIRS = np.array([[0, 0], [1, 1], [2, 2], [0, 1], [0, 2], [1, 2]], dtype=np.int64)


@nb.njit(cache=True, inline="always")
def _fill_point_fields(q, dofs, Ng, dNg, nn, rp, d, dp):
    """r', d_i, d_i' at one Gauss point into rp, d, dp, from the coordinates q[dofs] of an element."""
    rp[:] = 0.0
    d[:, :] = 0.0
    dp[:, :] = 0.0
    for a in range(nn):
        o = dofs[12 * a]
        for x in range(3):
            rp[x] += dNg[a] * q[o + x]
            for i in range(3):
                v = q[o + 3 + 3 * i + x]
                d[i, x] += Ng[a] * v
                dp[i, x] += dNg[a] * v


@nb.njit(cache=True, inline="always")
def _point_fields(qe, Ng, dNg, nn):
    """r', d_i, d_i' at one Gauss point from the element's control points qe (contiguous)."""
    rp = np.zeros(3)
    d = np.zeros((3, 3))
    dp = np.zeros((3, 3))
    _fill_point_fields(qe, np.arange(0, 12 * nn, 1), Ng, dNg, nn, rp, d, dp)
    return rp, d, dp


@nb.njit(cache=True, inline="always")
def _strains(rp, d, dp, J, cyc):
    G = np.zeros(3)
    K = np.zeros(3)
    for i in range(3):
        G[i] = (rp[0] * d[i, 0] + rp[1] * d[i, 1] + rp[2] * d[i, 2]) / J
        j, k = cyc[i, 1], cyc[i, 2]
        s = 0.0
        for x in range(3):
            s += d[k, x] * dp[j, x] - d[j, x] * dp[k, x]
        K[i] = 0.5 * s / J
    return G, K


@nb.njit(cache=True, nogil=True)
def strains(q, eldof, N, dN, J):
    """Gamma[e, g, i] and K[e, g, i] at every Gauss point."""
    ne, ng, nn = N.shape
    Gam = np.zeros((ne, ng, 3))
    Kap = np.zeros((ne, ng, 3))
    for e in range(ne):
        qe = q[eldof[e]]
        for g in range(ng):
            rp, d, dp = _point_fields(qe, N[e, g], dN[e, g], nn)
            G, K = _strains(rp, d, dp, J[e, g], _CYC)
            Gam[e, g] = G
            Kap[e, g] = K
    return Gam, Kap


@nb.njit(cache=True, inline="always")
def _strain_gradients(rp, d, dp, J, cyc):
    """dS[s, v, x]: derivative of strain s (Gamma_0..2, K_0..2) by point variable v, component x.

    Point variables v: 0 = r', 1..3 = d_1..d_3, 4..6 = d_1'..d_3'.
    """
    dS = np.zeros((6, 7, 3))
    for i in range(3):
        for x in range(3):
            dS[i, 0, x] = d[i, x] / J
            dS[i, 1 + i, x] = rp[x] / J
        j, k = cyc[i, 1], cyc[i, 2]
        for x in range(3):
            dS[3 + i, 1 + k, x] += 0.5 * dp[j, x] / J
            dS[3 + i, 4 + j, x] += 0.5 * d[k, x] / J
            dS[3 + i, 1 + j, x] -= 0.5 * dp[k, x] / J
            dS[3 + i, 4 + k, x] -= 0.5 * d[j, x] / J
    return dS


@nb.njit(cache=True, inline="always")
def _elastic_point(rp, d, dp, kG, kK, Gam0, Kap0, Jg, wg, pg):
    """At one Gauss point: pg[v, x] = d(W J)/d(point variable v) (v = 0: r', 1..3: d_i, 4..6: d_i',
    eq. (2)) with n_i = kG_i (Gamma_i - Gamma0_i), m_i = kK_i (K_i - K0_i); returns wg J W."""
    pg[:, :] = 0.0
    E = 0.0
    for i in range(3):
        if kG[i] != 0.0:
            Gi = (rp[0] * d[i, 0] + rp[1] * d[i, 1] + rp[2] * d[i, 2]) / Jg - Gam0[i]
            n = kG[i] * Gi
            E += 0.5 * wg * Jg * n * Gi
            for x in range(3):
                pg[0, x] += n * d[i, x]
                pg[1 + i, x] += n * rp[x]
        if kK[i] != 0.0:
            j, kk = _CYC[i, 1], _CYC[i, 2]
            s = 0.0
            for x in range(3):
                s += d[kk, x] * dp[j, x] - d[j, x] * dp[kk, x]
            Ki = 0.5 * s / Jg - Kap0[i]
            m = kK[i] * Ki
            E += 0.5 * wg * Jg * m * Ki
            hm = 0.5 * m
            for x in range(3):
                pg[1 + kk, x] += hm * dp[j, x]
                pg[4 + j, x] += hm * d[kk, x]
                pg[1 + j, x] -= hm * dp[kk, x]
                pg[4 + kk, x] -= hm * d[j, x]
    return E


@nb.njit(cache=True, inline="always")
def _scatter_point(fe, pg, Ng, dNg, wg, nn):
    """fe -= wg (dN_a pg[r'] ; N_a pg[d_i] + dN_a pg[d_i']) for the element's control points a."""
    for a in range(nn):
        o = 12 * a
        for x in range(3):
            fe[o + x] -= wg * dNg[a] * pg[0, x]
            for i in range(3):
                fe[o + 3 + 3 * i + x] -= wg * (Ng[a] * pg[1 + i, x] + dNg[a] * pg[4 + i, x])


@nb.njit(cache=True, nogil=True)
def internal_forces(q, eldof, N, dN, w, J, Gam0, Kap0, kG, kK, nq):
    """f_int = -dE/dq with E = int W J dxi (paper eq. (2)), and the strain energy E: the elastic part
    of :func:`residual_forces` (no constraint terms).

    With n_i = kG_i (Gamma_i - Gamma0_i) and m_i = kK_i (K_i - K0_i), the point gradient of J W is
    d/dr' = n_i d_i, d/dd_i = n_i r' + 1/2 m_l (...), d/dd_i' = 1/2 m_l (...) as in eq. (2).
    """
    f, _, E = residual_forces(q, np.zeros(0), eldof, N, dN, w, J, Gam0, Kap0, kG, kK, 0, nq, 0)
    return f, E


@nb.njit(cache=True, nogil=True)
def stiffness(q, eldof, N, dN, w, J, Gam0, Kap0, kG, kK):
    """Element blocks Ke[e] of K = d^2 E / dq^2 (the internal-force Jacobian is -K)."""
    ne, ng, nn = N.shape
    nd = 12 * nn
    Ke = np.zeros((ne, nd, nd))
    Gs = np.zeros((6, nd))
    for e in range(ne):
        qe = q[eldof[e]]
        for g in range(ng):
            wg = w[e, g]
            if wg == 0.0:
                continue
            Ng, dNg = N[e, g], dN[e, g]
            Jg = J[e, g]
            rp, d, dp = _point_fields(qe, Ng, dNg, nn)
            G, K = _strains(rp, d, dp, Jg, _CYC)
            dS = _strain_gradients(rp, d, dp, Jg, _CYC)
            Gs[:, :] = 0.0
            for s in range(6):
                for a in range(nn):
                    o = 12 * a
                    for x in range(3):
                        Gs[s, o + x] = dNg[a] * dS[s, 0, x]
                        for i in range(3):
                            Gs[s, o + 3 + 3 * i + x] = Ng[a] * dS[s, 1 + i, x] + dNg[a] * dS[s, 4 + i, x]
            # first-order part: sum_s C_s J G_s G_s^T
            for s in range(6):
                cs = wg * Jg * (kG[e, g, s] if s < 3 else kK[e, g, s - 3])
                for m in range(nd):
                    gm = cs * Gs[s, m]
                    if gm != 0.0:
                        for n in range(nd):
                            Ke[e, m, n] += gm * Gs[s, n]
            # second-order part: C_s (s - s0) J d^2 s
            for i in range(3):
                cg = wg * kG[e, g, i] * (G[i] - Gam0[e, g, i])            # J * (1/J)
                ck = 0.5 * wg * kK[e, g, i] * (K[i] - Kap0[e, g, i])      # J * (1/(2J))
                j, k = _CYC[i, 1], _CYC[i, 2]
                for a in range(nn):
                    for b in range(nn):
                        vg = cg * dNg[a] * Ng[b]
                        vk = ck * Ng[a] * dNg[b]
                        for x in range(3):
                            # Gamma_i: (r', d_i)
                            m, n = 12 * a + x, 12 * b + 3 + 3 * i + x
                            Ke[e, m, n] += vg
                            Ke[e, n, m] += vg
                            # K_i: +(d_k, d_j') and -(d_j, d_k')
                            m, n = 12 * a + 3 + 3 * k + x, 12 * b + 3 + 3 * j + x
                            Ke[e, m, n] += vk
                            Ke[e, n, m] += vk
                            m, n = 12 * a + 3 + 3 * j + x, 12 * b + 3 + 3 * k + x
                            Ke[e, m, n] -= vk
                            Ke[e, n, m] -= vk
    return Ke


@nb.njit(cache=True, nogil=True)
def ortho_constraints(q, eldof, N, w, nla):
    """g[6A + p] = int N_A (d_i . d_j - delta_ij) dxi for the pairs p = (i, j) (paper eq. (4))."""
    ne, ng, nn = N.shape
    g = np.zeros(nla)
    d = np.zeros((3, 3))
    for e in range(ne):
        for gp in range(ng):
            Ng = N[e, gp]
            _directors_at(q, eldof, e, Ng, nn, d)
            _add_constraint_point(g, e, Ng, nn, w[e, gp], d)
    return g


@nb.njit(cache=True, inline="always")
def _directors_at(q, eldof, e, Ng, nn, d):
    """d[i] = d_i at a Gauss point of element e with basis values Ng (d is overwritten)."""
    d[:, :] = 0.0
    for a in range(nn):
        o = eldof[e, 12 * a]
        for i in range(3):
            for x in range(3):
                d[i, x] += Ng[a] * q[o + 3 + 3 * i + x]


@nb.njit(cache=True, inline="always")
def _add_constraint_point(g, e, Ng, nn, wg, d):
    """A Gauss point's share of eq. (4): g[6A + p] += wg N_A (d_i . d_j - delta_ij), A = e + a."""
    for p in range(6):
        i, j = PAIRS[p, 0], PAIRS[p, 1]
        v = d[i, 0] * d[j, 0] + d[i, 1] * d[j, 1] + d[i, 2] * d[j, 2] - (1.0 if i == j else 0.0)
        for a in range(nn):
            g[6 * (e + a) + p] += wg * Ng[a] * v


@nb.njit(cache=True, nogil=True)
def ortho_jacobian(q, eldof, N, w):
    """Element blocks Ge[e, 6a + p, m] = d g_(A,p) / d q_m for A = e + a and the element's q_m."""
    ne, ng, nn = N.shape
    Ge = np.zeros((ne, 6 * nn, 12 * nn))
    for e in range(ne):
        qe = q[eldof[e]]
        for gp in range(ng):
            Ng = N[e, gp]
            d = np.zeros((3, 3))
            for a in range(nn):
                for i in range(3):
                    for x in range(3):
                        d[i, x] += Ng[a] * qe[12 * a + 3 + 3 * i + x]
            for a in range(nn):
                for p in range(6):
                    i, j = PAIRS[p, 0], PAIRS[p, 1]
                    for b in range(nn):
                        c = w[e, gp] * Ng[a] * Ng[b]
                        for x in range(3):
                            Ge[e, 6 * a + p, 12 * b + 3 + 3 * i + x] += c * d[j, x]
                            Ge[e, 6 * a + p, 12 * b + 3 + 3 * j + x] += c * d[i, x]
    return Ge


@nb.njit(cache=True, nogil=True)
def _multiplier_fields(lae, Ng, nn):
    """Lambda[i, j] at a Gauss point: the interpolated multiplier, weighted as d(d_i.d_j)/d(d_i)."""
    L = np.zeros((3, 3))
    for a in range(nn):
        for p in range(6):
            i, j = PAIRS[p, 0], PAIRS[p, 1]
            v = Ng[a] * lae[6 * a + p]
            if i == j:
                L[i, i] += 2.0 * v
            else:
                L[i, j] += v
                L[j, i] += v
    return L


@nb.njit(cache=True, nogil=True)
def ortho_forces(q, la, eldof, N, w, nq, nla):
    """W lambda = g_q^T lambda (the constraint forces on the directors) and g itself, in one pass."""
    ne, ng, nn = N.shape
    f = np.zeros(nq)
    gv = np.zeros(nla)
    d = np.zeros((3, 3))
    for e in range(ne):
        lae = la[6 * e: 6 * (e + nn)]
        for gp in range(ng):
            Ng = N[e, gp]
            wg = w[e, gp]
            _directors_at(q, eldof, e, Ng, nn, d)
            _add_constraint_point(gv, e, Ng, nn, wg, d)
            L = _multiplier_fields(lae, Ng, nn)
            for b in range(nn):
                o = eldof[e, 12 * b]
                for i in range(3):
                    for x in range(3):
                        s = L[i, 0] * d[0, x] + L[i, 1] * d[1, x] + L[i, 2] * d[2, x]
                        f[o + 3 + 3 * i + x] += wg * Ng[b] * s
    return f, gv


@nb.njit(cache=True, nogil=True)
def ortho_forces_jacobian(la, eldof, N, w):
    """Element blocks of d(W lambda)/dq; the constraints are quadratic, so this depends on lambda only."""
    ne, ng, nn = N.shape
    nd = 12 * nn
    Ke = np.zeros((ne, nd, nd))
    for e in range(ne):
        lae = la[6 * e: 6 * (e + nn)]
        for gp in range(ng):
            Ng = N[e, gp]
            L = _multiplier_fields(lae, Ng, nn)
            for b in range(nn):
                for c in range(nn):
                    v = w[e, gp] * Ng[b] * Ng[c]
                    for i in range(3):
                        for j in range(3):
                            lij = v * L[i, j]
                            if lij != 0.0:
                                for x in range(3):
                                    Ke[e, 12 * b + 3 + 3 * i + x, 12 * c + 3 + 3 * j + x] += lij
    return Ke


@nb.njit(cache=True, nogil=True, inline="always")
def _polar_in_place(X, c):
    """X <- its orthogonal polar factor by Newton's iteration X <- (X + X^-T) / 2 (quadratic; X is
    close to a rotation for weakly orthonormal directors), ``c`` a 3 x 3 scratch for the cofactors
    (X^-T = c / det X). False where det X <= 0 or the iteration did not settle."""
    for _ in range(40):
        c[0, 0] = X[1, 1] * X[2, 2] - X[1, 2] * X[2, 1]
        c[0, 1] = X[1, 2] * X[2, 0] - X[1, 0] * X[2, 2]
        c[0, 2] = X[1, 0] * X[2, 1] - X[1, 1] * X[2, 0]
        c[1, 0] = X[0, 2] * X[2, 1] - X[0, 1] * X[2, 2]
        c[1, 1] = X[0, 0] * X[2, 2] - X[0, 2] * X[2, 0]
        c[1, 2] = X[0, 1] * X[2, 0] - X[0, 0] * X[2, 1]
        c[2, 0] = X[0, 1] * X[1, 2] - X[0, 2] * X[1, 1]
        c[2, 1] = X[0, 2] * X[1, 0] - X[0, 0] * X[1, 2]
        c[2, 2] = X[0, 0] * X[1, 1] - X[0, 1] * X[1, 0]
        det = X[0, 0] * c[0, 0] + X[0, 1] * c[0, 1] + X[0, 2] * c[0, 2]
        if not det > 0.0:
            return False
        change = 0.0
        for k in range(3):
            for j in range(3):
                x = 0.5 * (X[k, j] + c[k, j] / det)
                change = max(change, abs(x - X[k, j]))
                X[k, j] = x
        if change < 1e-15:
            return True
    return False


@nb.njit(cache=True, nogil=True)
def nearest_rotations(d, o):
    """Per node a the rotation R nearest to d_i = R o_i (Procrustes): the orthogonal polar factor of
    M = sum_i d_i o_i^T (:func:`_polar_in_place`). Returns R (n, 3, 3) and a flag per node: False where
    det M <= 0 or the iteration did not settle (the caller then falls back to an SVD)."""
    n = d.shape[0]
    R = np.empty((n, 3, 3))
    ok = np.ones(n, dtype=np.bool_)
    X = np.empty((3, 3))
    c = np.empty((3, 3))
    for a in range(n):
        for k in range(3):
            for j in range(3):
                X[k, j] = d[a, 0, k] * o[a, 0, j] + d[a, 1, k] * o[a, 1, j] + d[a, 2, k] * o[a, 2, j]
        ok[a] = _polar_in_place(X, c)
        R[a] = X
    return R, ok


@nb.njit(cache=True, nogil=True)
def control_point_rotations(q, q_ref, copies):
    """:func:`nearest_rotations` of the directors d_i = q[12 a + 3 + 3 i : ...] of every control point
    a of the flat q (and q_ref), each rotation written ``copies`` times in a row (one per index triple
    of the point that it turns). Returns R (n copies, 3, 3) and whether every node settled."""
    n = q.shape[0] // 12
    R = np.empty((n * copies, 3, 3))
    X = np.empty((3, 3))
    c = np.empty((3, 3))
    all_ok = True
    for a in range(n):
        i = 12 * a + 3                      # d1 of control point a; d2, d3 follow
        for k in range(3):
            for j in range(3):
                X[k, j] = q[i + k] * q_ref[i + j] + q[i + 3 + k] * q_ref[i + 3 + j] + q[i + 6 + k] * q_ref[i + 6 + j]
        all_ok &= _polar_in_place(X, c)
        for m in range(copies):
            R[a * copies + m] = X
    return R, all_ok


@nb.njit(cache=True, nogil=True)
def _band_product(Mb, a):
    """M a for the beam's mass matrix as bands Mb (nodes, 2p+1, 12): (M a)[12A + c] = sum_b Mb[A, b, c]
    a[12 (A + b - p) + c] (M couples equal components only, eq. (3))."""
    nnodes, nb = Mb.shape[0], Mb.shape[1]
    p = nb // 2
    out = np.zeros(12 * nnodes)
    for A in range(nnodes):
        o = out[12 * A:12 * A + 12]
        for b in range(max(0, p - A), min(nb, nnodes + p - A)):
            m, x = Mb[A, b], a[12 * (A + b - p):12 * (A + b - p) + 12]
            for c in range(12):
                o[c] += m[c] * x[c]
    return out


@nb.njit(cache=True, nogil=True)
def inertia_residual(Mb, a, f, f_grav, load):
    """M a - f - load f_grav with M as bands (:func:`_band_product`): the beam's Newton residual around
    its forces f."""
    R = _band_product(Mb, a)
    for i in range(R.shape[0]):
        R[i] -= f[i] + load * f_grav[i]
    return R


@nb.njit(cache=True, nogil=True)
def newton_residual(q, la, a, Mb, f_grav, load, NT, dNT, wT, JT, G0T, K0T, kGT, kKT, n_ortho):
    """The beam's Newton residual ``M a - f_int - W la - load f_grav`` and ``g`` in one call:
    :func:`residual_points` then :func:`inertia_residual`."""
    f, g, _ = residual_points(q, la, NT, dNT, wT, JT, G0T, K0T, kGT, kKT, n_ortho, True)
    return inertia_residual(Mb, a, f, f_grav, load), g


@nb.njit(cache=True, nogil=True)
def kinetic_energy(Mb, u):
    """u^T M u / 2 with M as bands (:func:`_band_product`)."""
    Mu = _band_product(Mb, u)
    E = 0.0
    for i in range(u.shape[0]):
        E += u[i] * Mu[i]
    return 0.5 * E


@nb.njit(cache=True, nogil=True)
def residual_forces(q, la, eldof, N, dN, w, J, Gam0, Kap0, kG, kK, n_ortho, nq, nla):
    """One pass for the Newton residual element by element: ``(f_int + W la, g, E)`` (h's kernel and
    the tests' reference for :func:`residual_points`, which the integrator calls).

    f_int and E as :func:`internal_forces` (eq. (2)); at the first ``n_ortho`` points of the table
    (the full Gauss rule, which also integrates eq. (4)) the constraint forces W la = g_q^T la and
    the constraints g of :func:`ortho_forces` from the same interpolated directors. No allocation
    inside the element loop.
    """
    ne, ng, nn = N.shape
    f = np.zeros(nq)
    gv = np.zeros(nla)
    E = 0.0
    rp = np.zeros(3)
    d = np.zeros((3, 3))
    dp = np.zeros((3, 3))
    pg = np.zeros((7, 3))
    L = np.zeros((3, 3))
    gp = np.zeros(6)
    lam = np.zeros(6)
    fe = np.zeros(12 * nn)
    for e in range(ne):
        fe[:] = 0.0
        dofs = eldof[e]
        for g in range(ng):
            wg = w[e, g]
            if wg == 0.0:
                continue
            Ng, dNg = N[e, g], dN[e, g]
            Jg = J[e, g]
            _fill_point_fields(q, dofs, Ng, dNg, nn, rp, d, dp)
            E += _elastic_point(rp, d, dp, kG[e, g], kK[e, g], Gam0[e, g], Kap0[e, g], Jg, wg, pg)
            if g < n_ortho:
                # eq. (4): g_(A,p) += w N_A (d_i.d_j - delta_ij); W la on d_i: -w N_b sum_j L_ij d_j
                # (the pairs' values once per point; the multiplier interpolated once per pair)
                for p in range(6):
                    i, j = PAIRS[p, 0], PAIRS[p, 1]
                    gp[p] = d[i, 0] * d[j, 0] + d[i, 1] * d[j, 1] + d[i, 2] * d[j, 2] - (1.0 if i == j else 0.0)
                    lam[p] = 0.0
                for a in range(nn):
                    base = 6 * (e + a)
                    for p in range(6):
                        gv[base + p] += wg * Ng[a] * gp[p]
                        lam[p] += Ng[a] * la[base + p]
                for p in range(6):
                    i, j = PAIRS[p, 0], PAIRS[p, 1]
                    if i == j:
                        L[i, i] = 2.0 * lam[p]
                    else:
                        L[i, j] = lam[p]
                        L[j, i] = lam[p]
                for i in range(3):
                    for x in range(3):
                        pg[1 + i, x] -= L[i, 0] * d[0, x] + L[i, 1] * d[1, x] + L[i, 2] * d[2, x]
            _scatter_point(fe, pg, Ng, dNg, wg, nn)
        for mm in range(12 * nn):
            f[dofs[mm]] += fe[mm]
    return f, gv, E



# the compact constraint Jacobian of :func:`iteration_blocks`: per element and control-point pair (a, b)
# the nonzeros of the rows g_(a,p), in the order of PAIRS, on d_i^b (i = j: 3 entries), or on d_i^b then
# d_j^b (i < j: 6); GE_SLOTS[p] is where row p's start (27 in all)
GE_SLOTS = np.array([0, 3, 6, 9, 15, 21], dtype=np.int64)
GE_WIDTH = 27


def compact_ortho_pattern(ne: int, nn: int) -> tuple[np.ndarray, np.ndarray]:
    """Element-local (row, col) of the compact Ge entries (ne, nn, nn, 27): rows 6a + p, columns of
    d_i^b / d_j^b in the element's 12 nn coordinates."""
    r = np.zeros((nn, nn, GE_WIDTH), dtype=np.int64)
    c = np.zeros((nn, nn, GE_WIDTH), dtype=np.int64)
    for a in range(nn):
        for b in range(nn):
            for p, (i, j) in enumerate(PAIRS):
                o = GE_SLOTS[p]
                for x in range(3):
                    r[a, b, o + x] = 6 * a + p
                    c[a, b, o + x] = 12 * b + 3 + 3 * i + x
                    if i != j:
                        r[a, b, o + 3 + x] = 6 * a + p
                        c[a, b, o + 3 + x] = 12 * b + 3 + 3 * j + x
    return np.broadcast_to(r, (ne,) + r.shape), np.broadcast_to(c, (ne,) + c.shape)


@nb.njit(cache=True, nogil=True)
def iteration_blocks(q, qs, la, eldof, N, dN, w, J, Gam0, Kap0, kG, kK, n_ortho, Me, cM, cK, band, Ge):
    """One pass for the beam's share of the Newton matrix at q, into ``band`` (nodes, 2p+1, 12, 12) and
    ``Ge`` (ne, p+1, p+1, 27) (overwritten): the sum over elements of the element blocks
    ``Ae[e] = cM Me[e] + cK (Ke[e] - Ko[e])``, as control-point blocks ``band[A, B - A + p]`` (each
    matrix entry once: a third of the element blocks' entries at p = 3), and the constraint Jacobian
    blocks' nonzeros (g_ij reads d_i and d_j only; layout :func:`compact_ortho_pattern`).

    Ke = d^2 E/dq^2 as :func:`stiffness` (eq. (2)), its second-order terms with the stress resultants
    n_i, m_i of the strains at ``qs`` (q itself for the exact matrix; the stresses of another
    configuration for a matrix at a predicted q), Ko = d(W la)/dq as :func:`ortho_forces_jacobian`
    and Ge as :func:`ortho_jacobian` (eq. (4), at the first ``n_ortho`` points of the table: the full
    Gauss rule), Me the constant mass blocks (eq. (3)). The strain gradient row of strain s reads two
    fields only (Gamma_i: r and d_i; K_i: d_j and d_k), 6(p+1) of the element's coordinates, the same
    ones at every point: its outer products are summed over the element's points in that compact
    (dense) space and added into the control-point blocks once per element, each entry where it lies
    (Ae itself is never formed). The second-order terms and Ko are likewise summed as node-pair tables
    first.
    """
    ne, ng, nn = N.shape
    ns = 6 * nn                      # coordinates a strain gradient row reads
    rp = np.zeros(3)
    d = np.zeros((3, 3))
    dp = np.zeros((3, 3))
    stressed = qs is not q                  # the stresses of another configuration
    rps, ds, dps = (np.zeros(3), np.zeros((3, 3)), np.zeros((3, 3))) if stressed else (rp, d, dp)
    # the fields strain s reads, as offsets in a control point's 12 coordinates: the lower, the higher
    fld = np.zeros((6, 2), dtype=np.int64)
    for s in range(6):
        if s < 3:
            lo, hi = 0, 1 + s
        else:
            j, k = _CYC[s - 3, 1], _CYC[s - 3, 2]
            lo, hi = 1 + min(j, k), 1 + max(j, k)
        fld[s, 0], fld[s, 1] = 3 * lo, 3 * hi
    gv = np.zeros(ns)
    S1 = np.zeros((6, ns, ns))       # sum over points of c_s G_s G_s^T, compact
    SG = np.zeros((3, nn, nn))       # sum of cg dN_a N_b (Gamma_i: r_a, d_i b)
    SK = np.zeros((3, nn, nn))       # sum of ck N_a dN_b (K_i: +(d_k a, d_j b), -(d_j a, d_k b))
    SL = np.zeros((nn, nn, 3, 3))    # sum of w N_b N_c Lambda_ij
    L = np.zeros((3, 3))
    band[:, :, :, :] = 0.0
    for e in range(ne):
        Ge[e] = 0.0
        S1[:, :, :] = 0.0
        SG[:, :, :] = 0.0
        SK[:, :, :] = 0.0
        SL[:, :, :, :] = 0.0
        dofs = eldof[e]
        for g in range(ng):
            wg = w[e, g]
            if wg == 0.0:
                continue
            Ng, dNg = N[e, g], dN[e, g]
            Jg = J[e, g]
            _fill_point_fields(q, dofs, Ng, dNg, nn, rp, d, dp)
            if stressed:
                _fill_point_fields(qs, dofs, Ng, dNg, nn, rps, ds, dps)
            iJ = 1.0 / Jg
            for i in range(3):
                j, k = _CYC[i, 1], _CYC[i, 2]
                # Gamma_i = r'.d_i / J: first-order part
                cs = cK * wg * Jg * kG[e, g, i]
                if cs != 0.0:
                    for a in range(nn):
                        for x in range(3):
                            gv[6 * a + x] = dNg[a] * d[i, x] * iJ
                            gv[6 * a + 3 + x] = Ng[a] * rp[x] * iJ
                    Si = S1[i]
                    for p in range(ns):
                        gm = cs * gv[p]
                        for r in range(ns):
                            Si[p, r] += gm * gv[r]
                    G = (rps[0] * ds[i, 0] + rps[1] * ds[i, 1] + rps[2] * ds[i, 2]) * iJ
                    cg = cK * wg * kG[e, g, i] * (G - Gam0[e, g, i])       # J * (1/J)
                    for a in range(nn):
                        for b in range(nn):
                            SG[i, a, b] += cg * dNg[a] * Ng[b]
                # K_i = (d_k.d_j' - d_j.d_k') / 2J
                cs = cK * wg * Jg * kK[e, g, i]
                if cs != 0.0:
                    for a in range(nn):
                        for x in range(3):
                            vj = 0.5 * iJ * (dNg[a] * d[k, x] - Ng[a] * dp[k, x])   # d/dd_j (+ d_j')
                            vk = 0.5 * iJ * (Ng[a] * dp[j, x] - dNg[a] * d[j, x])   # d/dd_k (+ d_k')
                            if j < k:
                                gv[6 * a + x], gv[6 * a + 3 + x] = vj, vk
                            else:
                                gv[6 * a + x], gv[6 * a + 3 + x] = vk, vj
                    Si = S1[3 + i]
                    for p in range(ns):
                        gm = cs * gv[p]
                        for r in range(ns):
                            Si[p, r] += gm * gv[r]
                    sk = 0.0
                    for x in range(3):
                        sk += ds[k, x] * dps[j, x] - ds[j, x] * dps[k, x]
                    ck = cK * 0.5 * wg * kK[e, g, i] * (0.5 * sk * iJ - Kap0[e, g, i])   # J * (1/(2J))
                    for a in range(nn):
                        for b in range(nn):
                            SK[i, a, b] += ck * Ng[a] * dNg[b]
            if g < n_ortho:
                # eq. (4): Ge, and Lambda for d(W la)/dq = w N_b N_c Lambda_ij (d_i^b, d_j^c)
                L[:, :] = 0.0
                for a in range(nn):
                    for p in range(6):
                        i, j = PAIRS[p, 0], PAIRS[p, 1]
                        lv = Ng[a] * la[6 * (e + a) + p]
                        if i == j:
                            L[i, i] += 2.0 * lv
                        else:
                            L[i, j] += lv
                            L[j, i] += lv
                for a in range(nn):
                    for b in range(nn):
                        c = wg * Ng[a] * Ng[b]
                        Gab = Ge[e, a, b]
                        for p in range(6):
                            i, j = PAIRS[p, 0], PAIRS[p, 1]
                            o = GE_SLOTS[p]
                            if i == j:
                                for x in range(3):
                                    Gab[o + x] += 2.0 * c * d[i, x]
                            else:
                                for x in range(3):
                                    Gab[o + x] += c * d[j, x]
                                    Gab[o + 3 + x] += c * d[i, x]
                        for i in range(3):
                            for j in range(3):
                                SL[a, b, i, j] += c * L[i, j]
        # into the control-point blocks, each entry of the (symmetric) element matrix where it lies:
        # the compact first-order sums, strain by strain and node pair by node pair
        for a in range(nn):
            na = dofs[12 * a] // 12
            for b in range(nn):
                blk = band[na, dofs[12 * b] // 12 - na + nn - 1]
                for s in range(6):
                    Ss = S1[s]
                    for h in range(2):
                        fr = fld[s, h]
                        for h2 in range(2):
                            fc = fld[s, h2]
                            for x in range(3):
                                Sx = Ss[6 * a + 3 * h + x, 6 * b + 3 * h2:6 * b + 3 * h2 + 3]
                                bx = blk[fr + x, fc:fc + 3]
                                for y in range(3):
                                    bx[y] += Sx[y]
                # second-order terms: (r_a, d_i b) of Gamma_i, +(d_k a, d_j b) and -(d_j a, d_k b) of K_i,
                # each with the transposed entries of the node pair (b, a)
                for i in range(3):
                    j, k = _CYC[i, 1], _CYC[i, 2]
                    vg = SG[i, a, b]
                    vk = SK[i, a, b]
                    vkt = SK[i, b, a]
                    for x in range(3):
                        blk[x, 3 + 3 * i + x] += vg
                        blk[3 + 3 * i + x, x] += SG[i, b, a]
                        blk[3 + 3 * k + x, 3 + 3 * j + x] += vk - vkt
                        blk[3 + 3 * j + x, 3 + 3 * k + x] += vkt - vk
                # -cK Ko (d_i a, d_j b) and cM Me (r, d2, d3 blocks only: no d1 inertia,
                # docs/model.md#inertia-of-the-wire)
                for i in range(3):
                    for j in range(3):
                        lij = cK * SL[a, b, i, j]
                        for x in range(3):
                            blk[3 + 3 * i + x, 3 + 3 * j + x] -= lij
                for f in range(4):
                    if f != 1:
                        for x in range(3):
                            blk[3 * f + x, 3 * f + x] += cM * Me[e, 12 * a + 3 * f + x, 12 * b + 3 * f + x]



# ---------------------------------------------------------------------------------------------------
# the residual point by point across the elements (struct of arrays)


def point_major(rule: tuple) -> tuple:
    """The strain-energy table (N, dN, w, J, Gamma0, K0, kG, kK) with the element axis last, as
    :func:`residual_points` reads it: (ng, p+1, ne) for N and dN, (ng, ne) for w and J, (ng, 3, ne)
    for the rest."""
    return tuple(np.ascontiguousarray(np.moveaxis(a, 0, -1)) for a in rule)


@nb.njit(cache=True, nogil=True, inline="always")
def _at_points(NT, dNT, QT, g, X, dX):
    """X[c] = sum_a N_a Q[c, e + a] and dX[c] likewise with dN_a at point g, for every row c and element e."""
    nn, ne = NT.shape[1], NT.shape[2]
    for c in range(QT.shape[0]):
        Xc, dXc = X[c], dX[c]
        Xc[:] = 0.0
        dXc[:] = 0.0
        for a in range(nn):          # (the element loop innermost: vectorized; the sums in a's order)
            Na, dNa, Qa = NT[g, a], dNT[g, a], QT[c, a:a + ne]
            for e in range(ne):
                Xc[e] += Na[e] * Qa[e]
                dXc[e] += dNa[e] * Qa[e]


@nb.njit(cache=True, nogil=True, inline="always")
def _add_constraints(NT, wT, g, X, V, GT):
    """GT[p, e + a] += N_a w (d_i.d_j - delta_ij) at point g for the pairs p = (i, j) (eq. (4)), from the
    directors X[3:12] at the point (:func:`_at_points`); V: work array (6, ne)."""
    nn, ne = NT.shape[1], NT.shape[2]
    for p in range(6):
        i, j = PAIRS[p, 0], PAIRS[p, 1]
        delta = 1.0 if i == j else 0.0
        Xi0, Xi1, Xi2 = X[3 + 3 * i], X[4 + 3 * i], X[5 + 3 * i]
        Xj0, Xj1, Xj2 = X[3 + 3 * j], X[4 + 3 * j], X[5 + 3 * j]
        Vp, wg = V[p], wT[g]
        for e in range(ne):
            Vp[e] = wg[e] * (Xi0[e] * Xj0[e] + Xi1[e] * Xj1[e] + Xi2[e] * Xj2[e] - delta)
    for p in range(6):
        for a in range(nn):
            for e in range(ne):
                GT[p, e + a] += NT[g, a, e] * V[p, e]


@nb.njit(cache=True, nogil=True)
def _point_major_q(q, nnodes):
    """q as (12, nnodes): a row per coordinate of the control points."""
    QT = np.empty((12, nnodes))
    for A in range(nnodes):
        for c in range(12):
            QT[c, A] = q[12 * A + c]
    return QT


@nb.njit(cache=True, nogil=True, fastmath={"contract"})
def constraints_points(q, NT, dNT, wT, n_ortho):
    """g of :func:`ortho_constraints` (eq. (4)) at the first ``n_ortho`` points of the point-major
    table (:func:`point_major`, the full Gauss rule), every element at once as in
    :func:`residual_points`."""
    ng, nn, ne = NT.shape
    nnodes = ne + nn - 1
    QT = _point_major_q(q, nnodes)
    GT = np.zeros((6, nnodes))
    X, dX, V = np.empty((12, ne)), np.empty((12, ne)), np.empty((6, ne))
    for g in range(n_ortho):
        _at_points(NT, dNT, QT, g, X, dX)
        _add_constraints(NT, wT, g, X, V, GT)
    out = np.empty(6 * nnodes)
    for A in range(nnodes):
        for p in range(6):
            out[6 * A + p] = GT[p, A]
    return out


@nb.njit(cache=True, nogil=True, fastmath={"contract"})
def residual_points(q, la, NT, dNT, wT, JT, G0T, K0T, kGT, kKT, n_ortho, forces):
    """:func:`residual_forces` (``f_int + W la``, ``g``, E; eqs. (2) and (4)) on a B-spline mesh
    (element e reads control points e..e+p), the element loop turned inside out: at each point of the
    rule every element at once, each quantity an array over the elements, so that the loops run along
    contiguous memory and LLVM vectorizes them. The table is :func:`point_major`'s. ``forces`` False:
    E alone (the energy read-out); an empty ``la``: no constraint terms (g is then empty).

    The same sums as :func:`residual_forces` in another order: equal to rounding.
    """
    ng, nn, ne = NT.shape
    nnodes = ne + nn - 1
    with_la = la.shape[0] > 0
    QT = _point_major_q(q, nnodes)
    LT = np.empty((6, nnodes))
    for A in range(nnodes if with_la else 0):
        for p in range(6):
            LT[p, A] = la[6 * A + p]
    FT = np.zeros((12, nnodes))
    GT = np.zeros((6, nnodes))
    X = np.empty((12, ne))           # r, d_1, d_2, d_3 at the point, per element (rows 0-2 unused)
    dX = np.empty((12, ne))          # r', d_1', d_2', d_3'
    WN = np.empty((3, ne))           # w n_i
    HM = np.empty((3, ne))           # w m_i / 2
    WL = np.zeros((6, ne))           # w Lambda_p (the multiplier at the point, L_ii = 2 la_ii)
    V = np.empty((6, ne))            # w (d_i.d_j - delta_ij)
    P = np.empty((12, ne))           # w d(JW)/d(r, d_i): the weights of N_a in the scatter
    dP = np.empty((12, ne))          # w d(JW)/d(r', d_i'): the weights of dN_a
    Ee = np.zeros(ne)
    for g in range(ng):
        _at_points(NT, dNT, QT, g, X, dX)
        ortho = with_la and g < n_ortho
        for e in range(ne):
            w, iJ = wT[g, e], 1.0 / JT[g, e]
            r0, r1, r2 = dX[0, e], dX[1, e], dX[2, e]
            a0, a1, a2 = X[3, e], X[4, e], X[5, e]
            b0, b1, b2 = X[6, e], X[7, e], X[8, e]
            c0, c1, c2 = X[9, e], X[10, e], X[11, e]
            pa0, pa1, pa2 = dX[3, e], dX[4, e], dX[5, e]
            pb0, pb1, pb2 = dX[6, e], dX[7, e], dX[8, e]
            pc0, pc1, pc2 = dX[9, e], dX[10, e], dX[11, e]
            G1 = (r0 * a0 + r1 * a1 + r2 * a2) * iJ - G0T[g, 0, e]
            G2 = (r0 * b0 + r1 * b1 + r2 * b2) * iJ - G0T[g, 1, e]
            G3 = (r0 * c0 + r1 * c1 + r2 * c2) * iJ - G0T[g, 2, e]
            # K_i = (d_k.d_j' - d_j.d_k') / 2J for (i, j, k) cyclic
            K1 = 0.5 * iJ * (c0 * pb0 + c1 * pb1 + c2 * pb2 - b0 * pc0 - b1 * pc1 - b2 * pc2) - K0T[g, 0, e]
            K2 = 0.5 * iJ * (a0 * pc0 + a1 * pc1 + a2 * pc2 - c0 * pa0 - c1 * pa1 - c2 * pa2) - K0T[g, 1, e]
            K3 = 0.5 * iJ * (b0 * pa0 + b1 * pa1 + b2 * pa2 - a0 * pb0 - a1 * pb1 - a2 * pb2) - K0T[g, 2, e]
            n1, n2, n3 = kGT[g, 0, e] * G1, kGT[g, 1, e] * G2, kGT[g, 2, e] * G3
            m1, m2, m3 = kKT[g, 0, e] * K1, kKT[g, 1, e] * K2, kKT[g, 2, e] * K3
            Ee[e] += 0.5 * w * (n1 * G1 + n2 * G2 + n3 * G3 + m1 * K1 + m2 * K2 + m3 * K3) / iJ
            WN[0, e], WN[1, e], WN[2, e] = w * n1, w * n2, w * n3
            HM[0, e], HM[1, e], HM[2, e] = 0.5 * w * m1, 0.5 * w * m2, 0.5 * w * m3
        if ortho:
            for p in range(6):
                Lp = WL[p]
                Lp[:] = 0.0
                for a in range(nn):
                    Na, La = NT[g, a], LT[p, a:a + ne]
                    for e in range(ne):
                        Lp[e] += Na[e] * La[e]
                c = 2.0 if p < 3 else 1.0
                for e in range(ne):
                    Lp[e] *= c * wT[g, e]
            _add_constraints(NT, wT, g, X, V, GT)
        if not forces:
            continue
        # the point gradients, a row (coordinate) at a time: eq. (2) and, with WL, the W la of eq. (4)
        for x in range(3):
            for e in range(ne):
                r, a, b, c = dX[x, e], X[3 + x, e], X[6 + x, e], X[9 + x, e]
                pa, pb, pc = dX[3 + x, e], dX[6 + x, e], dX[9 + x, e]
                h1, h2, h3 = HM[0, e], HM[1, e], HM[2, e]
                dP[x, e] = WN[0, e] * a + WN[1, e] * b + WN[2, e] * c
                P[x, e] = 0.0
                P[3 + x, e] = (WN[0, e] * r + h2 * pc - h3 * pb
                               - (WL[0, e] * a + WL[3, e] * b + WL[4, e] * c))
                P[6 + x, e] = (WN[1, e] * r + h3 * pa - h1 * pc
                               - (WL[3, e] * a + WL[1, e] * b + WL[5, e] * c))
                P[9 + x, e] = (WN[2, e] * r + h1 * pb - h2 * pa
                               - (WL[4, e] * a + WL[5, e] * b + WL[2, e] * c))
                dP[3 + x, e] = h3 * b - h2 * c
                dP[6 + x, e] = h1 * c - h3 * a
                dP[9 + x, e] = h2 * a - h1 * b
        if ortho:
            for p in range(6):
                for e in range(ne):
                    WL[p, e] = 0.0
        for c in range(12):
            for a in range(nn):
                for e in range(ne):
                    FT[c, e + a] -= NT[g, a, e] * P[c, e] + dNT[g, a, e] * dP[c, e]
    f = np.empty(12 * nnodes)
    for A in range(nnodes):
        for c in range(12):
            f[12 * A + c] = FT[c, A]
    gv = np.empty(6 * nnodes if with_la else 0)
    for A in range(nnodes if with_la else 0):
        for p in range(6):
            gv[6 * A + p] = GT[p, A]
    return f, gv, Ee.sum()
