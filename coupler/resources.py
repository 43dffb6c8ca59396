"""What a run may use: the files shipped with the package and the cores of this machine.

The files live at the top of the source tree (``templates/``, ``cases/``) and are reached
through ``coupler/templates`` and ``coupler/cases`` (links in a checkout, copied
directories in a wheel), so :mod:`importlib.resources` finds them the same way in a
checkout, an editable install and an installed wheel.
"""

from __future__ import annotations

import os
from importlib import resources
from pathlib import Path

from coupler.errors import CaseError

__all__ = ["bundled_case", "bundled_cases", "cases_dir", "default_jobs", "job_count",
           "templates_dir"]

_CASE_SUFFIX = ".toml"


def _package_dir(name: str) -> Path:
    # files() is a real directory for a package installed on a file system; solvers need
    # real paths (copytree, open), so the Traversable is turned into a Path once here.
    return Path(str(resources.files("coupler") / name)).resolve()


def templates_dir() -> Path:
    """The solver input templates (``openfoam/``, ``liggghts/``, ``slurm/``)."""
    return _package_dir("templates")


def cases_dir() -> Path:
    """The directory of the bundled case files."""
    return _package_dir("cases")


def bundled_cases() -> dict[str, Path]:
    """Bundled case name (file stem) -> case file, sorted by name."""
    return {p.stem: p for p in sorted(cases_dir().glob(f"*{_CASE_SUFFIX}"))}


def bundled_case(name: str) -> Path | None:
    """The bundled case file called ``name`` (with or without ``.toml``), else ``None``."""
    stem = name[: -len(_CASE_SUFFIX)] if name.endswith(_CASE_SUFFIX) else name
    return bundled_cases().get(stem)


def default_jobs() -> int:
    """Independent runs (seeds, variants) at a time by default: the cores this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


MAX_JOBS = 256


def job_count(jobs: int | None) -> int:
    """``--jobs`` checked (an integer from 1 to :data:`MAX_JOBS`), or :func:`default_jobs`.

    Raises:
        CaseError: Anything else.
    """
    if jobs is None:
        return default_jobs()
    if isinstance(jobs, bool) or not isinstance(jobs, int) or not 1 <= jobs <= MAX_JOBS:
        raise CaseError("--jobs", jobs, f"an integer from 1 to {MAX_JOBS}")
    return jobs
