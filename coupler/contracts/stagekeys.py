"""The cache key of every stage: what a stage record (``RUN/<stage>/`` key) promises.

A stage's key hashes exactly the case keys it reads (:data:`STAGE_SECTIONS`, minus the
keys it cannot see), the templates it fills, its code version and the output ids of
its upstream stages, so a template edit or an upstream rerun makes it stale.  The key
depends on the case and the template files only: the run directory reads the stored
records (:class:`coupler.contracts.rundir.Run`), and the pipeline runs the stages
(:mod:`coupler.pipeline`, which re-exports these names).
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable, Iterable, Mapping
from typing import Any

from coupler.case.config import Case, case_to_dict, centerline_digest, file_digest, unused_keys
from coupler.case.flow_keys import SHALLOW_WATER_KEYS
from coupler.resources import templates_dir

__all__ = [
    "STAGES",
    "STAGE_CODE_VERSIONS",
    "STAGE_SECTIONS",
    "STAGE_TEMPLATES",
    "STAGE_UPSTREAM",
    "changed_inputs",
    "stage_hash",
    "stage_inputs",
    "stage_keys",
    "template_hash",
]

STAGE_UPSTREAM: dict[str, tuple[str, ...]] = {
    "geometry": (),
    "flow": ("geometry",),
    "dem": ("geometry", "flow"),
    "post": ("geometry", "flow", "dem"),
}
"""The stages in data order, each with the stages whose outputs it reads."""
STAGES = tuple(STAGE_UPSTREAM)


def _no_templates(case: Case) -> tuple[str, ...]:
    return ()


def _flow_templates(case: Case) -> tuple[str, ...]:
    # rans3d under a shallow-water lid runs that model first (coupler.stages.flow.rans3d.lid).
    lid = (("openfoam/shallow-water",)
           if case.flow.model == "rans3d" and case.flow.lid_3d == "shallow-water" else ())
    return ("openfoam/common", f"openfoam/{case.flow.model}", *lid)


def _dem_templates(case: Case) -> tuple[str, ...]:
    wet = ("wet",) if case.dem.restitution == "stokes" else ()
    return tuple(f"liggghts/flume_{part}.in"
                 for part in ("box", "model", "mpi", "restart", "turbulence", *wet))


STAGE_TEMPLATES: dict[str, Callable[[Case], tuple[str, ...]]] = {
    "geometry": _no_templates,
    "flow": _flow_templates,
    "dem": _dem_templates,
    "post": _no_templates,
}
"""The template files and directories (under ``templates/``) each stage fills."""

# Which inputs each stage reads: whole sections, minus keys it cannot see. A stage's
# cache key hashes exactly these, so e.g. an erosion-only change reruns only post.
STAGE_SECTIONS: dict[str, tuple[str, ...]] = {
    "geometry": ("channel", "mesh", "flow"),
    "flow": ("channel", "mesh", "water", "flow"),
    "dem": ("channel", "mesh", "water", "flow", "grain", "wall", "dem"),
    "post": ("channel", "grain", "wall", "water", "dem", "erosion"),
}
# Keys that belong to the particles, not the flow solution (they live in [flow]
# because the paper states them with the flow model).
_PARTICLE_FLOW_KEYS = ("drag_coefficient", "shape_factor_a2", "critical_shields",
                       "secondary_flow", "near_bed_profile")
# Keys added after runs were made, left out of the cache keys while they hold the value
# that reproduces the older code's results, so that those runs stay done.
_NEW_KEY_DEFAULTS: dict[str, dict[str, Any]] = {"flow": {"near_bed_profile": "eq9",
                                                          "lid_3d": "solved-depth",
                                                          "banks_3d": "no-slip",
                                                          "ks_3d": "grain"},
                                                 "mesh": {"wall_max_spacing_m": 0.02},
                                                 "dem": {"restitution": "dry", "lift": "none",
                                                         "bed_roughness": "flat",
                                                         "track_stride": 0,
                                                         "bed_rebound": "no-spin",
                                                         "bump_normals": "area",
                                                         "added_mass_coefficient": 0.0}}
_EROSION_WALL_KEYS = ("brinell_hardness", "density_kg_m3", "tensile_strength_pa")
# Channel keys that only a file planform reads: left out of the sine cache keys so that
# runs made before they existed stay done.
_FILE_PLANFORM_KEYS = ("planform", "centerline_file", "centerline_smoothing_m")
_GEOMETRY_FLOW_KEYS = ("model", "discharge_m3_s", "manning_n", "cf", "gravity_m_s2",
                       "sidewall_friction")


def stage_inputs(case: Case, stage: str) -> dict[str, dict[str, Any]]:
    """The slice of the case a stage reads (what its cache key hashes)."""
    data = case_to_dict(case)
    out = {s: dict(data[s]) for s in STAGE_SECTIONS[stage]}
    unused = set(unused_keys(case))
    for sec, values in out.items():
        for k in list(values):
            if f"{sec}.{k}" in unused:
                del values[k]
    if "channel" in out:
        if case.channel.planform == "file":
            # The path may move (into the run directory); its content is what counts.
            out["channel"].pop("centerline_file", None)
            out["channel"]["centerline_sha256"] = centerline_digest(case.channel)
        else:
            for k in _FILE_PLANFORM_KEYS:
                out["channel"].pop(k, None)
    if "dem" in out and out["dem"].get("restitution", "dry") == "dry":
        # Dry contacts never read it: runs made before the key existed stay done.
        out["dem"].pop("dry_restitution", None)
    if "dem" in out:
        # Keys that only their switch reads: runs made before they existed stay done.
        for switch, off, dependent in (("lift", "none", "lift_coefficient"),
                                       ("bed_roughness", "flat", "bed_roughness_m"),
                                       ("bed_roughness", "flat", "bed_rebound"),
                                       ("bed_roughness", "flat", "bump_normals"),
                                       ("track_stride", 0, "track_interval_s")):
            if out["dem"].get(switch, off) == off:
                out["dem"].pop(dependent, None)
    if "flow" in out and case.flow.model == "rans3d":
        # rans3d reads the shallow-water controls only to place its lid there, and
        # ks_over_d only for the grain roughness: runs made before stay done.
        if case.flow.lid_3d == "solved-depth":
            for k in SHALLOW_WATER_KEYS.flow:
                out["flow"].pop(k, None)
        if case.flow.ks_3d != "grain":
            out["flow"].pop("ks_over_d", None)
    if "dem" in out and "initial_state_file" in out["dem"]:
        # As the centerline file: its content counts, not where it lies.
        out["dem"]["initial_state_sha256"] = file_digest(out["dem"].pop("initial_state_file"))
    for sec, defaults in _NEW_KEY_DEFAULTS.items():
        if sec in out:
            for k, v in defaults.items():
                if out[sec].get(k, v) == v:
                    out[sec].pop(k, None)
    if "mesh" in out and "wall_sag_over_d" not in out["mesh"]:
        # Without the sag rule the walls keep the flow's stations: the cap reads nothing.
        out["mesh"].pop("wall_max_spacing_m", None)
    if stage in ("geometry", "flow"):
        for k in _PARTICLE_FLOW_KEYS:
            out["flow"].pop(k, None)
    if stage == "dem":
        # Fixed walls: their density and hardness matter only to the erosion model.
        for k in _EROSION_WALL_KEYS:
            out["wall"].pop(k, None)
    if stage == "geometry":
        out["flow"] = {k: v for k, v in out["flow"].items() if k in _GEOMETRY_FLOW_KEYS}
    return out


MODEL_SAMPLER_VERSIONS: dict[str, int] = {"rans3d": 1}
"""Raised when the velocity the DEM samples from one flow model changes, so that only
that model's DEM stages count as stale (rans3d 1: the wall laws below the first cell
centre instead of the first cell's value held down to the walls)."""

