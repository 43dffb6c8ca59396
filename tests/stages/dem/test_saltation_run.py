"""Lift, the rough bed and the track record in the DEM stage (real LIGGGHTS, small flume)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from small_flume import small_case, write_upstream

from coupler.adapters import liggghts
from coupler.errors import DEMError
from coupler.stages import dem
from coupler.stages.dem.checkpoints import latest_checkpoint

pytestmark = pytest.mark.liggghts

SALTATING = ("dem.duration_s=0.2", "dem.mode=free", "flow.near_bed_profile='rough-log'",
             "dem.lift='wiberg-smith'", "dem.bed_roughness='stochastic'",
             "dem.bed_roughness_m=0.002", "dem.track_stride=1")


@pytest.fixture(scope="module")
def salt(tmp_path_factory: pytest.TempPathFactory) -> dict:
    if not liggghts.library_available():
        pytest.skip("libliggghts.so.3 not found")
    case = small_case(*SALTATING)
    run = write_upstream(case, tmp_path_factory.mktemp("salt") / "run")
    return {"case": case, "run": run, "summary": dem.run_dem(case, run, run / "dem")}


def test_rough_rebounds_and_tracks_are_recorded(salt: dict) -> None:
    s = salt["summary"]
    assert s["lift"] == "wiberg-smith" and s["bed_roughness"] == "stochastic"
    assert s["rough_landings"] + s["rough_bumps"] > 0
    tracks = pd.read_csv(salt["run"] / "dem" / "tracks.csv")
    assert len(tracks) == s["track_rows"] > 0
    assert set(tracks["bed"]) == {0, 1}
    # Per grain in time order, one row per sample at most.
    assert not tracks.duplicated(["id", "t"]).any()
    assert (tracks.groupby("id")["t"].diff().dropna() > 0).all()


def _drop_the_newest_checkpoint(restart: Path) -> tuple:
    """Delete the newest checkpoint (a few steps before the end) and return the one before."""
    newest = latest_checkpoint(restart)
    assert newest is not None
    newest[1].unlink()
    newest[2].unlink()
    ckpt = latest_checkpoint(restart)
    assert ckpt is not None and ckpt[0] < newest[0]
    return ckpt


def test_a_resumed_run_continues_the_rough_bed_and_the_tracks(salt: dict) -> None:
    case, run = salt["case"], salt["run"]
    ckpt = _drop_the_newest_checkpoint(run / "dem" / "restart")
    with np.load(ckpt[2]) as saved:
        assert {"rough_open", "rough_grains", "tracks_bytes"} <= set(saved.files)
        cut = int(float(saved["tracks_bytes"]))
        rebounds_then = int(saved["rough_counts"].sum())
    before = (run / "dem" / "tracks.csv").read_bytes()[:cut]
    again = dem.run_dem(case, run, run / "dem", resume=True)
    after = (run / "dem" / "tracks.csv").read_bytes()
    # The rows up to the checkpoint are kept as they were, none is written twice.
    assert after[:cut] == before
    tracks = pd.read_csv(run / "dem" / "tracks.csv")
    assert not tracks.duplicated(["id", "t"]).any()
    assert again["rough_landings"] + again["rough_bumps"] > rebounds_then


def test_the_rough_bed_and_the_tracks_refuse_mpi(tmp_path: Path) -> None:
    for extra in ("dem.bed_roughness=stochastic", "dem.track_stride=3"):
        case = small_case(extra)
        run = write_upstream(case, tmp_path / extra.split("=")[0].split(".")[1] / "run")
        with pytest.raises(DEMError, match="one rank"):
            dem.run_dem(case, run, run / "dem", nprocs=2)


def test_spinning_rebounds_and_added_mass_run_and_resume(tmp_path: Path) -> None:
    if not liggghts.library_available():
        pytest.skip("libliggghts.so.3 not found")
    case = small_case(*SALTATING, "dem.bed_rebound='spin'", "dem.added_mass_coefficient=0.5",
                      "dem.checkpoint_interval_s=0.05")
    run = write_upstream(case, tmp_path / "run")
    first = dem.run_dem(case, run, run / "dem")
    assert first["rough_landings"] + first["rough_bumps"] > 0
    ckpt = _drop_the_newest_checkpoint(run / "dem" / "restart")
    with np.load(ckpt[2]) as saved:
        # The open contacts' arrival spins and the grains' last spins are saved.
        assert {"rough_w_in", "rough_prev_w"} <= set(saved.files)
        assert saved["rough_prev_w"].shape[1] == 3 and np.abs(saved["rough_prev_w"]).max() > 0
        rebounds_then = int(saved["rough_counts"].sum())
    again = dem.run_dem(case, run, run / "dem", resume=True)
    assert again["rough_landings"] + again["rough_bumps"] > rebounds_then
