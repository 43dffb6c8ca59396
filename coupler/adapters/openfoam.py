"""Adapter for OpenFOAM v1912 (Debian build): the only module that runs its utilities.

Every utility runs as an argv list with ``cwd`` set to the case directory, its output
streamed to ``case_dir/log.<utility>`` and, for solvers, parsed line by line into
residuals that feed a progress callback and the divergence guards.  Failures raise
:class:`coupler.errors.FlowError` (or :class:`coupler.errors.MeshError` for mesh
utilities) carrying the log tail.

The environment comes from sourcing the Debian ``etc/bashrc`` once; the package's
``foamEtcFile`` is missing, so ``WM_PROJECT_DIR`` must be set by hand or every
utility stops with "Could not find mandatory etc entry 'controlDict'"
(``../shared/reference/SOLVER-NOTES.md``).
"""

from __future__ import annotations

import functools
import logging
import math
import os
import re
import shutil
import signal
import subprocess
import time
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from coupler.adapters import templates
from coupler.errors import FlowError, MeshError, SolverError
from coupler.errors import tail as tail_text
from coupler.progress import Progress, ProgressCallback
from coupler.resources import templates_dir

__all__ = [
    "DEFAULT_2D_PATCH_TYPES",
    "FOAM_BASHRC",
    "TEMPLATE_ROOT",
    "MeshCheck",
    "ResidualParser",
    "RunResult",
    "available",
    "cell_count",
    "check_mesh",
    "foam_env",
    "foam_version",
    "gmsh_to_foam",
    "latest_time",
    "parse_check_mesh",
    "read_boundary_patches",
    "read_field",
    "read_label_list",
    "render_templates",
    "run",
    "run_solver",
    "transform_points",
    "write_cell_centres",
]

log = logging.getLogger(__name__)

FOAM_ROOT = Path(os.environ.get("COUPLER_FOAM_ROOT", "/usr/share/openfoam"))
FOAM_BASHRC = FOAM_ROOT / "etc" / "bashrc"
TEMPLATE_ROOT = templates_dir() / "openfoam"

# One-cell-thick (depth-averaged) meshes: the bed and the lid carry no flux.
DEFAULT_2D_PATCH_TYPES: dict[str, str] = {"bed": "empty", "top": "empty"}

_PATCH_TYPES = frozenset({"patch", "wall", "empty", "symmetry", "symmetryPlane", "wedge"})
_NAME_RE = re.compile(r"^[A-Za-z][A-Za-z0-9_]{0,63}$")
_FOAM_NUMBER = "{:.12g}".format
_TAIL_LINES = 40

_TIME_RE = re.compile(r"^Time = (\S+)\s*$")
_SOLVE_RE = re.compile(
    r"Solving for (\w+), Initial residual = (\S+), Final residual = (\S+), No Iterations (\d+)"
)
_CONVERGED_RE = re.compile(r"(?:SIMPLE|PIMPLE) solution converged in (\S+) iterations")
_CONTINUITY_RE = re.compile(r"time step continuity errors : sum local = (\S+)")
_FATAL_RE = re.compile(r"FOAM FATAL (?:IO )?ERROR")


# -- environment -------------------------------------------------------------------
def available() -> bool:
    """True when the OpenFOAM installation this adapter drives is present."""
    return FOAM_BASHRC.is_file()


