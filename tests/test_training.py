"""The training loop's clock (neatq_jax.training): compile time as covered wall time."""

import pytest

from neatq_jax import training


@pytest.mark.parametrize("spans, covered", [
    ([], 0.0),
    ([(0.0, 1.0), (2.0, 3.5)], 2.5),  # apart: both
    ([(0.0, 2.0), (1.0, 3.0)], 3.0),  # overlapping (two threads): once
    ([(0.0, 4.0), (1.0, 2.0)], 4.0),  # nested: the outer
    ([(5.0, 6.0), (0.0, 1.0), (0.5, 5.5)], 6.0),  # any order
])
def test_covered_seconds_counts_overlapping_spans_once(spans, covered):
    assert training.covered_seconds(spans) == pytest.approx(covered)
