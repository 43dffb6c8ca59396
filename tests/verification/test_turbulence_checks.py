"""``coupler verify well-mixed``: passes with Thomson's drift, fails without it."""

from __future__ import annotations

import pytest

from coupler.verification.registry import all_checks
from coupler.verification.turbulence_checks import TOLERANCE, well_mixed_check


def test_registered() -> None:
    assert "well-mixed" in all_checks()


def test_passes_with_the_drift() -> None:
    res = well_mixed_check({})
    assert res.passed, [q.as_dict() for q in res.quantities if not q.passed]
    noise = next(q for q in res.quantities if q.name == "binomial_noise_4sd")
    assert noise.measured <= TOLERANCE
    assert res.inputs["duration_s"] == pytest.approx(20 * res.inputs["tl_mean_s"])


def test_fails_without_the_drift() -> None:
    # Fewer tracers suffice: the pile-up at the walls is some 10 times the tolerance.
    res = well_mixed_check({"tracers": 2e4}, drift=False)
    assert not res.passed
    worst = max(q.rel_error for q in res.quantities if q.name.startswith("concentration_"))
    assert worst > 4 * TOLERANCE


def test_unknown_input_is_refused() -> None:
    with pytest.raises(ValueError, match="allowed"):
        well_mixed_check({"bogus": 1.0})