@functools.lru_cache(maxsize=1)
def _env_cached() -> tuple[tuple[str, str], ...]:
    if not available():
        raise FlowError(f"OpenFOAM not found: {FOAM_BASHRC} is missing",
                        command=["bash", "-c", "source", str(FOAM_BASHRC)])
    # The bashrc exits non-zero (its foamEtcFile is missing) but still exports
    # everything the solvers need; env -0 keeps values with newlines intact.
    argv = ["bash", "-c", 'source "$0" >/dev/null 2>&1; env -0', str(FOAM_BASHRC)]
    # Start from the caller's environment so MPI and locale settings carry over;
    # the bashrc then puts OpenFOAM's own variables on top.
    base = {k: v for k, v in os.environ.items()
            if not k.startswith(("FOAM_", "WM_"))}
    out = subprocess.run(argv, capture_output=True, check=False, cwd=str(FOAM_ROOT),
                         env=base)
    env: dict[str, str] = {}
    for item in out.stdout.split(b"\0"):
        if b"=" in item:
            k, v = item.decode(errors="replace").split("=", 1)
            env[k] = v
    env.pop("_", None)
    if "WM_PROJECT_VERSION" not in env:
        raise FlowError("sourcing the OpenFOAM bashrc did not set WM_PROJECT_VERSION",
                        command=argv, log_tail=out.stderr.decode(errors="replace")[-2000:])
    env["WM_PROJECT_DIR"] = str(FOAM_ROOT)
    env["OMPI_ALLOW_RUN_AS_ROOT"] = "1"
    env["OMPI_ALLOW_RUN_AS_ROOT_CONFIRM"] = "1"
    # The log parser expects OpenFOAM's default (C locale) number formatting.
    env["LC_ALL"] = "C"
    return tuple(sorted(env.items()))


def foam_env() -> dict[str, str]:
    """The OpenFOAM environment (a fresh copy of the cached dict)."""
    return dict(_env_cached())


def foam_version() -> str:
    """OpenFOAM version string for provenance, e.g. ``v1912 (Debian 1912.200626-1+b1)``."""
    env = foam_env()
    version = env.get("WM_PROJECT_VERSION", "unknown")
    pkg = ""
    dpkg = shutil.which("dpkg-query")
    if dpkg:
        out = subprocess.run([dpkg, "-W", "-f=${Version}", "openfoam"], capture_output=True,
                             text=True, check=False, cwd=str(FOAM_ROOT))
        if out.returncode == 0 and out.stdout.strip():
            pkg = f" (Debian {out.stdout.strip()})"
    return f"{version}{pkg}"


# -- templates ---------------------------------------------------------------------
def render_templates(
    template_dir: Path, case_dir: Path, values: Mapping[str, object]
) -> list[Path]:
    """Copy a template tree into ``case_dir``, filling ``$placeholders``.

    Only ints, finite floats (formatted ``%.12g``) and identifier-like names are
    allowed as values, so no case text can inject dictionary syntax.

    Args:
        template_dir: Directory of plain OpenFOAM dictionaries.
        case_dir: Destination (created).
        values: Placeholder values.

    Returns:
        The written files.

    Raises:
        ValueError: For a disallowed value or a placeholder without a value.
    """
    written: list[Path] = []
    for src in sorted(p for p in Path(template_dir).rglob("*") if p.is_file()):
        dst = Path(case_dir) / src.relative_to(template_dir)
        dst.parent.mkdir(parents=True, exist_ok=True)
        text = templates.fill(src.read_text(encoding="utf-8"), values, names=_NAME_RE,
                              number=_FOAM_NUMBER, source=f"template {src.name}")
        dst.write_text(text, encoding="utf-8")
        written.append(dst)
    return written


