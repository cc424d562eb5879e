"""The racing rule against the exact distribution of the Wilcoxon signed-rank statistic (no ties: P(W+ = 0) is
2^-n, P(W+ <= w) a count of subsets of the ranks 1..n), its safety rule, ties and the pairing by member index."""

from __future__ import annotations

import itertools
import math
import random

from pipeline.optimisation.search.racing import P_THRESHOLD, raced_out

REFERENCE = {k: 3000.0 + 10.0 * k for k in range(16)}  # 16 members of a reference design


def _p_at_most(w: int, n: int) -> float:
    """P(W+ <= w) for n paired differences without ties or zeros: the share of subsets of {1..n} summing to <= w."""
    ranks = range(1, n + 1)
    count = sum(1 for r in range(n + 1) for subset in itertools.combinations(ranks, r) if sum(subset) <= w)
    return count / 2**n


def test_a_design_below_on_every_member_is_stopped_once_the_test_can_be_sure():
    """All differences negative: p = 2^-n, below 0.1 from n = 4 on; 3 members (p = 0.125) are not enough."""
    assert _p_at_most(0, 3) == 1 / 8 > P_THRESHOLD > _p_at_most(0, 4) == 1 / 16
    worse = {k: REFERENCE[k] - 100.0 - k for k in range(16)}  # distinct differences: no ties
    assert not raced_out({k: worse[k] for k in range(3)}, REFERENCE)
    assert raced_out({k: worse[k] for k in range(4)}, REFERENCE)


def test_a_design_whose_mean_is_better_is_never_stopped():
    """Seven members below by 1..7 and one above by 100: W+ = 8, p = 25/256 < 0.1 says "worse", but its mean is
    higher than the reference's on the same 8 members (not on all 16 of the reference: the rule is paired), and
    the safety rule keeps it."""
    assert _p_at_most(8, 8) == 25 / 256 < P_THRESHOLD
    members = {k: REFERENCE[k] - (k + 1) for k in range(7)} | {7: REFERENCE[7] + 100.0}
    assert sum(members.values()) > sum(REFERENCE[k] for k in range(8))
    assert sum(members.values()) / 8 < sum(REFERENCE.values()) / 16  # below the reference's mean over all 16
    assert not raced_out(members, REFERENCE)
    # the same ranks with the large difference negative: p = 2^-8, mean lower: stopped
    assert raced_out({k: REFERENCE[k] - (k + 1) for k in range(7)} | {7: REFERENCE[7] - 100.0}, REFERENCE)


def test_a_design_equal_to_the_reference_and_a_better_one_are_never_stopped():
    assert not raced_out(dict(REFERENCE), REFERENCE)
    assert not raced_out({k: v + 50.0 for k, v in REFERENCE.items()}, REFERENCE)


def test_only_the_members_both_hold_are_paired_whatever_their_order():
    """The design's 4 members (indices 5..8) against the same indices of the reference; any order of the keys."""
    worse = [(k, REFERENCE[k] - 200.0 - k) for k in (5, 6, 7, 8)]
    for _ in range(5):
        random.shuffle(worse)
        assert raced_out(dict(worse), REFERENCE)
    # paired with the wrong members (the reference's lowest, 0..3, are above these by 50 - k): not "worse"
    shifted = {k: REFERENCE[k - 5] + 60.0 for k in (5, 6, 7, 8)}
    assert not raced_out(shifted, {k: REFERENCE[k] for k in range(4)})


def test_a_non_finite_member_leaves_the_design_to_finish():
    members = {k: REFERENCE[k] - 500.0 for k in range(8)}
    assert raced_out(members, REFERENCE)
    assert not raced_out(members | {3: math.nan}, REFERENCE)
    assert not raced_out(members, REFERENCE | {2: math.inf})
