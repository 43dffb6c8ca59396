"""The case keys each flow model reads beyond the shared ``[flow]`` ones.

A flow model (a plug-in of :mod:`coupler.stages.flow`) declares its keys here, in the
case layer, so that loading a case never imports a solver.  The keys stay flat in the
case file (``[flow] courant = 0.5``, ``--set flow.courant=0.5``); their types and ranges
are the fields of :class:`coupler.case.schema.Flow` and :class:`~coupler.case.schema.Mesh`.
A case lists and accepts only its own model's keys (:mod:`coupler.case.config`).
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = [
    "DEPTH_AVERAGED_KEYS",
    "MODEL_KEYS",
    "RANS3D_KEYS",
    "SHALLOW_WATER_KEYS",
    "ModelKeys",
    "model_of_key",
]


@dataclass(frozen=True)
class ModelKeys:
    """The keys one flow model reads that no other model shares, by case section."""

    flow: tuple[str, ...] = ()
    mesh: tuple[str, ...] = ()

    def of(self, section: str) -> tuple[str, ...]:
        """This model's keys of ``section`` (none for a section it adds nothing to)."""
        return getattr(self, section, ()) if section in ("flow", "mesh") else ()

    def dotted(self) -> tuple[str, ...]:
        """``section.key`` of every key."""
        return (*(f"flow.{k}" for k in self.flow), *(f"mesh.{k}" for k in self.mesh))


# simpleFoam's iteration controls: the two rigid-lid models; the shallow-water
# transient has its own (max_simulated_s, steady_tolerance).
_SIMPLEFOAM = ("max_iterations", "tolerance")

# The shallow-water transient's controls: rans3d reads them too, for the solve that
# places its lid (``flow.lid_3d = "shallow-water"``).
_SHALLOW_WATER = ("max_simulated_s", "steady_tolerance", "courant", "tailwater_depth_m")

DEPTH_AVERAGED_KEYS = ModelKeys(flow=_SIMPLEFOAM)
RANS3D_KEYS = ModelKeys(
    flow=(*_SIMPLEFOAM, "ks_over_d", "depth_tolerance", "max_depth_iterations", "lid_3d",
          "banks_3d", "ks_3d", *_SHALLOW_WATER),
    mesh=("layers_3d",))
SHALLOW_WATER_KEYS = ModelKeys(flow=_SHALLOW_WATER)

MODEL_KEYS: dict[str, ModelKeys] = {
    "depth-averaged": DEPTH_AVERAGED_KEYS,
    "rans3d": RANS3D_KEYS,
    "shallow-water": SHALLOW_WATER_KEYS,
}
"""Flow model name (``flow.model``) -> the keys only it (and the models sharing them) reads."""


def model_of_key(section: str, key: str) -> tuple[str, ...]:
    """The models that read ``section.key``; empty for a key every model reads."""
    return tuple(m for m, keys in MODEL_KEYS.items() if key in keys.of(section))