# -- residual parsing --------------------------------------------------------------
@dataclass
class ResidualParser:
    """Incremental parser of a solver log (one line at a time).

    Attributes:
        iteration: Last ``Time =`` value seen (the SIMPLE iteration for steady runs).
        initial: Initial residual of the first solve of each field in the iteration.
        history: Per-field list of initial residuals, one per iteration.
        converged: True once ``SIMPLE solution converged in`` appeared.
        converged_iterations: The iteration count the solver reported.
        fatal: True once a ``FOAM FATAL ERROR`` appeared.
        nan: Field whose residual became NaN/inf, if any.
        continuity: Last "sum local" continuity error.
    """

    iteration: float = 0.0
    initial: dict[str, float] = field(default_factory=dict)
    history: dict[str, list[float]] = field(default_factory=dict)
    converged: bool = False
    converged_iterations: float | None = None
    fatal: bool = False
    nan: str | None = None
    continuity: float | None = None
    _seen: set[str] = field(default_factory=set)

    def feed(self, line: str) -> bool:
        """Parse one line; return True when it started a new iteration."""
        m = _TIME_RE.match(line)
        if m:
            try:
                self.iteration = float(m.group(1))
            except ValueError:
                return False
            self._seen = set()
            return True
        m = _SOLVE_RE.search(line)
        if m:
            name = m.group(1)
            value = _to_float(m.group(2))
            bad = not math.isfinite(value) or not math.isfinite(_to_float(m.group(3)))
            if bad and self.nan is None:
                self.nan = name
            # Later solves of the same field in one iteration (p correctors) are
            # smaller by construction; the first one measures convergence.
            if name not in self._seen:
                self._seen.add(name)
                self.initial[name] = value
                self.history.setdefault(name, []).append(value)
            return False
        m = _CONVERGED_RE.search(line)
        if m:
            self.converged = True
            self.converged_iterations = _to_float(m.group(1))
            return False
        m = _CONTINUITY_RE.search(line)
        if m:
            self.continuity = _to_float(m.group(1))
            if not math.isfinite(self.continuity) and self.nan is None:
                self.nan = "continuity"
            return False
        if _FATAL_RE.search(line):
            self.fatal = True
        return False

    def max_initial(self) -> float:
        """Largest current initial residual (0 before the first solve)."""
        return max(self.initial.values(), default=0.0)


def _to_float(text: str) -> float:
    try:
        return float(text.rstrip(","))
    except ValueError:
        return math.nan


@dataclass(frozen=True)
class RunResult:
    """Outcome of one utility run.

    Attributes:
        command: The argv that ran.
        log_path: The saved log.
        wall_s: Wall time.
        iterations: Last iteration (``Time =``) reached; 0 for non-solvers.
        converged: The solver reported convergence of its residual control.
        residuals: Last initial residual of each solved field.
        continuity: Last "sum local" continuity error, if printed.
    """

    command: list[str]
    log_path: Path
    wall_s: float
    iterations: float
    converged: bool
    residuals: dict[str, float]
    continuity: float | None


def _utility_name(argv: Sequence[str]) -> str:
    args = list(argv)
    if Path(args[0]).name == "mpirun":
        rest = args[1:]
        i = 0
        while i < len(rest):
            if rest[i] in ("-np", "-n", "--np"):
                i += 2
                continue
            if rest[i].startswith("-"):
                i += 1
                continue
            return Path(rest[i]).name
        return "mpirun"
    return Path(args[0]).name


