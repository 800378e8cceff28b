"""The shared input checks: each refuses bad input with a message naming it."""

from __future__ import annotations

import math

import numpy as np
import pytest

from lazyrl._validation import (
    ACTION_TOLERANCE,
    as_finite_vector,
    check_in_box,
    clip_action,
    discount_factor,
    negative_float,
    one_of,
    positive_float,
    positive_range,
)


def test_as_finite_vector_accepts_any_float_layout():
    np.testing.assert_array_equal(as_finite_vector(np.float32(2.5), 1, "a"), [2.5])
    np.testing.assert_array_equal(as_finite_vector([[1, 2]], 2, "s"), [1.0, 2.0])
    assert as_finite_vector([1, 2], 2, "s").dtype == np.float64


@pytest.mark.parametrize(
    ("value", "match"),
    [([1.0], "s must have 2"), ([1.0, math.nan], "s must be finite"), ("ab", "s must be numeric")],
)
def test_as_finite_vector_names_the_problem(value, match):
    with pytest.raises(ValueError, match=match):
        as_finite_vector(value, 2, "s")


def test_clip_action_clips_finite_values_and_refuses_nan():
    low, high = np.array([-1.0]), np.array([1.0])
    np.testing.assert_array_equal(clip_action([3.0], low, high), [1.0])
    with pytest.raises(ValueError, match="action must be finite"):
        clip_action([np.inf], low, high)


def test_check_in_box_tolerates_float32_rounding_only():
    low, high = np.array([-0.1]), np.array([0.1])
    assert float(np.float32(0.1)) > 0.1  # a float32 action space's bound lies outside
    np.testing.assert_array_equal(check_in_box(np.float32(0.1), low, high), [0.1])
    with pytest.raises(ValueError, match=r"outside its box .* index \[0\]"):
        check_in_box([0.1 + 10 * ACTION_TOLERANCE], low, high)


def test_number_checks():
    assert positive_float("2", "dt") == 2.0
    assert positive_float(0, "noise", allow_zero=True) == 0.0
    for bad in (0, -1, math.nan, math.inf, None, "x"):
        with pytest.raises(ValueError, match="dt must be a finite positive number"):
            positive_float(bad, "dt")
    assert negative_float(-6, "a_min") == -6.0
    with pytest.raises(ValueError, match="a_min must be a finite negative"):
        negative_float(0.0, "a_min")
    assert positive_range((1, 2), "r") == (1.0, 2.0)
    for bad in ((2, 1), (0, 1), 5, (1, 2, 3)):
        with pytest.raises(ValueError, match="r must be a range"):
            positive_range(bad, "r")
    assert discount_factor(1) == 1.0
    for bad in (0, 1.01, math.nan, "g"):
        with pytest.raises(ValueError, match=r"gamma must lie in \(0, 1\]"):
            discount_factor(bad)
    assert one_of("kr", "smoother", ("kr", "lwr")) == "kr"
    with pytest.raises(ValueError, match="smoother must be one of 'kr', 'lwr', got 'nn'"):
        one_of("nn", "smoother", ("kr", "lwr"))
