"""Experiment statistics: Wilson intervals, exact McNemar, R-squared (checked against textbook values)."""

from __future__ import annotations

import pytest

from harvest_bringup.stats import mcnemar_exact, r_squared, wilson_interval


def test_wilson_interval_textbook_values():
    # 50 of 54 (the paper's 92.59 %): Wilson 95 % = 0.8247 .. 0.9708
    lo, hi = wilson_interval(50, 54)
    assert lo == pytest.approx(0.8247, abs=5e-4) and hi == pytest.approx(0.9708, abs=5e-4)
    assert wilson_interval(0, 20) == pytest.approx((0.0, 0.1611), abs=5e-4)
    assert wilson_interval(20, 20)[1] == 1.0 and wilson_interval(20, 20)[0] == pytest.approx(0.8389, abs=5e-4)
    assert wilson_interval(0, 0) == (0.0, 1.0)
    with pytest.raises(ValueError):
        wilson_interval(5, 4)


def test_mcnemar_exact():
    a = [True] * 10 + [False] * 10
    b = [True] * 10 + [True] * 10  # b wins all 10 discordant pairs
    r = mcnemar_exact(a, b)
    assert (r["a_only"], r["b_only"]) == (0, 10) and r["p_value"] == pytest.approx(2 / 1024)
    assert mcnemar_exact(a, a)["p_value"] == 1.0
    # 3 vs 5 discordant: two-sided exact p = 2 * P(X <= 3), X ~ Bin(8, 0.5) = 2 * 93/256
    a = [True] * 3 + [False] * 5 + [True] * 4
    b = [False] * 3 + [True] * 5 + [True] * 4
    assert mcnemar_exact(a, b)["p_value"] == pytest.approx(2 * 93 / 256)
    with pytest.raises(ValueError):
        mcnemar_exact([True], [True, False])


def test_r_squared():
    assert r_squared([0, 1, 2, 3], [1, 3, 5, 7]) == pytest.approx(1.0)
    assert r_squared([0, 1, 2, 3], [1, -1, 1, -1]) == pytest.approx(0.2)
    assert r_squared([1, 2], [3, 4]) is None and r_squared([1, 1, 1], [1, 2, 3]) is None