def run(
    case_dir: Path,
    argv: Sequence[str],
    *,
    log_name: str | None = None,
    progress: ProgressCallback | None = None,
    nprocs: int = 1,
    max_iterations: int | None = None,
    residual_bound: float = 1.0e3,
    require_convergence: bool | None = None,
    error_cls: type[SolverError] = FlowError,
    stage: str = "flow",
    timeout_s: float | None = None,
    progress_unit: str = "iterations",
) -> RunResult:
    """Run one OpenFOAM utility or solver in ``case_dir``.

    Args:
        case_dir: The case directory (the process's cwd).
        argv: Utility and arguments, e.g. ``["simpleFoam"]``.
        log_name: Log file name; default ``log.<utility>``.
        progress: Receives a :class:`Progress` at most every 0.2 s (and at the end).
        nprocs: With more than one: writes ``system/decomposeParDict`` (method
            ``simple`` along x: scotch and metis are stubs in this build), runs
            ``decomposePar -force``, ``mpirun -np N <argv> -parallel`` and
            ``reconstructPar -latestTime``, then removes ``processor*``.
        max_iterations: Iteration limit; reaching it without the solver reporting
            convergence raises (the process is stopped if it goes past).
        residual_bound: An initial residual above this, or growing to more than
            this factor over its smallest value so far (after 20 iterations), is
            divergence.
        require_convergence: Raise unless ``... solution converged in`` appears;
            default: when ``max_iterations`` is given.
        error_cls: Error type to raise (``MeshError`` for mesh utilities).
        stage: ``Progress.stage`` of the reports.
        timeout_s: Stop and raise after this wall time.
        progress_unit: ``Progress.unit`` of the ``Time = `` count: iterations for a
            steady solver, simulated seconds for a transient one.

    Returns:
        The :class:`RunResult`.

    Raises:
        FlowError: Non-zero exit, ``FOAM FATAL ERROR``, NaN residual, residual
            past the bound, or the iteration limit reached without convergence.
    """
    case_dir = Path(case_dir)
    kwargs: dict[str, Any] = {
        "log_name": log_name, "progress": progress, "max_iterations": max_iterations,
        "residual_bound": residual_bound, "require_convergence": require_convergence,
        "error_cls": error_cls, "stage": stage, "timeout_s": timeout_s,
        "progress_unit": progress_unit,
    }
    if nprocs <= 1:
        return _run_process(case_dir, [str(a) for a in argv], **kwargs)
    render_templates(TEMPLATE_ROOT / "common" / "decompose", case_dir,
                     {"nprocs": int(nprocs)})
    _run_process(case_dir, ["decomposePar", "-force"], error_cls=error_cls, stage=stage)
    args = ["mpirun", "-np", str(int(nprocs)), *[str(a) for a in argv], "-parallel"]
    result = _run_process(case_dir, args, **kwargs)
    _run_process(case_dir, ["reconstructPar", "-latestTime"], error_cls=error_cls,
                 stage=stage)
    for proc_dir in case_dir.glob("processor*"):
        shutil.rmtree(proc_dir, ignore_errors=True)
    return result


