"""core.rowmath: a row's product is the same bits in any batch, and is the product."""

import numpy as np
import pytest

from agiletrack.core.rowmath import rows_times


def test_a_row_gives_the_same_bits_alone_and_anywhere_in_a_batch():
    rng = np.random.default_rng(3)
    x = rng.standard_normal((37, 12))
    k = rng.standard_normal((4, 12))
    whole = rows_times(x, k)
    for n in (1, 2, 3, 5, 8, 37):
        for a in range(0, 37, n):
            assert np.array_equal(rows_times(x[a:a + n], k), whole[a:a + n])
    assert np.allclose(whole, x @ k.T, rtol=1e-13, atol=1e-13)


def test_shapes_that_do_not_match_are_refused():
    with pytest.raises(ValueError, match="do not match"):
        rows_times(np.zeros((3, 4)), np.zeros((2, 5)))
