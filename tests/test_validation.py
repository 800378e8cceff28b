"""The library's input checks: each refuses bad input naming it, its value and what is
accepted, and coerces nothing."""

from __future__ import annotations

import math

import numpy as np
import pytest

from lazyrl._validation import (
    ACTION_TOLERANCE,
    as_finite_vector,
    check_bool,
    check_choice,
    check_discount,
    check_in_box,
    check_int,
    check_positive,
    check_range,
    check_real,
    check_seed,
    clip_action,
)


def test_as_finite_vector_takes_exactly_one_vector():
    np.testing.assert_array_equal(as_finite_vector([1, 2], 2, "s"), [1.0, 2.0])
    assert as_finite_vector(np.array([1, 2], dtype=np.int8), 2, "s").dtype == np.float64
    np.testing.assert_array_equal(as_finite_vector(np.float32([2.5]), 1, "a"), [2.5])
    source = np.array([1.0, 2.0])
    out = as_finite_vector(source, 2, "s")
    out[0] = 9.0
    assert source[0] == 1.0  # a new array: the caller's is never aliased
    # a scalar only where asked for (a Gymnasium user's one-dimensional action)
    np.testing.assert_array_equal(as_finite_vector(np.float32(2.5), 1, "a", allow_scalar=True),
                                  [2.5])
    with pytest.raises(ValueError, match=r"a must have shape \(1,\), got shape \(\)"):
        as_finite_vector(2.5, 1, "a")


@pytest.mark.parametrize(
    ("value", "error", "match"),
    [
        ([1.0], ValueError, r"s must have shape \(2,\), got shape \(1,\)"),
        ([[1.0, 2.0]], ValueError, r"s must have shape \(2,\), got shape \(1, 2\)"),
        ([[1.0], [2.0]], ValueError, r"s must have shape \(2,\), got shape \(2, 1\)"),
        ([1.0, math.nan], ValueError, "s must be finite"),
        ([1.0, -math.inf], ValueError, "s must be finite"),
        (["1", "2"], TypeError, "s must hold real numbers"),
        ("ab", TypeError, "s must hold real numbers"),
        ([1 + 0j, 2], TypeError, "s must hold real numbers .* complex"),
        ([True, False], TypeError, "s must hold real numbers .* bool"),
        ([1.0, None], TypeError, "s must hold real numbers .* object"),
        ([[1.0], [2.0, 3.0]], ValueError, r"s must be an array of shape \(2,\)"),
    ],
)
def test_as_finite_vector_names_the_problem(value, error, match):
    with pytest.raises(error, match=match):
        as_finite_vector(value, 2, "s")


def test_clip_action_takes_what_gymnasium_users_pass():
    low, high = np.array([-1.0]), np.array([1.0])
    np.testing.assert_array_equal(clip_action([3.0], low, high), [1.0])
    np.testing.assert_array_equal(clip_action(np.float64(0.5), low, high), [0.5])
    np.testing.assert_array_equal(clip_action(-2, low, high), [-1.0])
    with pytest.raises(ValueError, match="action must be finite"):
        clip_action([np.inf], low, high)
    with pytest.raises(ValueError, match=r"action must have shape \(1,\) or a single number"):
        clip_action([[0.5]], low, high)
    with pytest.raises(TypeError, match="action must hold real numbers"):
        clip_action(True, low, high)
    low2, high2 = np.array([-1.0, -1.0]), np.array([1.0, 1.0])
    with pytest.raises(ValueError, match=r"action must have shape \(2,\), got shape \(\)"):
        clip_action(0.5, low2, high2)  # a scalar is one action only in a one-dimensional box


def test_check_in_box_tolerates_float32_rounding_only():
    low, high = np.array([-0.1]), np.array([0.1])
    assert float(np.float32(0.1)) > 0.1  # a float32 action space's bound lies outside
    np.testing.assert_array_equal(check_in_box(np.float32([0.1]), low, high), [0.1])
    with pytest.raises(ValueError, match=r"outside its box .* index \[0\]"):
        check_in_box([0.1 + 10 * ACTION_TOLERANCE], low, high)