def _run_process(
    case_dir: Path,
    args: list[str],
    *,
    log_name: str | None = None,
    progress: ProgressCallback | None = None,
    max_iterations: int | None = None,
    residual_bound: float = 1.0e3,
    require_convergence: bool | None = None,
    error_cls: type[SolverError] = FlowError,
    stage: str = "flow",
    timeout_s: float | None = None,
    progress_unit: str = "iterations",
) -> RunResult:
    name = log_name or f"log.{_utility_name(args)}"
    log_path = case_dir / name
    if require_convergence is None:
        require_convergence = max_iterations is not None
    parser = ResidualParser()
    tail: deque[str] = deque(maxlen=_TAIL_LINES)
    lowest: dict[str, float] = {}
    reason = ""
    t0 = time.monotonic()
    last_report = 0.0
    log.info("running %s in %s", " ".join(args), case_dir)

    def report(message: str) -> None:
        if progress is None:
            return
        metrics: dict[str, object] = {f"res_{k}": v for k, v in parser.initial.items()}
        metrics["wall_s"] = time.monotonic() - t0
        progress(Progress(stage=stage, done=parser.iteration,
                          total=float(max_iterations) if max_iterations else None,
                          unit=progress_unit, message=message, metrics=metrics))

    env = foam_env()
    # OpenFOAM warns on every start when PWD disagrees with the real cwd.
    env["PWD"] = str(case_dir.resolve())
    try:
        proc = subprocess.Popen(args, cwd=str(case_dir), env=env, stdout=subprocess.PIPE,
                                stderr=subprocess.STDOUT, text=True, errors="replace",
                                bufsize=1)
    except OSError as exc:
        raise error_cls(f"cannot start {args[0]}: {exc}", command=args,
                        log_path=str(log_path)) from exc
    assert proc.stdout is not None
    with open(log_path, "w", encoding="utf-8") as fh:
        for line in proc.stdout:
            fh.write(line)
            tail.append(line)
            finished = parser.iteration
            new_iter = parser.feed(line)
            if parser.fatal and not reason:
                reason = "FOAM FATAL ERROR"
            if parser.nan and not reason:
                reason = f"residual of {parser.nan} is NaN at iteration {parser.iteration:g}"
            if new_iter and not reason:
                reason = _divergence(parser, lowest, residual_bound, finished)
                if not reason and max_iterations is not None \
                        and parser.iteration > max_iterations:
                    reason = (f"iteration limit {max_iterations} reached without "
                              "convergence")
                if not reason and timeout_s is not None and time.monotonic() - t0 > timeout_s:
                    reason = f"time limit {timeout_s:g} s reached"
                now = time.monotonic()
                if now - last_report >= 0.2:
                    last_report = now
                    name = _utility_name(args)
                    report(f"{name} iteration {parser.iteration:g}"
                           if progress_unit == "iterations"
                           else f"{name} at {parser.iteration:g} {progress_unit}")
            if reason and not parser.fatal:
                # Divergence or a limit: stop the solver instead of waiting for it.
                proc.terminate()
                break
        fh.flush()
        # Drain whatever is left so the log is complete.
        for line in proc.stdout:
            fh.write(line)
            # After a stop the tail keeps the lines where the run went wrong.
            if not reason:
                tail.append(line)
            parser.feed(line)
    rc = proc.wait()
    wall = time.monotonic() - t0
    if not reason and rc != 0:
        reason = _exit_reason(rc)
    if not reason and require_convergence and not parser.converged:
        limit = f" {max_iterations}" if max_iterations is not None else ""
        reason = (f"iteration limit{limit} reached without convergence "
                  f"(last initial residuals {_fmt_res(parser.initial)})")
    if reason:
        msg = f"{_utility_name(args)} failed in {case_dir}: {reason}"
        raise error_cls(msg, command=args, log_path=str(log_path), log_tail=tail_text(tail))
    result = RunResult(command=args, log_path=log_path, wall_s=wall,
                       iterations=parser.converged_iterations or parser.iteration,
                       converged=parser.converged, residuals=dict(parser.initial),
                       continuity=parser.continuity)
    report(f"{_utility_name(args)} finished")
    return result


def _exit_reason(rc: int) -> str:
    if rc < 0:
        try:
            name = signal.Signals(-rc).name
        except ValueError:
            name = f"signal {-rc}"
        if name == "SIGFPE":
            return "killed by SIGFPE (floating-point exception: the solution diverged)"
        return f"killed by {name}"
    return f"exit code {rc}"


def _divergence(parser: ResidualParser, lowest: dict[str, float], bound: float,
                iteration: float) -> str:
    # Called when a new iteration starts: parser.initial holds the finished one's.
    for name, value in parser.initial.items():
        if value > bound:
            return f"residual of {name} = {value:g} exceeds {bound:g} at iteration {iteration:g}"
        low = lowest.get(name, math.inf)
        lowest[name] = min(low, value)
        if iteration > 20 and low > 0 and value > bound * low:
            return (f"residual of {name} grew from {low:g} to {value:g} "
                    f"(factor > {bound:g}) by iteration {iteration:g}: diverging")
    return ""


def _fmt_res(res: Mapping[str, float]) -> str:
    return ", ".join(f"{k} {v:.3g}" for k, v in res.items()) or "none"


def run_solver(
    case_dir: Path,
    solver: str,
    *,
    nprocs: int = 1,
    progress: ProgressCallback | None = None,
    max_iterations: int | None = None,
    residual_bound: float = 1.0e3,
    timeout_s: float | None = None,
    progress_unit: str = "iterations",
) -> RunResult:
    """Run a solver serially or on ``nprocs`` ranks (see :func:`run`).

    Raises:
        FlowError: As :func:`run`.
    """
    if not _NAME_RE.match(solver):
        raise ValueError(f"solver name {solver!r} is not a plain name")
    return run(case_dir, [solver], nprocs=nprocs, progress=progress,
               max_iterations=max_iterations, residual_bound=residual_bound,
               timeout_s=timeout_s, progress_unit=progress_unit)


