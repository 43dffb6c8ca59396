"""Helpers shared by the Slurm adapter tests (test_slurm, test_slurm_ensemble)."""

from __future__ import annotations

import json
import shlex
import time
from collections.abc import Callable
from pathlib import Path

import pytest

from coupler import pipeline
from coupler.case.config import case_to_toml, load_case

ROOT = Path(__file__).resolve().parents[2]
SMOKE = ROOT / "cases" / "smoke.toml"


def make_run(parent: Path, *, geometry_done: bool = True) -> Path:
    """A run directory with a resolved case and, optionally, a finished geometry stage.

    The geometry stage is marked done through the pipeline's own bookkeeping so that
    these tests do not need gmsh.
    """
    run = parent / "run"
    run.mkdir()
    case = load_case(SMOKE)
    (run / "case.toml").write_text(case_to_toml(case))
    if geometry_done:
        key = pipeline.stage_keys(case, run)["geometry"]
        (run / "geometry").mkdir()
        (run / "geometry" / pipeline.STAGE_FILE).write_text(json.dumps(
            {"key": key, "state": "done", "output_id": "test", "wall_s": 0.0}))
    return run


def directives(text: str) -> dict[str, list[str]]:
    """``#SBATCH`` options of a script as sbatch reads them (up to the first command)."""
    out: dict[str, list[str]] = {}
    for line in text.splitlines()[1:]:
        if line.strip() and not line.startswith("#"):
            break
        if line.startswith("#SBATCH "):
            opt, _, value = line.removeprefix("#SBATCH ").partition("=")
            out.setdefault(opt, []).append(value)
    return out


def command(text: str) -> list[str]:
    """The argv of the line that runs coupler, split as the shell splits it."""
    lines = [ln for ln in text.splitlines() if "coupler.cli" in ln]
    assert len(lines) == 1, lines
    return shlex.split(lines[0])


def fake_tools(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
               scripts: dict[str, str]) -> Path:
    """Put stand-in executables on PATH; each appends its argv to ``calls.log``."""
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    calls = tmp_path / "calls.log"
    calls.touch()
    for name, body in scripts.items():
        path = bin_dir / name
        path.write_text(f'#!/bin/sh\necho "{name} $*" >> "{calls}"\n{body}\n')
        path.chmod(0o755)
    monkeypatch.setenv("PATH", f"{bin_dir}:/usr/bin:/bin")
    return calls


def wait_for(pred: Callable[[], bool], timeout_s: float, what: str) -> None:
    t_end = time.monotonic() + timeout_s
    while not pred():
        if time.monotonic() > t_end:
            pytest.fail(f"timed out after {timeout_s:.0f} s waiting for {what}")
        time.sleep(0.5)
