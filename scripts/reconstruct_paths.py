"""The pace of the reconstructed A and B, fitted on the PO-HU column of Table I alone.

The paper gives A and B only as figures; what it states (500 points at τ = 0.1 s, A smooth,
B "more complex and has sharp turns", paths in x, y and z) fixes the shapes up to their
pace. For each shape (A: the slalom, B: the meander, numerics/trajectories.py) and each pace
of a grid, this runs PO-HU with the paper's random candidates in the 8 cells of that
trajectory (nominal and predicted, Q ∈ {1000, 500}, q ∈ {0.4, 0.7}) and prints the RMS of
log(ours / paper's) over them; the pace with the smallest is the one the library uses. The
other three columns are not looked at.
Run: ``.venv/bin/python scripts/reconstruct_paths.py [--trials 12]`` (about 8 minutes).
"""

from __future__ import annotations

import argparse
import csv
from importlib import resources

import numpy as np

from cotransport.apps.experiments import run_trials
from cotransport.numerics.kinematics import CARRY_POSTURE, FetchKinematics
from cotransport.numerics.trajectories import meander, slalom
from cotransport.spec import RunSpec

PACES_MPS = {
    "A": (0.18, 0.3, 0.4, 0.45, 0.5, 0.55, 0.6, 0.7),
    "B": (0.18, 0.2, 0.25, 0.3, 0.35, 0.4),
}
SHAPES = {"A": slalom, "B": meander}


def paper_po_hu() -> dict[tuple[str, float, float], float]:
    """Table I's PO-HU column by (cell, Q, q)."""
    text = resources.files("cotransport.assets").joinpath("paper_table1.csv").read_text()
    return {
        (row["traj"], float(row["Q"]), float(row["q"])): float(row["PO-HU"])
        for row in csv.DictReader(text.splitlines())
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--trials", type=int, default=12)
    args = parser.parse_args()
    kin = FetchKinematics()
    start = kin.ee_pose(np.zeros(2), np.array(CARRY_POSTURE))
    paper = paper_po_hu()
    for name, paces in PACES_MPS.items():
        cells = [key for key in paper if key[0].startswith(name)]
        print(f"{name}: PO-HU mean C_total over {args.trials} trials, cells", cells)
        best = (np.inf, 0.0)
        for pace in paces:
            path = SHAPES[name](start, pace).poses - start
            ours = []
            for cell, Q, q in cells:
                reference = "nominal" if cell.endswith("_N") else "predicted"
                spec = RunSpec(
                    path=path.tolist(), reference=reference, Q=Q, q=q, trials=args.trials,
                    algorithms=["PO-HU"], sampling="random",
                )  # fmt: skip
                result = run_trials(spec, spec.algorithms[0], range(args.trials), kinematics=kin)
                ours.append(float(result.cost_total.mean()))
            ratio = np.array(ours) / [paper[c] for c in cells]
            error = float(np.sqrt(np.mean(np.log(ratio) ** 2)))
            best = min(best, (error, pace))
            costs = " ".join(f"{c:7.0f}" for c in ours)
            print(f"  {pace:.2f} m/s: {costs}  rms log error {error:.3f}")
        print(f"  best: {best[1]:.2f} m/s (rms log error {best[0]:.3f})", flush=True)


if __name__ == "__main__":
    main()
