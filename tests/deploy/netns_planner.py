"""The planner host's side of the multi-host tests, run in its network namespace.

``python -m tests.deploy.netns_planner --connect EP --workers N [--spec JSON]`` waits for N
pose workers and prints the live ones as JSON; with ``--spec`` it then runs that trial
through the stack (services/planner/runs.py, the pose-worker pool with its deadline and
local fallback) and prints ``progress <step>`` lines while it runs, then one JSON line with
the result and, per step, when it was planned, who scored its candidates and whether it
met its deadline (and its planning time).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Sequence
from typing import Any

import zenoh

from cotransport.numerics.kinematics import FetchKinematics
from cotransport.numerics.planning import LocalScorer
from cotransport.runtime import zenoh_config
from cotransport.runtime.pool import WorkerPool
from cotransport.services.planner.runs import execute_run, trial_run
from cotransport.wire.messages import Contract


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    zenoh_config.add_arguments(parser)
    parser.add_argument("--workers", type=int, default=0)
    parser.add_argument("--timeout", type=float, default=30.0, help="for the workers (s)")
    parser.add_argument("--spec", help="a RunSpec's fields as JSON (robot and run_id given)")
    parser.add_argument("--progress-every", type=int, default=10)
    args = parser.parse_args(argv)
    contract = Contract()
    kinematics = FetchKinematics()
    with zenoh.open(zenoh_config.from_args(args)) as session:
        pool = WorkerPool(session, contract, LocalScorer(kinematics))
        pool.wait_for(args.workers, args.timeout)
        print(json.dumps({"live": pool.live()}), flush=True)
        if args.spec:
            planned: list[tuple[int, list[str]]] = []

            def sources() -> dict[str, list[int]]:
                """Called once per step, when the step is planned."""
                planned.append((time.time_ns(), sorted(pool.last_sources)))
                if len(planned) % args.progress_every == 0:
                    print(f"progress {len(planned)}", flush=True)
                return pool.last_sources

            run = trial_run("fetch0", **json.loads(args.spec))
            result = execute_run(
                session, contract, run, pool, kinematics,
                message_timeout_s=30.0, sources=sources,
            )  # fmt: skip
            steps: list[dict[str, Any]] = [
                {
                    "t_ns": t_ns,
                    "sources": who,
                    "deadline_met": record["deadline_met"],
                    "plan_us": record["plan_us"],
                }
                for (t_ns, who), record in zip(planned, result.records, strict=True)
            ]
            print(json.dumps({"result": result.summary(), "steps": steps}), flush=True)
        pool.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
