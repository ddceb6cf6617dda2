"""Test matrices shared by the linear-algebra tests."""

import scipy.sparse as sp


def chain_kkt(nodes: int, rng) -> sp.csc_matrix:
    """A saddle-point matrix shaped like the beam's: per node 4 coordinates and 2 multipliers,
    coordinates coupled to the neighbouring 2 nodes, multipliers to their own and neighbouring
    nodes' coordinates, zero multiplier block (so LU needs pivoting), rows in a shuffled order."""
    nq, nla = 4 * nodes, 2 * nodes
    S = sp.lil_matrix((nq, nq))
    for a in range(nodes):
        for b in range(max(0, a - 2), min(nodes, a + 3)):
            S[4 * a:4 * a + 4, 4 * b:4 * b + 4] = rng.standard_normal((4, 4))
    S = S + S.T + 20 * sp.identity(nq)
    G = sp.lil_matrix((nla, nq))
    for a in range(nodes):
        for b in range(max(0, a - 1), min(nodes, a + 2)):
            G[2 * a:2 * a + 2, 4 * b:4 * b + 4] = rng.standard_normal((2, 4))
    K = sp.bmat([[S, -G.T], [G, None]], format="csc")
    p = rng.permutation(K.shape[0])
    return K[p][:, p].tocsc()
