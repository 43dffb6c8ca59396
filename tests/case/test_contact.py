"""Contact physics against independent computations (ODE integration, Hertz theory)."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from coupler.case import contact
from coupler.case.config import Case, CaseError

CASE = Path(__file__).resolve().parents[2] / "cases" / "mishra2016.toml"


@pytest.fixture(scope="module")
def case(default_case: Case) -> Case:
    return default_case


def _with_dem(case: Case, **kw: object) -> Case:
    return case.replace(dem=dataclasses.replace(case.dem, **kw))


def _integrate_impact(m: float, k: float, gamma: float, v0: float) -> tuple[float, float, float]:
    """Restitution, contact time and peak overlap of ``m x'' = -k x - gamma x'``, numerically."""

    def rhs(_t: float, y: np.ndarray) -> list[float]:
        return [y[1], -(k * y[0] + gamma * y[1]) / m]

    def leave(_t: float, y: np.ndarray) -> float:
        return y[0]

    leave.terminal = True  # type: ignore[attr-defined]
    leave.direction = -1  # type: ignore[attr-defined]

    def peak(_t: float, y: np.ndarray) -> float:
        return y[1]

    t_scale = math.sqrt(m / k)
    sol = solve_ivp(rhs, (0.0, 20 * t_scale), [0.0, v0], events=[leave, peak],
                    rtol=1e-12, atol=1e-14 * v0 * t_scale, method="DOP853")
    t_end = sol.t_events[0][0]
    v_end = sol.y_events[0][0][1]
    x_max = sol.y_events[1][0][0]
    return -v_end / v0, t_end, x_max


@pytest.mark.parametrize("e", [0.1, 0.5, 0.9])
def test_closed_forms_match_the_oscillator(case: Case, e: float) -> None:
    wall = dataclasses.replace(case.wall, restitution=e)
    # Dry contacts: the wet rebounds' contacts run at dem.dry_restitution instead.
    cs = contact.contact_parameters(_with_dem(case.replace(wall=wall), restitution="dry"))
    p = cs.grain_wall
    for v in (0.2, 0.5, 1.3):
        e_num, t_num, x_num = _integrate_impact(p.m_eff, p.k_n, p.gamma_n, v)
        assert e_num == pytest.approx(e, rel=1e-6)
        assert t_num == pytest.approx(p.T, rel=1e-6)
        assert x_num == pytest.approx(p.delta_max(v), rel=1e-6)
    assert p.restitution_check() == pytest.approx(e, rel=1e-12)
    # The tangential dashpot has the same damping ratio as the normal one (eq 23).
    assert p.gamma_t / math.sqrt(p.m_eff * p.k_t) == pytest.approx(
        p.gamma_n / math.sqrt(p.m_eff * p.k_n), rel=1e-12)


def _hertz_peak_overlap(m: float, r: float, y: float, v0: float) -> float:
    """Peak overlap of an undamped Hertz impact, F = 4/3 Y sqrt(R) x^1.5, by integration."""
    c = 4.0 / 3.0 * y * math.sqrt(r)

    def rhs(_t: float, s: np.ndarray) -> list[float]:
        return [s[1], -c * max(s[0], 0.0) ** 1.5 / m]

    def peak(_t: float, s: np.ndarray) -> float:
        return s[1]

    peak.terminal = True  # type: ignore[attr-defined]
    x_est = (m * v0 * v0 / c) ** 0.4
    sol = solve_ivp(rhs, (0.0, 100 * x_est / v0), [0.0, v0], events=peak,
                    rtol=1e-12, atol=1e-16 * x_est, method="DOP853")
    return float(sol.y_events[0][0][0])


def test_kn_is_the_hertz_equivalent_spring(case: Case) -> None:
    """Same peak overlap as Hertz at v0: k_n = m' v0^2 / delta_Hertz^2."""
    cs = contact.contact_parameters(case)
    for p in (cs.grain_grain, cs.grain_wall):
        x_h = _hertz_peak_overlap(p.m_eff, p.r_eff, p.y_eff, p.v0)
        assert p.k_n == pytest.approx(p.m_eff * p.v0**2 / x_h**2, rel=1e-6)
        # And the linear spring indeed reaches that overlap when undamped.
        assert p.v0 * math.sqrt(p.m_eff / p.k_n) == pytest.approx(x_h, rel=1e-6)
        # The closed form of PAPER-NOTES: 1.053 (v0 m'^1/2 R' Y'^2)^(2/5).
        alt = 1.053 * (p.v0 * math.sqrt(p.m_eff) * p.r_eff * p.y_eff**2) ** 0.4
        assert p.k_n == pytest.approx(alt, rel=1e-3)