# -- mesh ----------------------------------------------------------------------------
def gmsh_to_foam(
    msh_path: Path,
    case_dir: Path,
    *,
    patch_types: Mapping[str, str] | None = None,
) -> dict[str, str]:
    """Convert an ASCII gmsh file into ``case_dir/constant/polyMesh`` and set patch types.

    ``case_dir/system/controlDict`` must exist.  Physical surfaces become patches,
    the physical volume a cellZone.

    Args:
        msh_path: ASCII msh 2.2 or 4.1 file.
        case_dir: The case.
        patch_types: Patch name -> type; default :data:`DEFAULT_2D_PATCH_TYPES`
            (bed and top ``empty``, for one-cell-thick meshes).

    Returns:
        Every patch name and its final type.

    Raises:
        MeshError: gmshToFoam or foamDictionary failed, or a named patch is missing.
    """
    case_dir = Path(case_dir)
    types = dict(DEFAULT_2D_PATCH_TYPES if patch_types is None else patch_types)
    for pname, ptype in types.items():
        if not _NAME_RE.match(pname) or ptype not in _PATCH_TYPES:
            raise ValueError(f"patch {pname!r} type {ptype!r}: allowed types "
                             f"{sorted(_PATCH_TYPES)}")
    run(case_dir, ["gmshToFoam", str(Path(msh_path).resolve())], error_cls=MeshError,
        stage="geometry")
    patches = read_boundary_patches(case_dir)
    missing = sorted(set(types) - set(patches))
    if missing:
        raise MeshError(f"mesh has no patch {', '.join(missing)} (has {', '.join(patches)})",
                        log_path=str(case_dir / "log.gmshToFoam"))
    for pname, ptype in types.items():
        if patches[pname] == ptype:
            continue
        run(case_dir, ["foamDictionary", "constant/polyMesh/boundary", "-entry",
                       f"entry0/{pname}/type", "-set", ptype],
            log_name=f"log.foamDictionary.{pname}", error_cls=MeshError, stage="geometry")
    return read_boundary_patches(case_dir)


_PATCH_RE = re.compile(r"^\s*([A-Za-z_][A-Za-z0-9_]*)\s*\{[^{}]*?\btype\s+(\w+)\s*;", re.M | re.S)


def read_boundary_patches(case_dir: Path) -> dict[str, str]:
    """Patch name -> type from ``constant/polyMesh/boundary``."""
    path = Path(case_dir) / "constant" / "polyMesh" / "boundary"
    try:
        text = path.read_text(encoding="utf-8", errors="replace")
    except FileNotFoundError:
        raise MeshError(f"no mesh: {path} missing") from None
    body = text[text.find("(", text.find("FoamFile") + 1 if "FoamFile" in text else 0):]
    body = re.sub(r"//.*", "", body)
    return {m.group(1): m.group(2) for m in _PATCH_RE.finditer(body)}


def transform_points(case_dir: Path, *, rotate_z_deg: float = 0.0,
                     translate: tuple[float, float, float] | None = None) -> None:
    """Rotate the mesh about the z axis (through the origin) and/or translate it.

    Raises:
        MeshError: transformPoints failed.
    """
    if translate is not None:
        vec = "(" + " ".join(f"{float(v):.12g}" for v in translate) + ")"
        run(case_dir, ["transformPoints", "-translate", vec],
            log_name="log.transformPoints.translate", error_cls=MeshError, stage="geometry")
    if rotate_z_deg:
        run(case_dir, ["transformPoints", "-rotate-angle", f"((0 0 1) {float(rotate_z_deg):.12g})"],
            error_cls=MeshError, stage="geometry")


