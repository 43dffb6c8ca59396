"""``coupler compare-flow``: the near-bed flow of a run against a resolved 3-D reference."""

from __future__ import annotations

import argparse
from pathlib import Path

from coupler.flowcompare import REFERENCE_CHOICES, REFERENCE_DEFAULTS, REFERENCES, compare_flow
from coupler.progress import ProgressCallback

__all__ = ["HELP", "add_args", "run"]

HELP = "compare the near-bed flow the DEM sees with a 3-D reference on RUN's geometry"


def add_args(parser: argparse.ArgumentParser) -> None:
    """The options of ``coupler compare-flow``."""
    parser.add_argument("run", type=Path)
    parser.add_argument("--reference", default="rans3d", metavar="|".join(REFERENCES),
                        help="the reference flow model (default rans3d)")
    parser.add_argument("--layers", type=int, default=20,
                        help="the reference's layers over the depth (20 to 200, default 20)")
    for option, (key, allowed) in REFERENCE_CHOICES.items():
        parser.add_argument(f"--{option}", default=REFERENCE_DEFAULTS[option],
                            metavar="|".join(allowed),
                            help=f"the reference's flow.{key} (default "
                                 f"{REFERENCE_DEFAULTS[option]})")
    parser.add_argument("--cells-across", type=int, default=None, dest="cells_across",
                        help="the reference's cells across (default RUN's, at least 20)")
    parser.add_argument("--np", type=int, default=1, dest="nprocs")


def run(args: argparse.Namespace, progress: ProgressCallback) -> int:
    """Run (or reuse) the reference and print the comparison's numbers."""
    summary = compare_flow(args.run, reference=args.reference, layers=args.layers,
                           lid=args.lid, banks=args.banks, ks=args.ks,
                           cells_across=args.cells_across, nprocs=args.nprocs,
                           progress=progress)
    out = args.run / "compare-flow"
    print(f"near-bed deviation, RUN's {summary['secondary_flow']} closure against "
          f"{summary['reference']}: rms {summary['deviation_rms_deg']:.3g} deg; "
          f"speed rel. rms {summary['near_bed_speed_rel_rms']:.3g}")
    print(f"apex deviation (centreline, lowest grain height): model "
          f"{summary['apex_deviation_model_deg']:.3g} deg, reference "
          f"{summary['apex_deviation_ref_deg']:.3g} deg")
    print(f"table: {out / 'near_bed.csv'}, summary: {out / 'summary.json'}, "
          f"figure: {out / 'near_bed.png'}")
    return 0
