"""Can PO-HU and PO-NHU choose differently? The disturbance term across a step's candidates.

Along PO-HU trials (Q = 1000·I, q = 0.4, nominal r̃), at every 5th step, this prints the
median over steps of the spread of the disturbance term Σ tr(S P(k+1)) and of J* across the
step's candidates, and how often PO-HU and PO-NHU choose differently, for the paper's random
candidates (ρ = 0.05) and null-space ones (ρ = 0.02) (`cotransport.apps.disturbance_term`;
`table1.md` reports the same for its figure cell).
Run: ``.venv/bin/python scripts/disturbance_spread.py [--trials 5] [--trajectories A,B]``
(under a minute).
"""

from __future__ import annotations

import argparse

from cotransport.apps.disturbance_term import disturbance_spread
from cotransport.apps.options import add_trajectory_pair
from cotransport.numerics.kinematics import FetchKinematics
from cotransport.spec import RunSpec


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--trials", type=int, default=5)
    add_trajectory_pair(parser)
    args = parser.parse_args()
    kin = FetchKinematics()
    for trajectory in args.trajectories:
        for sampling in ("random", "nullspace"):
            spec = RunSpec(trajectory=trajectory, sampling=sampling, trials=args.trials)
            spread = disturbance_spread(spec, args.trials, kinematics=kin)
            print(f"  {trajectory}, {sampling:9s}: {spread}")


if __name__ == "__main__":
    main()
