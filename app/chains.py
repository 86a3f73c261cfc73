"""Group the generalized velocity indices into kinematic chains for the residual plot."""

from __future__ import annotations

import re

import numpy as np


def chain_indices(model) -> dict[str, np.ndarray]:
    """Chain name -> indices into v (nv,) of a free-flyer Pinocchio model.

    "base" holds the 6 free-flyer indices. Every other joint belongs to the chain that starts at
    its nearest ancestor (or itself) whose parent is the root or a branching joint.
    """
    n_children: dict[int, int] = {}
    for j in range(2, model.njoints):
        p = model.parents[j]
        n_children[p] = n_children.get(p, 0) + 1
    out: dict[str, list[int]] = {"base": list(range(6))}
    for j in range(2, model.njoints):
        start = j
        while True:
            p = model.parents[start]
            if p <= 1 or n_children.get(p, 0) > 1:
                break
            start = p
        name = re.sub(r"(_1)?_joint$", "", model.names[start])
        lo = model.joints[j].idx_v
        out.setdefault(name, []).extend(range(lo, lo + model.joints[j].nv))
    return {k: np.asarray(v, dtype=int) for k, v in out.items()}


def chain_residuals(tau_ext, chains: dict[str, np.ndarray]) -> dict[str, float]:
    """Euclidean norm of the observer output over each chain's indices [N, N m mixed]."""
    t = np.asarray(tau_ext, float).reshape(-1)
    return {k: float(np.linalg.norm(t[idx])) if idx.size else 0.0 for k, idx in chains.items()}
