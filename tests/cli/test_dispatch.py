"""The ``coupler`` dispatcher: one module per command, and ``erosion`` as an alias.

Every command is a module with ``add_args(parser)`` and ``run(args, progress) -> int``
(issue 26, item 6); ``erosion X ...`` is ``coupler erosion X ...``, byte for byte.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import pytest

from coupler.bench.synthetic import make_run, write_run
from coupler.case.config import Case
from coupler.cli import dispatch, erosion, erosion_main, main

PIPELINE_COMMANDS = ("case", "run", "status", "study", "compare-flow", "verify", "ensemble",
                     "submit")


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory, case: Case) -> Path:
    return make_run(tmp_path_factory.mktemp("dispatch") / "run", case, 1500, seed=3)


def test_every_command_is_a_module_with_add_args_and_run() -> None:
    assert set(dispatch.COMMANDS) == {*PIPELINE_COMMANDS, "erosion"}
    groups = [c.module for c in dispatch.COMMANDS.values()] + list(erosion.COMMANDS.values())
    for module in groups:
        assert callable(module.add_args) and callable(module.run), module.__name__
        assert isinstance(module.HELP, str) and module.HELP, module.__name__
    assert list(erosion.COMMANDS) == ["width", "angles", "speed", "spread", "report",
                                      "compare", "compare-laws"]


def test_the_parser_registers_each_module_under_its_name() -> None:
    parser, subparsers = dispatch.build_parser()
    assert set(subparsers) == set(dispatch.COMMANDS)
    args = parser.parse_args(["status", "somewhere"])
    assert args.cmd == "status" and args.run == Path("somewhere")
    args = parser.parse_args(["erosion", "width", "somewhere", "--bank", "left"])
    assert (args.cmd, args.command, args.bank) == ("erosion", "width", "left")


@pytest.mark.parametrize("argv", [
    [], *([c] for c in PIPELINE_COMMANDS), ["erosion"],
    *(["erosion", c] for c in ("width", "angles", "speed", "spread", "report", "compare",
                               "compare-laws")),
])
def test_help_of_every_command_exits_zero(argv: list[str],
                                          capsys: pytest.CaptureFixture) -> None:
    assert main([*argv, "--help"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("usage: ")
    if argv[:1] == ["erosion"]:
        # the group is named as its alias: `coupler erosion --help` is `erosion --help`
        assert out.startswith(f"usage: {' '.join(['erosion', *argv[1:]])} ")
        assert erosion_main([*argv[1:], "--help"]) == 0
        assert capsys.readouterr().out == out


def _both(argv: list[str], capsys: pytest.CaptureFixture) -> tuple[tuple[int, str, str], ...]:
    results = []
    for entry in (lambda a: main(["erosion", *a]), erosion_main):
        rc = entry(argv)
        got = capsys.readouterr()
        results.append((rc, got.out, got.err))
    return tuple(results)


@pytest.mark.parametrize("argv", [
    ["width", "RUN", "--method", "paper"],
    ["width", "RUN", "--bank", "right", "--bin", "0.1"],
    ["angles", "RUN"],
    ["speed", "RUN"],
    ["spread", "RUN"],
    ["compare", "RUN", "RUN", "--label", "a", "--label", "b", "--png", "OUT/cmp.png"],
    ["compare-laws", "RUN", "--out", "OUT/laws"],
    ["report", "RUN", "--out", "OUT/report", "--spinup", "1"],
    # one-line errors, from argparse and from the analysis
    [], ["frobnicate"], ["width"], ["width", "RUN", "--fs", "abc"],
    ["width", "RUN", "--bogus"], ["width", "RUN", "--spinup", "100"], ["width", "OUT/nope"],
])
def test_erosion_is_coupler_erosion(argv: list[str], run: Path, tmp_path: Path,
                                    capsys: pytest.CaptureFixture) -> None:
    argv = [a.replace("RUN", str(run)).replace("OUT", str(tmp_path)) for a in argv]
    via_coupler, via_alias = _both(argv, capsys)
    assert via_coupler == via_alias
    rc, out, err = via_alias
    if rc:
        assert rc == 2 and out == ""
        assert len(err.strip().splitlines()) == 1 and err.startswith("erosion: error: "), err
    else:
        assert out and err == ""


def test_erosion_errors_stay_one_line_and_coupler_errors_keep_the_usage(
        tmp_path: Path, case: Case, capsys: pytest.CaptureFixture) -> None:
    header = "t,id,bank,tri,cx,cy,cz,vx,vy,vz,nx,ny,nz,d\n"
    empty = write_run(tmp_path / "empty", case, {"impacts.csv": header}, geometry=False)
    assert main(["erosion", "report", str(empty)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("erosion: error: ") and "no impacts" in err
    assert main(["status", str(tmp_path), "--bogus"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("usage: coupler ")
    assert err.splitlines()[-1] == "coupler: error: unrecognized arguments: --bogus"


def test_top_level_verbose_reaches_the_erosion_group() -> None:
    parser, _ = dispatch.build_parser()
    assert parser.parse_args(["-v", "erosion", "speed", "R"]).verbose is True
    assert parser.parse_args(["erosion", "-v", "speed", "R"]).verbose is True
    assert parser.parse_args(["erosion", "speed", "R"]).verbose is False


def test_the_entry_points(run: Path) -> None:
    """``python -m coupler.cli``, ``python -m post.cli`` and the console-script targets."""
    for argv in (["-m", "coupler.cli", "erosion", "width", str(run), "--bin", "0.2"],
                 ["-m", "post.cli", "width", str(run), "--bin", "0.2"]):
        done = subprocess.run([sys.executable, *argv], capture_output=True, text=True,
                              timeout=120, check=False)
        assert done.returncode == 0, done.stderr
        assert done.stdout.startswith("s_lo_m,s_hi_m,s_mid_m,")
    import tomllib

    root = Path(__file__).resolve().parents[2]
    scripts = tomllib.loads((root / "pyproject.toml").read_text())["project"]["scripts"]
    assert scripts == {"coupler": "coupler.cli:main", "erosion": "coupler.cli:erosion_main"}


def test_run_gets_the_parsed_namespace_and_a_progress_callback(
        monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture) -> None:
    seen: list[tuple[argparse.Namespace, object]] = []

    def fake_run(args: argparse.Namespace, progress: object) -> int:
        seen.append((args, progress))
        return 7

    command = dispatch.COMMANDS["status"]
    stand_in = SimpleNamespace(HELP="h", add_args=command.module.add_args, run=fake_run)
    monkeypatch.setitem(dispatch.COMMANDS, "status", command._replace(module=stand_in))
    assert main(["status", "somewhere"]) == 7
    (args, progress), = seen
    assert args.run == Path("somewhere") and callable(progress)
