"""Verification checks against analytic solutions, run with the real solvers.

Each check module (``coupler.verification.flow_checks``, ``coupler.verification.dem_checks``,
...; a flow model names its own when it registers) exposes
``CHECKS: dict[str, Check]``; a check takes a dict of physical overrides
(``--set key=value``, values already parsed to float) and returns a
:class:`VerifyResult`.  Unknown override keys raise :class:`ValueError` naming
the allowed keys.
"""

from __future__ import annotations

import importlib
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

__all__ = ["Check", "Quantity", "VerifyResult", "all_checks", "check_modules", "quantity",
           "resolve_inputs"]

# Each flow model names its check module when it registers (coupler.stages.flow.registry);
# the checks of what the models share follow.
SHARED_CHECK_MODULES = (
    "coupler.verification.sampler_checks",
    "coupler.verification.dem_checks",
    "coupler.verification.turbulence_checks",
    "coupler.verification.wet_checks",
    "coupler.verification.saltation_checks",
)


@dataclass(frozen=True)
class Quantity:
    """One measured quantity and its reference value."""

    name: str
    measured: float
    expected: float
    rel_error: float
    tolerance: float

    @property
    def passed(self) -> bool:
        return math.isfinite(self.rel_error) and self.rel_error <= self.tolerance

    def as_dict(self) -> dict[str, Any]:
        return {"name": self.name, "measured": self.measured, "expected": self.expected,
                "rel_error": self.rel_error, "tolerance": self.tolerance}


def resolve_inputs(overrides: Mapping[str, float],
                   defaults: Mapping[str, float]) -> dict[str, float]:
    """A check's inputs: ``defaults`` with the ``--set`` overrides applied, as floats.

    Raises:
        ValueError: An override is not one of ``defaults`` (the message names them).
    """
    unknown = set(overrides) - set(defaults)
    if unknown:
        raise ValueError(f"unknown inputs {sorted(unknown)} (allowed: {sorted(defaults)})")
    return {**defaults, **{k: float(v) for k, v in overrides.items()}}


def quantity(name: str, measured: float, expected: float, tolerance: float,
             scale: float | None = None) -> Quantity:
    """Build a :class:`Quantity`; ``scale`` replaces |expected| as the denominator."""
    denom = abs(expected) if scale is None else abs(scale)
    err = abs(measured - expected) / denom if denom > 0 else abs(measured - expected)
    return Quantity(name, float(measured), float(expected), float(err), float(tolerance))


@dataclass(frozen=True)
class VerifyResult:
    """The outcome of one check (the JSON contract of ``coupler verify``)."""

    check: str
    quantities: list[Quantity]
    wall_s: float
    inputs: dict[str, float] = field(default_factory=dict)

    @property
    def passed(self) -> bool:
        return bool(self.quantities) and all(q.passed for q in self.quantities)

    def as_dict(self) -> dict[str, Any]:
        return {"check": self.check, "quantities": [q.as_dict() for q in self.quantities],
                "passed": self.passed, "wall_s": self.wall_s, "inputs": self.inputs}


Check = Callable[[dict[str, float]], VerifyResult]


def check_modules() -> tuple[str, ...]:
    """The check modules: each registered flow model's, then the shared ones."""
    from coupler.stages.flow import MODELS

    return (*(m.checks for m in MODELS.values() if m.checks), *SHARED_CHECK_MODULES)


def all_checks() -> dict[str, Check]:
    """Every registered check, by name."""
    out: dict[str, Check] = {}
    for name in check_modules():
        out.update(importlib.import_module(name).CHECKS)
    return out