def test_paper_notes_numbers_quartz_on_mortar(case: Case) -> None:
    """0.74 mm quartz (70 GPa) on mortar at 0.5 m/s: eq 17 as printed ~25 N/m."""
    real = _with_dem(case, grain_youngs_modulus_pa=None, impact_velocity_m_s=0.5)
    p = contact.contact_parameters(real).grain_wall
    m = 2650.0 * math.pi / 6.0 * 0.74e-3**3
    assert p.m_eff == pytest.approx(m, rel=1e-12)
    assert p.r_eff == pytest.approx(0.37e-3, rel=1e-12)
    y = 1.0 / ((1 - 0.17**2) / 7e10 + (1 - 0.2**2) / 2e10)
    assert p.y_eff == pytest.approx(y, rel=1e-12)
    printed = 1.053 * (0.5 * math.sqrt(m) * 0.37e-3 * y) ** 0.4
    assert printed == pytest.approx(25.0, rel=0.1)
    # Both materials in Y' (eq 20) give 2.8e5 N/m; the notes' "about 3.5e5"
    # is the same rule with the mortar alone (a rigid grain).
    assert p.k_n == pytest.approx(2.79e5, rel=0.01)
    y_mortar = 2e10 / (1 - 0.2**2)
    assert contact.hertz_equivalent_stiffness(m, 0.37e-3, y_mortar, 0.5) == pytest.approx(
        3.5e5, rel=0.03)
    assert p.k_n / printed > 1e4


def test_mindlin_ratio_reduces_to_eq21() -> None:
    for nu in (0.0, 0.17, 0.3, 0.45):
        eq21 = (1 - nu) / (1 - 0.5 * nu)
        assert contact.mindlin_ratio(3e9, nu, 3e9, nu) == pytest.approx(eq21, rel=1e-12)
        # A rigid wall leaves the grain's own ratio.
        assert contact.mindlin_ratio(3e9, nu, None) == pytest.approx(eq21, rel=1e-12)
        assert contact.mindlin_ratio(3e9, nu, 1e18, 0.2) == pytest.approx(eq21, rel=1e-6)
    # Two materials: between the two single-material ratios.
    lo, hi = sorted(((1 - nu) / (1 - 0.5 * nu)) for nu in (0.1, 0.4))
    assert lo < contact.mindlin_ratio(5e9, 0.1, 5e9, 0.4) < hi


def test_pairs_use_the_effective_mass_and_radius(case: Case) -> None:
    cs = contact.contact_parameters(case)
    m = contact.grain_mass(case.grain.diameter_m, case.grain.density_kg_m3)
    assert cs.grain_grain.m_eff == pytest.approx(m / 2)
    assert cs.grain_grain.r_eff == pytest.approx(case.grain.diameter_m / 4)
    assert cs.grain_wall.m_eff == pytest.approx(m)
    assert cs.grain_wall.r_eff == pytest.approx(case.grain.diameter_m / 2)
    eg = case.dem.grain_youngs_modulus_pa
    assert eg is not None
    nu = case.grain.poisson
    assert cs.grain_grain.y_eff == pytest.approx(eg / (2 * (1 - nu * nu)))
    assert cs.grain_youngs_modulus_pa == eg
    real = contact.contact_parameters(_with_dem(case, grain_youngs_modulus_pa=None))
    assert real.grain_youngs_modulus_pa == case.grain.youngs_modulus_pa
    assert real.contact_time < cs.contact_time
    assert cs.contact_time == min(cs.grain_grain.T, cs.grain_wall.T)
    assert cs.dt == pytest.approx(case.dem.dt_over_contact_time * cs.contact_time)
    assert cs.as_dict()["grain_wall"]["k_n"] == cs.grain_wall.k_n


def test_elastic_limit() -> None:
    p = contact.make_pair(m_eff=1e-6, r_eff=1e-3, e1=1e8, nu1=0.2, e2=None, nu2=0.0,
                          restitution=1.0, friction=0.3, v0=1.0)
    assert p.gamma_n == 0.0 and p.gamma_t == 0.0
    assert math.isclose(p.T, math.pi * math.sqrt(p.m_eff / p.k_n), rel_tol=1e-12)
    assert p.delta_max(2.0) == pytest.approx(2.0 * math.sqrt(p.m_eff / p.k_n))
    with pytest.raises(ValueError, match="restitution"):
        contact.beta_from_restitution(0.0)


def test_time_step_refused_beyond_t_over_10(case: Case) -> None:
    with pytest.raises(contact.TimeStepError) as info:
        contact.contact_parameters(_with_dem(case, dt_over_contact_time=0.2))
    err = info.value
    assert isinstance(err, CaseError) and isinstance(err, ValueError)
    t = contact.contact_parameters(case).contact_time
    assert err.contact_time == pytest.approx(t)
    assert err.bound == pytest.approx(t / 10)
    text = str(err)
    assert f"T = {t:.4g} s" in text and f"T/10 = {t / 10:.4g} s" in text
    assert "dem.allow_large_dt" in text and text.startswith("dem.dt_over_contact_time")
    # An explicit dt is checked the same way ...
    with pytest.raises(contact.TimeStepError, match=r"dem\.dt_s"):
        contact.contact_parameters(_with_dem(case, dt_s=0.11 * t))
    # ... passes at the limit, and the study override lets a large one through.
    assert contact.contact_parameters(_with_dem(case, dt_s=0.1 * t)).dt == 0.1 * t
    ok = contact.contact_parameters(_with_dem(case, dt_over_contact_time=0.2, allow_large_dt=True))
    assert ok.dt == pytest.approx(0.2 * t)
