"""The generated control_msgs classes carry the md5 sums of ROS noetic's control_msgs.

actionlib connects a client and a server only when the message md5 sums agree, so these
sums decide whether the bridge can talk to a real Fetch at all.
"""

from __future__ import annotations

import importlib.util
import json
import subprocess
from pathlib import Path
from typing import Protocol

GENERATE_MSGS = (
    Path(__file__).resolve().parents[2] / "services" / "fetch_bridge" / "generate_msgs.py"
)


class DebianPython(Protocol):
    """What these tests use of the ``debian_python`` fixture."""

    def run(
        self, *args: str, pythonpath: Path | None = None
    ) -> subprocess.CompletedProcess[str]: ...


def _noetic_md5() -> dict[str, str]:
    # generate_msgs.py imports genpy only when generating, so its table loads here too.
    spec = importlib.util.spec_from_file_location("generate_msgs", GENERATE_MSGS)
    assert spec is not None
    assert spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    table: dict[str, str] = module.NOETIC_MD5
    return table


def test_generated_md5_sums_equal_ros_noetic(
    ros_gen_dir: Path, debian_python: DebianPython
) -> None:
    expected = _noetic_md5()
    script = (
        "import json, sys, control_msgs.msg as m; "
        "print(json.dumps({n: getattr(m, n)._md5sum for n in sys.argv[1:]}))"
    )
    done = debian_python.run("-c", script, *expected, pythonpath=ros_gen_dir)
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout) == expected


def test_generated_goal_round_trips_through_serialization(
    ros_gen_dir: Path, debian_python: DebianPython
) -> None:
    script = """
import io
from control_msgs.msg import FollowJointTrajectoryGoal, JointTolerance
from trajectory_msgs.msg import JointTrajectoryPoint
import genpy
goal = FollowJointTrajectoryGoal()
goal.trajectory.joint_names = ["shoulder_pan_joint"]
goal.trajectory.points = [JointTrajectoryPoint(positions=[0.25], time_from_start=genpy.Duration(1))]
goal.goal_tolerance = [JointTolerance("shoulder_pan_joint", 0.01, 0.0, 0.0)]
goal.goal_time_tolerance = genpy.Duration(0, 500000000)
buf = io.BytesIO()
goal.serialize(buf)
back = FollowJointTrajectoryGoal().deserialize(buf.getvalue())
assert back == goal, (back, goal)
print("ok")
"""
    done = debian_python.run("-c", script, pythonpath=ros_gen_dir)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "ok"
