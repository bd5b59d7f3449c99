"""Bad inputs of the paired statistics (curio.experiments._stats) are refused by name."""

from __future__ import annotations

import pytest
import torch

from curio.experiments import geometric_ratio, paired
from curio.experiments._stats import ratio_interval


@pytest.mark.parametrize("fn", [paired, geometric_ratio])
@pytest.mark.parametrize("value, error, match", [
    (["1", "2"], TypeError, "reference must hold real numbers .*got the item '1'"),
    (1.0, TypeError, "reference must be a sequence of real numbers .*got float"),
    (None, TypeError, "reference must be a sequence of real numbers .*got NoneType"),
    ("12", TypeError, "reference must be a sequence of real numbers .*got str"),
    ({"a": 1.0, "b": 2.0}, TypeError, "reference must be a sequence .*got dict"),
    (torch.ones(2, 2), ValueError, r"reference must be 1-D .*shape \(2, 2\)"),
    ([[1.0, 2.0], [3.0, 4.0]], TypeError, "reference must hold real numbers"),
    ([True, True], TypeError, "reference must hold real numbers .*got the item True"),
    ([1 + 1j, 2.0], TypeError, "reference must hold real numbers"),
])
def test_values_that_are_not_one_number_per_seed_are_refused(fn, value, error, match):
    with pytest.raises(error, match=match):
        fn(value, [1.0, 2.0], resamples=10)


@pytest.mark.parametrize("fn", [paired, geometric_ratio, ratio_interval])
def test_a_seed_that_is_not_an_int_and_too_many_resamples_are_refused(fn):
    for seed in ("x", 1.5, None, True):
        with pytest.raises(TypeError, match="seed must be an int"):
            fn([1.0, 2.0], [2.0, 3.0], resamples=10, seed=seed)
    with pytest.raises(ValueError, match="seed must be an int in"):
        fn([1.0, 2.0], [2.0, 3.0], resamples=10, seed=2**70)
    with pytest.raises(ValueError, match=r"resamples must be an int >= 1 and <= 10000000"):
        fn([1.0, 2.0], [2.0, 3.0], resamples=10**12)


def test_lower_is_better_must_be_a_bool():
    with pytest.raises(TypeError, match="lower_is_better must be a bool, got 'no'"):
        paired([1.0, 2.0], [2.0, 3.0], resamples=10, lower_is_better="no")


def test_values_beyond_float_range_are_refused_not_overflowed():
    with pytest.raises(ValueError, match="reference and rival: .*overflows float64"):
        geometric_ratio([1e308, 1e308], [1e-308, 1e-308], resamples=10)
    with pytest.raises(ValueError, match="reference and rival: the .* is inf"):
        paired([1e308, 1e308], [1.0, 1.0], resamples=10)
    with pytest.raises(ValueError, match="reference must hold finite numbers within float range"):
        paired([2**2000, 1], [1.0, 1.0], resamples=10)


def test_valid_inputs_give_the_same_numbers_as_before():
    """A list, a tuple, a generator, a 1-D tensor and a numpy array of the same values: one result."""
    import numpy as np

    vals, other = [1.0, 1.0, 2.0, 1.0], [2.0, 2.0, 2.0, 8.0]
    want = geometric_ratio(vals, other, resamples=500)
    assert round(want["geometric_mean_ratio"], 4) == 0.4204 and want["median_ratio"] == 0.5  # the doctest's numbers
    for same in (tuple(vals), (v for v in vals), torch.tensor(vals), np.array(vals)):
        assert geometric_ratio(same, other, resamples=500) == want
    assert paired(vals, other, resamples=500, seed=-1)["n"] == 4  # a negative seed stays accepted


def test_a_non_finite_number_is_never_published(tmp_path):
    from curio.experiments import write_statistics

    stats = {"reference": "active", "seeds": [0], "scenario": "paper", "heldout": {}, "final": {}, "shares": {},
             "over_offline": {"method": "active", "ratio": float("inf"), "ci_low": 0.4, "ci_high": 0.5,
                              "numerator_lower": 1}}
    with pytest.raises(ValueError, match=r"statistics.json: \['over_offline'\]\['ratio'\] is inf, not a finite number"):
        write_statistics(stats, tmp_path)
    assert not (tmp_path / "statistics.json").exists() and not (tmp_path / "statistics.md").exists()
