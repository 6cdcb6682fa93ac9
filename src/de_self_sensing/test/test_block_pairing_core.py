"""BlockPairer: voltage and current blocks of the same samples meet, whatever their order."""

import pytest

from de_self_sensing.block_pairing import BlockPairer
from de_self_sensing.block_pairing import MAX_UNPAIRED
from de_self_sensing.block_pairing import Unpaired


def test_blocks_pair_by_index_in_any_arrival_order():
    pairer = BlockPairer(('voltage', 'current'))
    # current of block 32 first, then voltage 0, voltage 32, current 0
    assert pairer.offer('current', 32, 'i32', 32).pair is None
    assert pairer.offer('voltage', 0, 'v0', 32).pair is None
    assert pairer.offer('voltage', 32, 'v32', 32).pair == ('v32', 'i32')
    assert pairer.offer('current', 0, 'i0', 32).pair == ('v0', 'i0')  # voltage first always
    assert pairer.paired == 2 and pairer.dropped == 0
    assert pairer.waiting('voltage') == pairer.waiting('current') == 0


def test_a_block_without_partner_is_dropped_once_the_bound_is_passed():
    pairer = BlockPairer(('voltage', 'current'))
    assert MAX_UNPAIRED == 64  # the bound both estimator nodes used
    drops = [pairer.offer('voltage', 32 * k, k, 32).dropped for k in range(MAX_UNPAIRED)]
    assert drops == [None] * MAX_UNPAIRED and pairer.waiting('voltage') == 64
    # the 65th orphan pushes out the oldest arrival, not the newest
    assert pairer.offer('voltage', 32 * 64, 64, 32).dropped == Unpaired('voltage', 0)
    assert pairer.waiting('voltage') == 64 and pairer.dropped == 1
    assert pairer.offer('current', 0, 'late', 32).pair is None  # its partner is gone
    assert pairer.offer('current', 32, 'i1', 32).pair == (1, 'i1')  # the next one still waits


def test_the_oldest_arrival_goes_even_with_a_lower_index_behind_it():
    # a restarted stream counts from a lower index: its blocks are the newest, they stay
    pairer = BlockPairer(('voltage', 'current'), max_unpaired=2)
    pairer.offer('voltage', 1000, 'old', 4)
    pairer.offer('voltage', 0, 'new0', 4)
    assert pairer.offer('voltage', 4, 'new1', 4).dropped == Unpaired('voltage', 1000)
    assert pairer.offer('current', 0, 'i0', 4).pair == ('new0', 'i0')


def test_the_bound_is_per_side():
    pairer = BlockPairer(('voltage', 'current'), max_unpaired=1)
    assert pairer.offer('voltage', 0, 'v0', 1).dropped is None
    assert pairer.offer('current', 5, 'i5', 1).dropped is None  # the other side has room
    assert pairer.offer('current', 6, 'i6', 1).dropped == Unpaired('current', 5)


def test_partners_of_different_lengths_come_with_the_reason():
    pairer = BlockPairer(('voltage', 'current'))
    pairer.offer('current', 64, 'i', 31)
    got = pairer.offer('voltage', 64, 'v', 32)
    assert got.pair == ('v', 'i')
    assert got.mismatch == ('voltage and current blocks at index 64 differ in length '
                            '(32 and 31 samples)')
    assert pairer.mismatched == 1 and pairer.paired == 1
    assert pairer.offer('voltage', 96, 'v', 32).mismatch is None  # a good one after it
    assert pairer.offer('current', 96, 'i', 32).mismatch is None


def test_truth_pairs_with_current_by_last_index_without_a_length():
    pairer = BlockPairer(('current', 'truth'))
    assert pairer.offer('truth', 31, 'truth31').pair is None
    got = pairer.offer('current', 31, 'i0..31', 32)
    assert got.pair == ('i0..31', 'truth31') and got.mismatch is None


def test_bad_sides_and_bounds_are_refused():
    with pytest.raises(ValueError, match='two different names'):
        BlockPairer(('voltage', 'voltage'))
    with pytest.raises(ValueError, match='max_unpaired'):
        BlockPairer(max_unpaired=0)
    with pytest.raises(ValueError, match='side must be one of'):
        BlockPairer().offer('truth', 0, None)