def test_check_int_is_strict():
    assert check_int(np.int64(3), "k", low=1) == 3 and type(check_int(np.int64(3), "k")) is int
    assert check_int(None, "cap", low=1, allow_none=True) is None
    for bad, error in [(2.7, TypeError), (2.0, TypeError), (True, TypeError), ("3", TypeError),
                       (None, TypeError), (np.float64(3), TypeError), (0, ValueError)]:
        with pytest.raises(error) as info:
            check_int(bad, "k", low=1)
        assert str(info.value) == f"k must be an integer >= 1, got {bad!r} ({type(bad).__name__})"
    with pytest.raises(ValueError, match=r"n must be an integer in \[0, 5\], got 6 \(int\)"):
        check_int(6, "n", low=0, high=5)
    with pytest.raises(TypeError, match=r"cap must be None or an integer >= 1, got 10.9"):
        check_int(10.9, "cap", low=1, allow_none=True)


def test_check_real_is_strict():
    assert check_real(np.float32(0.5), "alpha") == 0.5
    assert type(check_real(np.int64(2), "alpha")) is float
    for bad, error in [("0.5", TypeError), ([0.5], TypeError), (True, TypeError),
                       (None, TypeError), (math.nan, ValueError), (math.inf, ValueError),
                       (10**400, ValueError)]:
        with pytest.raises(error, match=r"^alpha must be a finite real number, got "):
            check_real(bad, "alpha")
    with pytest.raises(ValueError, match=r"gamma must be a finite real number in \[0, 1\]"):
        check_real(1.5, "gamma", low=0.0, high=1.0)
    with pytest.raises(ValueError, match=r"a must be a finite real number < 0, got 0.0"):
        check_real(0.0, "a", high=0.0, high_open=True)
    assert check_real(None, "plan_alpha", allow_none=True) is None


def test_check_positive_discount_range():
    assert check_positive(0, "noise", allow_zero=True) == 0.0
    for bad in (0, -1, math.nan, math.inf):
        with pytest.raises(ValueError, match="dt must be a finite real number > 0"):
            check_positive(bad, "dt")
    for bad in ("2", None, "x"):
        with pytest.raises(TypeError, match="dt must be a finite real number > 0"):
            check_positive(bad, "dt")
    assert check_discount(1) == 1.0
    for bad in (0, 1.01, math.nan):
        with pytest.raises(ValueError, match=r"gamma must be a finite real number in \(0, 1\]"):
            check_discount(bad)
    assert check_range((1, np.float32(2)), "r") == (1.0, 2.0)
    for bad in ((2, 1), (0, 1), (1, math.inf)):
        with pytest.raises(ValueError, match="r must be a range"):
            check_range(bad, "r")
    for bad in (5, (1, 2, 3), ("1", 2), "12"):
        with pytest.raises(TypeError, match="r must be a range"):
            check_range(bad, "r")


def test_check_bool_takes_only_bools():
    assert check_bool(np.bool_(True), "flag") is True
    for bad in ("yes", 1, 0, None, 1.0):
        with pytest.raises(TypeError, match=r"flag must be a bool \(True or False\), got "):
            check_bool(bad, "flag")


def test_check_choice():
    assert check_choice("kr", "smoother", ("kr", "lwr")) == "kr"
    assert check_choice(None, "render_mode", (None, "rgb_array")) is None
    for bad in ("nn", 3, ["kr"], np.array(["kr", "lwr"])):
        with pytest.raises(ValueError, match="smoother must be one of 'kr', 'lwr', got "):
            check_choice(bad, "smoother", ("kr", "lwr"))
    with pytest.raises(ValueError, match="mode must be one of 1, 2, got True"):
        check_choice(True, "mode", (1, 2))  # True == 1, but it is not the choice 1


def test_check_seed():
    assert check_seed(None) is None
    assert check_seed(np.uint32(7)) == 7
    for bad, error in [("abc", TypeError), (2.7, TypeError), (True, TypeError),
                       ([1], TypeError), (-1, ValueError)]:
        with pytest.raises(error, match=r"^seed must be None or an integer >= 0, got "):
            check_seed(bad)
