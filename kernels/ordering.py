"""Numba kernels of sparse orderings: the elimination tree of a symmetric pattern and its postorder.

Used by :mod:`pipeline.linalg` to postorder a fill-reducing order before a
SuperLU factorisation in natural order: the postorder keeps the fill of the
order (it is an equivalent reordering of the elimination tree) and makes
every chain of the tree consecutive, so that SuperLU finds large
supernodes.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def elimination_tree(indptr, indices, n):
    """Elimination tree of a symmetric matrix from the pattern of one triangle or both (Liu's algorithm).

    Parameters
    ----------
    indptr, indices : int64 arrays
        CSC (or CSR) pattern of an ``n x n`` structurally symmetric matrix;
        entries below the diagonal of a column are ignored.
    n : int

    Returns
    -------
    parent : (n,) int64
        Parent of each node, -1 for roots.
    """
    parent = -np.ones(n, np.int64)
    ancestor = -np.ones(n, np.int64)
    for j in range(n):
        for p in range(indptr[j], indptr[j + 1]):
            i = indices[p]
            while i != -1 and i < j:
                nxt = ancestor[i]
                ancestor[i] = j
                if nxt == -1:
                    parent[i] = j
                i = nxt
    return parent


@njit(cache=True)
def postorder(parent):
    """Depth-first postorder of a forest given by ``parent`` (-1 for roots), children in index order.

    Returns
    -------
    post : (n,) int64
        ``post[k]`` is the k-th node in postorder.
    """
    n = parent.shape[0]
    head = -np.ones(n, np.int64)
    nxt = -np.ones(n, np.int64)
    for j in range(n - 1, -1, -1):
        p = parent[j]
        if p != -1:
            nxt[j] = head[p]
            head[p] = j
    post = np.empty(n, np.int64)
    stack = np.empty(n, np.int64)
    k = 0
    for r in range(n):
        if parent[r] != -1:
            continue
        top = 0
        stack[0] = r
        while top >= 0:
            p = stack[top]
            c = head[p]
            if c == -1:
                top -= 1
                post[k] = p
                k += 1
            else:
                head[p] = nxt[c]
                top += 1
                stack[top] = c
    return post