@dataclass(frozen=True)
class MeshCheck:
    """checkMesh summary.

    Attributes:
        ok: checkMesh printed ``Mesh OK.``.
        cells: Number of cells.
        max_non_orthogonality: Maximum non-orthogonality (degrees).
        log: The log file.
        bounds: Bounding box ``((xmin, ymin, zmin), (xmax, ymax, zmax))``.
    """

    ok: bool
    cells: int
    max_non_orthogonality: float
    log: Path
    bounds: tuple[tuple[float, ...], tuple[float, ...]] | None = None


def check_mesh(case_dir: Path) -> MeshCheck:
    """Run checkMesh and summarise it.

    Raises:
        MeshError: checkMesh itself failed to run.
    """
    res = run(case_dir, ["checkMesh"], error_cls=MeshError, stage="geometry")
    return parse_check_mesh(res.log_path.read_text(encoding="utf-8", errors="replace"),
                            res.log_path)


def parse_check_mesh(text: str, log_path: Path) -> MeshCheck:
    """Summarise a checkMesh log."""
    cells = re.search(r"^\s*cells:\s+(\d+)", text, re.M)
    nonorth = re.search(r"Mesh non-orthogonality Max: (\S+)", text)
    box = re.search(r"Overall domain bounding box \(([^)]*)\) \(([^)]*)\)", text)
    bounds = None
    if box:
        bounds = (tuple(float(v) for v in box.group(1).split()),
                  tuple(float(v) for v in box.group(2).split()))
    return MeshCheck(ok="Mesh OK." in text, cells=int(cells.group(1)) if cells else 0,
                     max_non_orthogonality=float(nonorth.group(1)) if nonorth else math.nan,
                     log=Path(log_path), bounds=bounds)


def cell_count(case_dir: Path) -> int:
    """Number of cells, from the ``note`` of ``constant/polyMesh/owner``."""
    path = Path(case_dir) / "constant" / "polyMesh" / "owner"
    with open(path, "rb") as fh:
        head = fh.read(4096).decode(errors="replace")
    m = re.search(r"nCells:\s*(\d+)", head)
    if not m:
        raise MeshError(f"cannot read the cell count from {path}")
    return int(m.group(1))


# -- fields --------------------------------------------------------------------------
def latest_time(case_dir: Path) -> str:
    """Name of the latest time directory (``0`` when nothing was written)."""
    best, best_name = -math.inf, "0"
    for p in Path(case_dir).iterdir():
        if not p.is_dir():
            continue
        try:
            value = float(p.name)
        except ValueError:
            continue
        if value > best:
            best, best_name = value, p.name
    return best_name


def write_cell_centres(case_dir: Path, time_name: str | None = None) -> Path:
    """Write the cell-centre field ``C`` and return its path.

    Args:
        case_dir: The case.
        time_name: Time directory; default the latest.

    Raises:
        FlowError: postProcess failed.
    """
    sel = ["-latestTime"] if time_name is None else ["-time", time_name]
    run(case_dir, ["postProcess", "-func", "writeCellCentres", *sel])
    name = latest_time(case_dir) if time_name is None else time_name
    path = Path(case_dir) / name / "C"
    if not path.is_file():
        raise FlowError(f"writeCellCentres wrote no {path}", log_path=str(
            Path(case_dir) / "log.postProcess"))
    return path


_CLASS_RE = re.compile(rb"\bclass\s+(\w+)\s*;")
_FORMAT_RE = re.compile(rb"\bformat\s+(\w+)\s*;")
_INTERNAL_RE = re.compile(rb"\binternalField\s+(uniform|nonuniform)\s+")


_FIELD_WIDTH = {"volScalarField": 1, "volVectorField": 3,
                "surfaceScalarField": 1, "surfaceVectorField": 3}


