"""The bridge watchdog's stop time, with and without a flood on each key it hears.

One bridge process in front of Debian's rosmaster and the fake Fetch (tests/ros), one run:
each round sends one command and falls silent, without a flood and then under each of
``tests/ros/flood.py``'s floods in turn (the largest legal payload and a 19.8 MB one, on the
e-stop, command and setup keys), so that every condition shares the machine's load. The
stop time is the zero Twist's arrival at the robot after the command's, as
``fetch_probe.py listen`` saw them. Prints, per condition: median and max (s), and the
ratio of the median to the median without a flood (inf: no stop while the flood went on);
and the load average at the end. The watchdog is 0.25 s: the stop must come within 0.3 s
of the command.

Run: ``.venv/bin/python scripts/bench_bridge_flood.py [--rounds 5]`` (about 3 min).
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

TESTS = Path(__file__).resolve().parents[1] / "tests"
sys.path.insert(0, str(TESTS))

from cotransport.apps.stack import local_stack  # noqa: E402
from ros.bridge_helpers import BRIDGE_MODULE, ROBOT, Wire  # noqa: E402
from ros.conftest import (  # noqa: E402
    CARRY_ARGS,
    GENERATE_MSGS,
    DebianPython,
    RosGraph,
    require_ros,
    ros_client_env,
    running_graph,
)
from ros.flood import KINDS  # noqa: E402
from ros.flooding import timed_stop  # noqa: E402

WATCHDOG_S = 0.25
NO_FLOOD = "no flood"


def rounds_of(
    graph: RosGraph, endpoint: str, rounds: int, conditions: list[str | None]
) -> dict[str, list[float]]:
    """Each condition's stop times (s; inf: no stop while the flood went on), in turns."""
    stops: dict[str, list[float]] = {c or NO_FLOOD: [] for c in conditions}
    wire = Wire(endpoint)
    try:
        run_id, reply = wire.setup()  # 50 points: 49 commands
        if not reply["ok"]:
            sys.exit(f"setup refused: {reply}")
        step = 0
        for round_ in range(rounds):
            for kind in conditions:
                stop = timed_stop(graph, endpoint, wire, run_id, step, kind)
                step += 1
                name = kind or NO_FLOOD
                stops[name].append(math.inf if stop.stop_s is None else stop.stop_s)
                print(f"round {round_}: {name:14} {stops[name][-1]:.3f} s, {stop.sent} sent")
    finally:
        wire.close()
    return stops


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--kinds", nargs="+", choices=KINDS, default=KINDS, help="floods")
    args = parser.parse_args()
    conditions: list[str | None] = [None, *args.kinds]
    if not 0 < args.rounds * len(conditions) < 50:
        parser.error(f"--rounds: 1 to {49 // len(conditions)} (one run of 50 steps)")
    require_ros()
    with tempfile.TemporaryDirectory() as tmp:
        ros_gen = Path(tmp) / "ros_gen"
        done = DebianPython().run(str(GENERATE_MSGS), "--out", str(ros_gen))
        if done.returncode != 0:
            sys.exit(f"generate_msgs.py failed:\n{done.stderr}")
        with running_graph(Path(tmp), ros_gen, CARRY_ARGS) as graph:
            os.environ.update(ros_client_env(graph))
            with local_stack(Path(tmp) / "stack", workers=0, services=()) as stack:
                stack.start(
                    "bridge", BRIDGE_MODULE, "--robot", ROBOT, "--ros-gen", str(ros_gen),
                    "--watchdog-s", str(WATCHDOG_S),
                )  # fmt: skip
                stops = rounds_of(graph, stack.endpoint, args.rounds, conditions)
    base = statistics.median(stops[NO_FLOOD])
    print(f"\nzero Twist after the command's (s), watchdog {WATCHDOG_S} s, {args.rounds} rounds")
    print(f"{'condition':16} {'median':>7} {'max':>7} {'median / no flood':>18}")
    for name, values in stops.items():
        median = statistics.median(values)
        print(f"{name:16} {median:7.3f} {max(values):7.3f} {median / base:18.2f}")
    print(subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip())
    return 0


if __name__ == "__main__":
    sys.exit(main())
