"""`coupler verify bend-secondary-flow`: the closures' closed forms, and the check on the
real 3-D solver."""

from __future__ import annotations

import math

import pytest

from coupler.adapters import gmsh as gmsh_adapter
from coupler.adapters import openfoam
from coupler.case.hydraulics import uniform_flow
from coupler.verification.rans3d_checks import CHECKS, closure_deviations, straight_case

KAPPA = 0.4


def test_closure_deviations_are_the_closed_forms() -> None:
    case = straight_case({})
    hyd = uniform_flow(case)
    cf, h, radius = hyd.cf_bed, hyd.depth_m, 0.5
    got = closure_deviations(case, radius)
    bed = 1.0 - 2.0 * math.sqrt(cf) / KAPPA                        # eq 9's g(0)
    a = 2.0 / KAPPA**2 * (1.0 - 0.5 * math.sqrt(cf) / KAPPA)      # de Vriend
    assert got["spiral-lag"] == pytest.approx(math.degrees(math.atan(a * h / radius)),
                                              rel=1e-9)
    beta = cf**-0.275 * math.sqrt(h / radius)
    f = 1.0 - math.exp(-1.0 / (beta * (beta + 0.25)))
    assert got["spiral-lag-saturated"] == pytest.approx(
        math.degrees(math.atan(f * a * h / radius)), rel=1e-9)
    # Zero flux: u_nb = (phi - 2/kappa) h u* (8/(5 kappa^2) - 16/(35 kappa^3 phi)) / r.
    phi = 1.0 / math.sqrt(cf)
    b = 8.0 / (5.0 * KAPPA**2) - 16.0 / (35.0 * KAPPA**3 * phi)
    un_over_u = (phi - 2.0 / KAPPA) * h * math.sqrt(cf) * b / radius
    assert got["zero-flux"] == pytest.approx(math.degrees(math.atan(un_over_u / bed)),
                                             rel=1e-9)


@pytest.mark.parametrize(("key", "value"), [("radius_over_width", 2.0), ("angle_deg", 10.0)])
def test_bad_bend_inputs_are_refused(key: str, value: float) -> None:
    with pytest.raises(ValueError, match=key):
        CHECKS["bend-secondary-flow"]({key: value})


@pytest.mark.openfoam
@pytest.mark.gmsh
def test_the_3d_bend_deviates_inwards_within_the_published_range() -> None:
    if not (openfoam.available() and gmsh_adapter.GMSH_AVAILABLE):
        pytest.skip("OpenFOAM or gmsh missing")
    res = CHECKS["bend-secondary-flow"]({"layers": 15})
    q = {x.name.split(" ")[0]: x for x in res.quantities}
    delta = q["bed_deviation_mid_bend_3d_deg"].measured
    # Inwards (to the left in a left bend), between Engelund's 7 h/r and de Vriend's.
    assert delta > 0
    lo, hi = res.inputs["closed_form_engelund_deg"], res.inputs["closed_form_de-vriend_deg"]
    assert 0.9 * lo < delta < 1.1 * hi
    assert res.passed, res.as_dict()