def read_label_list(path: Path) -> NDArray[np.int64]:
    """Read an ASCII ``labelList`` (e.g. ``constant/polyMesh/owner``).

    Raises:
        FlowError: Missing, binary or malformed file.
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise FlowError(f"{path} is missing") from None
    fmt = _FORMAT_RE.search(data[:4096])
    if fmt and fmt.group(1) != b"ascii":
        raise FlowError(f"{path}: format {fmt.group(1).decode()} (only ascii is read)")
    head_end = data.find(b"}", data.find(b"FoamFile")) + 1 if b"FoamFile" in data else 0
    m = re.compile(rb"(\d+)\s*\(").search(data, head_end)
    if not m:
        raise FlowError(f"{path}: malformed labelList")
    count = int(m.group(1))
    end = data.index(b")", m.end())
    values = np.array(data[m.end():end].split(), dtype=np.int64)
    if values.size != count:
        raise FlowError(f"{path}: expected {count} labels, found {values.size}")
    return values


def read_field(path: Path, n_cells: int | None = None) -> NDArray[np.float64]:
    """Read the ``internalField`` of an ASCII vol or surface scalar/vector field.

    Args:
        path: Field file (not compressed).
        n_cells: Element count for expanding a ``uniform`` value; without it a
            uniform field returns one row.

    Returns:
        ``(N,)`` for scalars, ``(N, 3)`` for vectors.

    Raises:
        FlowError: Binary format, unknown class, or a malformed file.
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise FlowError(f"field file {path} is missing") from None
    head = data[:4096]
    fmt = _FORMAT_RE.search(head)
    if fmt and fmt.group(1) != b"ascii":
        raise FlowError(f"{path}: format {fmt.group(1).decode()} (only ascii is read)")
    cls = _CLASS_RE.search(head)
    kind = cls.group(1).decode() if cls else ""
    width = _FIELD_WIDTH.get(kind)
    if width is None:
        raise FlowError(f"{path}: class {kind or '?'} (one of {', '.join(_FIELD_WIDTH)})")
    m = _INTERNAL_RE.search(data)
    if not m:
        raise FlowError(f"{path}: no internalField")
    pos = m.end()
    if m.group(1) == b"uniform":
        end = data.index(b";", pos)
        values = np.array(data[pos:end].translate(None, b"()").split(), dtype=float)
        if values.size != width:
            raise FlowError(f"{path}: malformed uniform value")
        rows = 1 if n_cells is None else n_cells
        out = np.tile(values, (rows, 1))
        return out[:, 0].copy() if width == 1 else out
    # nonuniform List<type> N ( ... ) ;
    m2 = re.compile(rb"List<\w+>\s+(\d+)\s*\(").match(data, pos)
    if not m2:
        raise FlowError(f"{path}: malformed nonuniform internalField")
    count = int(m2.group(1))
    start = m2.end()
    end = data.index(b";", start)
    body = data[start:end]
    body = body[: body.rindex(b")")]
    values = np.array(body.translate(None, b"()").split(), dtype=float)
    if values.size != count * width:
        raise FlowError(f"{path}: expected {count * width} numbers, found {values.size}")
    return values if width == 1 else values.reshape(count, 3)


def write_vtu(case_dir: Path, path: Path, cell_data: Mapping[str, np.ndarray]) -> None:
    """Write the last time of an OpenFOAM case's mesh with ``cell_data`` for ParaView.

    Raises:
        FlowError: The mesh read back does not have one cell per value.
    """
    import pyvista as pv

    foam_file = case_dir / "case.foam"
    foam_file.touch()
    reader = pv.POpenFOAMReader(str(foam_file))
    reader.set_active_time_value(reader.time_values[-1])
    mesh = reader.read()["internalMesh"]
    ncells = len(next(iter(cell_data.values())))
    if mesh.n_cells != ncells:
        raise FlowError(f"VTK export: {mesh.n_cells} cells read back, expected {ncells}")
    grid = pv.UnstructuredGrid(mesh)
    grid.clear_data()
    for name, values in cell_data.items():
        grid.cell_data[name] = values
    grid.save(str(path))
