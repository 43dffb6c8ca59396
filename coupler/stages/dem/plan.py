"""The DEM worker's plan: everything the run needs, computed in the parent from the case.

:func:`coupler.stages.dem.inputs.prepare_stage` writes the inputs and returns a
:class:`DemPlan`; the worker (a child process, or every rank under ``mpirun``) gets
it pickled.  Frozen and typed, so a misspelt field fails at once and the worker
cannot change what the parent planned.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from coupler.case.config import Case

__all__ = ["DemPlan", "SpinupPlan"]


@dataclass(frozen=True)
class SpinupPlan:
    """When recording starts, in steps (all on drag-refresh steps).

    Attributes:
        mode: ``fixed`` (``dem.spinup_s`` seconds) or ``auto`` (the steady-state test).
        min_steps: Earliest step the auto test may end the spin-up on.
        max_steps: The fixed spin-up, or the cap of the auto one.
    """

    mode: str
    min_steps: int
    max_steps: int


@dataclass(frozen=True)
class DemPlan:
    """The inputs of one DEM run (paths are strings: the plan crosses process boundaries).

    Attributes:
        case: The validated case.
        out_dir: The stage's output directory.
        flow_dir: The finished flow stage (``field.npz``).
        first_input: The LIGGGHTS input to start from (new run or restart), in ``out_dir``.
        checkpoint: The recorder state to resume from, or ``None`` for a new run.
        dt: Time step (s).
        duration_steps: Steps of the recording window.
        spinup: The spin-up before it.
        feed_per_s: Grains fed per second.
        prefill_count: Grains placed along the channel at t = 0 (or from the state file).
        initial_state: ``dem.initial_state_file``: the grains' velocities at t = 0.
        turbulence: Add a fluctuation (random-walk or well-mixed) to the fluid velocity.
        wet: Correct each rebound to its Stokes number (``dem.restitution = "stokes"``).
        prefill_speed_m_s: Speed of the prefilled grains.
        sample_steps: Impact sampling interval K (steps).
        coupling_steps: Drag refresh interval (steps, a multiple of K).
        stats_steps: Snapshot interval (steps).
        checkpoint_steps: Checkpoint interval (steps, on drag refreshes).
        grain_mass: Mass of one grain (kg).
        drag_factor: ``0.5 rho_w C_D A2 d^2``: ``Ksl = factor |u - v|`` (times
            :func:`~coupler.stages.dem.inputs.free_motion_share` with added mass).
        g_eff: Gravity reduced by buoyancy (m/s^2; times the same share with added mass).
        stl: Mesh index of the wall fix -> its STL in ``out_dir/mesh``.
        fine_bed: The geometry's bed STL when the DEM runs on the coarse one, else ``None``.
        cells_across: Quads across the geometry's bed.
        contact: The contact constants (:meth:`coupler.case.contact.ContactSet.as_dict`).
        lid_height_m: Height of the bottom-section lid above the bed (m).
        massrate_kg_s: Feed mass rate.
        insert_every: Steps between insertions.
        grains_per_insertion: Grains per insertion.
        progress_every_s: Wall-clock seconds between progress reports.
        lift_factor: ``0.5 rho_w C_L pi d^2 / 4`` of the shear lift (``dem.lift``; times
            the same share with added mass), or ``None`` without lift.
        rough_bed: Rebound each bed contact from a tilted normal (``dem.bed_roughness``).
        track_stride: ``tracks.csv`` for the grains whose id is a multiple of it (0: none).
        track_steps: Row interval of a tracked grain off the bed (steps, a multiple of K).
    """

    case: Case
    out_dir: str
    flow_dir: str
    first_input: str
    checkpoint: str | None
    dt: float
    duration_steps: int
    spinup: SpinupPlan
    feed_per_s: float
    prefill_count: int
    initial_state: str | None
    turbulence: bool
    wet: bool
    prefill_speed_m_s: float
    sample_steps: int
    coupling_steps: int
    stats_steps: int
    checkpoint_steps: int
    grain_mass: float
    drag_factor: float
    g_eff: float
    stl: dict[int, str]
    fine_bed: str | None
    cells_across: int
    contact: dict[str, Any]
    lid_height_m: float
    massrate_kg_s: float
    insert_every: int
    grains_per_insertion: int
    progress_every_s: float
    lift_factor: float | None = None
    rough_bed: bool = False
    track_stride: int = 0
    track_steps: int = 0