STAGE_CODE_VERSIONS: dict[str, int] = {"dem": 3, "post": 3}
"""Raised when a stage's code gives different results for the same inputs, so that
finished stages of older code count as stale (dem 2: seed windows, coarse bed;
dem 3: 2 cm neighbour bins, which reorder the contact sums; post 1: T_s is the
recording window, bins no grain reached are NaN, the claims table; post 2: the
trend of the bend peaks; post 3: verdicts judged against practical margins, with
"negligible", the outer bank of the local bend and the peak offset after the apex)."""


def template_hash(case: Case, stage: str) -> str:
    """SHA-256 of the template files a stage fills (paths and contents), "" for none."""
    root = templates_dir()
    h = hashlib.sha256()
    for rel in STAGE_TEMPLATES[stage](case):
        base = root / rel
        files = sorted(p for p in base.rglob("*") if p.is_file()) if base.is_dir() else [base]
        for f in files:
            h.update(str(f.relative_to(root)).encode() + b"\0" + f.read_bytes() + b"\0")
    return h.hexdigest() if STAGE_TEMPLATES[stage](case) else ""


def stage_hash(case: Case, stage: str, upstream: Iterable[str] = ()) -> str:
    """SHA-256 of exactly the inputs a stage reads, the templates it fills, its code
    version and its upstream stages' output ids."""
    doc: dict[str, Any] = {"stage": stage, "inputs": stage_inputs(case, stage),
                           "upstream": list(upstream)}
    templates = template_hash(case, stage)
    if templates:
        doc["templates"] = templates
    if stage in STAGE_CODE_VERSIONS:
        doc["code"] = STAGE_CODE_VERSIONS[stage]
    model_code = MODEL_SAMPLER_VERSIONS.get(case.flow.model)
    if stage == "dem" and model_code is not None:
        doc["sampler"] = model_code
    blob = json.dumps(doc, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()


def stage_keys(case: Case,
               records: Mapping[str, Mapping[str, Any] | None] | None = None) -> dict[str, str]:
    """Current cache key of every stage.

    A stage's key hashes its slice of the case and the output ids of its upstream
    stages, so rerunning an upstream stage makes everything downstream stale.
    Upstream stages that are not done contribute a placeholder of their own key.

    Args:
        case: The run's case.
        records: The stored record of each finished stage (``None`` or absent: none).
    """
    records = records or {}
    keys: dict[str, str] = {}
    for st in STAGES:
        ups = []
        for u in STAGE_UPSTREAM[st]:
            info = records.get(u)
            if info is not None and info.get("key") == keys[u] and "output_id" in info:
                ups.append(info["output_id"])
            else:
                ups.append(f"pending:{keys[u]}")
        keys[st] = stage_hash(case, st, ups)
    return keys


def _as_stored(inputs: Mapping[str, Any]) -> dict[str, Any]:
    """``inputs`` as a stored stage record gives them back (tuples as lists)."""
    return json.loads(json.dumps(inputs, default=str))


def changed_inputs(old: Mapping[str, Any], new: Mapping[str, Any]) -> list[str]:
    """The case keys whose values differ between two :func:`stage_inputs` slices.

    Returns:
        One ``"section.key: old -> new"`` per changed key, sorted.
    """
    # A stored record holds lists where the live case has tuples: not a change.
    old, new = _as_stored(old), _as_stored(new)
    changed = []
    for sec in sorted(set(old) | set(new)):
        a, b = old.get(sec, {}), new.get(sec, {})
        for k in sorted(set(a) | set(b)):
            if a.get(k) != b.get(k):
                changed.append(f"{sec}.{k}: {a.get(k)!r} -> {b.get(k)!r}")
    return changed
