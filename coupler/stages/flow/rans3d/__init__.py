"""Flow model ``rans3d`` (a plug-in of :mod:`coupler.stages.flow`).

3-D rigid-lid RANS (simpleFoam, k-omega SST), the lid at a depth iterated to the bed
slope or at the surface of the case's shallow-water solve (:mod:`.lid`).

The solver is :mod:`~coupler.stages.flow.rans3d.solver`; the case keys only this model
reads are :data:`coupler.case.flow_keys.RANS3D_KEYS`; its ``coupler verify`` checks
are :mod:`coupler.verification.rans3d_checks`.
"""

from coupler.case.flow_keys import RANS3D_KEYS
from coupler.stages.flow.rans3d.solver import run_rans3d
from coupler.stages.flow.registry import register_model

__all__ = ["run_rans3d"]

register_model("rans3d", run_rans3d, keys=RANS3D_KEYS,
               checks="coupler.verification.rans3d_checks")
