"""The Wilson interval the benchmarks report next to success rates."""

import pytest

from ugv_stack.stats import wilson_interval


def test_known_values():
    # Textbook values (Wilson 1927; e.g. Brown, Cai & DasGupta 2001): 0/10 and 10/10.
    assert wilson_interval(0, 10) == (0.0, pytest.approx(0.2775, abs=1e-4))
    assert wilson_interval(10, 10) == (pytest.approx(0.7225, abs=1e-4), 1.0)
    lo, hi = wilson_interval(279, 300)
    assert lo == pytest.approx(0.8954, abs=1e-4) and hi == pytest.approx(0.9538, abs=1e-4)


def test_narrows_with_more_trials_and_contains_the_rate():
    a, b = wilson_interval(93, 100), wilson_interval(930, 1000)
    assert a[0] < b[0] < 0.93 < b[1] < a[1]


@pytest.mark.parametrize(("k", "n"), [(1, 0), (-1, 10), (11, 10)])
def test_bad_counts_are_refused(k, n):
    with pytest.raises(ValueError, match="wilson_interval"):
        wilson_interval(k, n)
