"""The planner host's side of the multi-host tests, run in its network namespace.

``python -m tests.deploy.netns_planner --connect EP --workers N [--spec JSON]`` waits for N
pose workers and prints the live ones as JSON; with ``--spec`` it then runs that trial
through the stack (runtime/remote.py, the pose-worker pool with its deadline and
local fallback) and prints ``progress <step>`` lines while it runs, then one JSON line with
the result and, per step, when it was planned, who scored its candidates and whether it
met its deadline (and its planning time).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import uuid
from collections.abc import Sequence
from typing import Any

import zenoh

from cotransport.numerics.kinematics import FetchKinematics
from cotransport.numerics.planning import Plan, Variant
from cotransport.numerics.trajectories import DT_S
from cotransport.runtime import zenoh_config
from cotransport.runtime.pool import WorkerPool
from cotransport.runtime.remote import Lane, run_batch
from cotransport.spec import RunSpec
from cotransport.wire.messages import Contract


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    zenoh_config.add_arguments(parser)
    parser.add_argument("--workers", type=int, default=0)
    parser.add_argument("--timeout", type=float, default=30.0, help="for the workers (s)")
    parser.add_argument(
        "--spec", help="a batch as JSON: RunSpec fields, variant, lanes (trials 0.., robot fetch0)"
    )
    parser.add_argument("--progress-every", type=int, default=10)
    parser.add_argument(
        "--spread", action="store_true", help="split every step over every live worker"
    )
    parser.add_argument(
        "--patient", action="store_true", help="wait for every worker's reply (30 s at most)"
    )
    parser.add_argument(
        "--pace-s", type=float, default=0.0,
        help="each step takes at least this long (s): a run a fault must fall inside",
    )  # fmt: skip
    args = parser.parse_args(argv)
    contract = Contract()
    kinematics = FetchKinematics()
    with zenoh.open(zenoh_config.from_args(args)) as session:
        deadlines: dict[str, Any] = {"deadline_s": 30.0, "max_deadline_s": 30.0}
        if not args.patient:
            deadlines = {}
        pool = WorkerPool(
            session, contract, kinematics, local_choice=False, spread=args.spread, **deadlines
        )
        pool.wait_for(args.workers, args.timeout)
        print(json.dumps({"live": pool.live()}), flush=True)
        if args.spec:
            fields = json.loads(args.spec)
            variant, lanes = fields.pop("variant", "PO-HU"), fields.pop("lanes", 1)
            spec = RunSpec(algorithms=[variant], trials=lanes, **fields)
            planned: list[tuple[int, list[str]]] = []

            def on_step(step: int, plans: list[Plan]) -> None:
                """Called once per step, when the step is planned."""
                who = sorted({w for plan in plans for w in plan.sources})
                planned.append((time.time_ns(), who))
                time.sleep(args.pace_s)
                if len(planned) % args.progress_every == 0:
                    print(f"progress {len(planned)}", flush=True)

            batch = [Lane(Variant.parse(variant), trial) for trial in range(lanes)]
            result = run_batch(
                session, contract, spec, batch, "fetch0", uuid.uuid4().hex, pool, kinematics,
                message_timeout_s=30.0, on_step=on_step,
            )  # fmt: skip
            steps: list[dict[str, Any]] = [
                {
                    "t_ns": t_ns,
                    "sources": who,
                    "deadline_met": bool(seconds <= DT_S),
                    "plan_us": float(seconds * 1e6),
                }
                for (t_ns, who), seconds in zip(planned, result.plan_seconds, strict=True)
            ]
            summary = {"cost_total": result.cost_total.tolist(), "steps": len(steps)}
            print(json.dumps({"result": summary, "steps": steps}), flush=True)
        pool.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
