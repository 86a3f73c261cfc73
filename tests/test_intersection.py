"""The line-of-action search against a brute-force intersection with every piece."""

import math

import numpy as np
import pytest

from estimator import EstimatorConfig
from estimator.geometry import line_piece_interval
from estimator.isolation import Isolator
from estimator.sampling import random_configuration


def _brute_force(iso, x0, d, piece_ids, accept):
    """Smallest (entry lambda, piece) over the pieces, each intersected in its own frame."""
    hits = []
    for i in piece_ids:
        piece = iso.pieces[i]
        m = iso.oMi[piece.joint_id] * piece.placement_joint  # piece frame in the world
        hit = line_piece_interval(piece, m.actInv(x0), m.rotation.T @ d)
        if hit is not None and (accept is None or accept(piece.joint_id)):
            hits.append((hit[0], i))
    return min(hits) if hits else (math.inf, -1)


@pytest.mark.parametrize("segment", ["left_hand", "torso", "root", None])
def test_best_first_search_finds_the_nearest_accepted_entry(talos_paper, segment):
    robot = talos_paper
    iso = Isolator(robot, EstimatorConfig())
    rng = np.random.default_rng(7)
    if segment is None:
        piece_ids = list(range(len(iso.pieces)))
    else:
        piece_ids = iso.segment_pieces[segment]
    bodies = sorted({iso.pieces[i].joint_id for i in piece_ids})
    hits = misses = vetoed = 0
    for _ in range(6):
        iso.update_kinematics(random_configuration(robot, rng))
        for _ in range(25):
            # a line through a point near a random piece: through several pieces of a hand
            target = iso.pieces[int(rng.choice(piece_ids))]
            centre = iso.oMi[target.joint_id].act(target.placement_joint.translation)
            d = rng.normal(size=3)
            d /= np.linalg.norm(d)
            x0 = centre + rng.normal(scale=0.03, size=3) - rng.uniform(0.2, 1.0) * d
            veto = set(rng.choice(bodies, size=max(1, len(bodies) // 3), replace=False).tolist())
            for accept in (None, lambda b, veto=veto: b not in veto):
                # twice, the second time along a slightly moved line: the per-piece memo of
                # the deciding faces is then in use
                for shift in (0.0, 1e-4):
                    x = x0 + shift * rng.normal(size=3)
                    got = iso.intersect(x, d, piece_ids, accept)
                    want = _brute_force(iso, x, d, piece_ids, accept)
                    assert got[1] == want[1]
                    if want[1] >= 0:
                        assert got[0] == pytest.approx(want[0], abs=1e-9)
                        hits += 1
                    else:
                        misses += 1
                    vetoed += accept is not None and want != _brute_force(
                        iso, x, d, piece_ids, None
                    )
    # the lines exercise every outcome: hits, misses and hits that a veto moved further out
    assert hits > 50 and misses > 5 and vetoed > 5
