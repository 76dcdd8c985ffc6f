#!/usr/bin/python3
"""Generate the Python classes of the control_msgs definitions that the Fetch bridge carries.

Debian packages rospy and most ROS 1 message packages, but not control_msgs, so the bridge
keeps the ROS noetic (control_msgs 1.5.x) definitions of the one action it needs,
``control_msgs/FollowJointTrajectory``, under ``msg/control_msgs/`` and turns them into genpy
classes at setup time. Run it with Debian's interpreter, which has genpy::

    /usr/bin/python3 services/fetch_bridge/generate_msgs.py --verify

The classes land in ``services/fetch_bridge/ros_gen/control_msgs/msg/`` (``--out`` moves
them); put the ``ros_gen`` folder on ``PYTHONPATH`` to ``import control_msgs.msg``.
``--verify`` compares each class's md5 sum with the one a real ROS noetic robot uses, since
actionlib refuses to connect when they differ.
"""

from __future__ import annotations

import argparse
import importlib
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

PACKAGE = "control_msgs"
HERE = Path(__file__).resolve().parent
SOURCE_DIR = HERE / "msg" / PACKAGE
DEFAULT_OUT_DIR = HERE / "ros_gen"

# Debian's libactionlib-msgs-dev ships the same action-to-message expansion that catkin runs.
GENACTION = Path("/usr/lib/actionlib_msgs/genaction.py")
# Debian's ros-*-msgs packages install the .msg sources of the dependencies here.
DEBIAN_MSG_SHARE = Path("/usr/share")
DEPENDENCIES = ("std_msgs", "actionlib_msgs", "trajectory_msgs", "geometry_msgs")

# md5 sums of control_msgs 1.5.x as built by ROS noetic; they only depend on field types and
# names, so equality means a real Fetch's controllers accept our goals. Reference values:
# rosserial headers generated from a ROS 1 install (IFL-CAMP/supra,
# rosserial_libs/ros_lib/control_msgs/*.h) and the ROS.NET generator tests that list all
# seven FollowJointTrajectory sums together.
NOETIC_MD5 = {
    "FollowJointTrajectoryAction": "bc4f9b743838566551c0390c65f1a248",
    "FollowJointTrajectoryActionGoal": "cff5c1d533bf2f82dd0138d57f4304bb",
    "FollowJointTrajectoryActionResult": "c4fb3b000dc9da4fd99699380efcc5d9",
    "FollowJointTrajectoryActionFeedback": "d8920dc4eae9fc107e00999cce4be641",
    "FollowJointTrajectoryGoal": "69636787b6ecbde4d61d711979bc7ecb",
    "FollowJointTrajectoryResult": "493383b18409bfb604b4e26c676401d2",
    "FollowJointTrajectoryFeedback": "10817c60c2486ef6b33e97dcd87f4474",
    "JointTolerance": "f544fe9c16cf04547e135dd6063ff5be",
}

APT_HINT = (
    "install Debian's ROS 1 packages first (see services/fetch_bridge/README.md) and run "
    "this script with /usr/bin/python3"
)


class GenerationError(RuntimeError):
    """A step of the message generation failed; the message says which and why."""


def _expand_actions(action_files: list[Path], out_dir: Path) -> list[Path]:
    """Expand each ``.action`` into its seven ``.msg`` files with Debian's genaction.py.

    Args:
        action_files: the ``.action`` sources.
        out_dir: where the expanded ``.msg`` files are written.

    Returns:
        The expanded ``.msg`` files, sorted.
    """
    if not GENACTION.is_file():
        raise GenerationError(f"{GENACTION} not found (package libactionlib-msgs-dev): {APT_HINT}")
    for action_file in action_files:
        done = subprocess.run(
            [sys.executable, str(GENACTION), str(action_file), "-o", str(out_dir)],
            capture_output=True,
            text=True,
            check=False,
        )
        if done.returncode != 0:
            raise GenerationError(f"genaction.py failed on {action_file}:\n{done.stderr}")
    return sorted(out_dir.glob("*.msg"))


def generate(out_dir: Path = DEFAULT_OUT_DIR) -> Path:
    """Generate the ``control_msgs`` Python package under ``out_dir``.

    Args:
        out_dir: folder that receives ``control_msgs/__init__.py`` and ``control_msgs/msg/``;
            a previous ``control_msgs`` package there is replaced, so no stale class survives.

    Returns:
        The generated ``control_msgs/msg`` folder.
    """
    # genpy and genmsg exist only in Debian's interpreter, so import them late: the md5
    # table above stays importable from the project's virtual environment.
    try:
        import genpy.generate_initpy  # type: ignore[import-not-found]
        import genpy.generator  # type: ignore[import-not-found]
    except ImportError as exc:
        raise GenerationError(f"cannot import genpy ({exc}): {APT_HINT}") from exc

    missing = [dep for dep in DEPENDENCIES if not (DEBIAN_MSG_SHARE / dep / "msg").is_dir()]
    if missing:
        packages = " ".join("ros-" + dep.replace("_", "-") for dep in missing)
        raise GenerationError(f"message sources missing for {missing} ({packages}): {APT_HINT}")

    package_dir = out_dir / PACKAGE
    msg_out_dir = package_dir / "msg"
    if package_dir.exists():
        shutil.rmtree(package_dir)
    msg_out_dir.mkdir(parents=True)

    with tempfile.TemporaryDirectory(prefix="control_msgs_action_") as tmp:
        expanded_dir = Path(tmp)
        action_msgs = _expand_actions(
            sorted((SOURCE_DIR / "action").glob("*.action")), expanded_dir
        )
        msg_files = sorted((SOURCE_DIR / "msg").glob("*.msg")) + action_msgs
        search_path = {PACKAGE: [str(SOURCE_DIR / "msg"), str(expanded_dir)]}
        search_path.update({dep: [str(DEBIAN_MSG_SHARE / dep / "msg")] for dep in DEPENDENCIES})
        status = genpy.generator.MsgGenerator().generate_messages(
            PACKAGE, [str(f) for f in msg_files], str(msg_out_dir), search_path
        )
        if status:
            raise GenerationError(f"genpy failed with status {status}")
    genpy.generate_initpy.write_modules(str(msg_out_dir))
    (package_dir / "__init__.py").write_text("")
    return msg_out_dir


def verify(out_dir: Path = DEFAULT_OUT_DIR) -> dict[str, tuple[str, str]]:
    """Compare the generated classes' md5 sums with ROS noetic's.

    Args:
        out_dir: the folder given to :func:`generate`.

    Returns:
        ``{class name: (generated md5, noetic md5)}`` for every class in :data:`NOETIC_MD5`.
    """
    sys.path.insert(0, str(out_dir))
    msg_module = importlib.import_module(f"{PACKAGE}.msg")
    return {
        name: (getattr(msg_module, name)._md5sum, expected) for name, expected in NOETIC_MD5.items()
    }


def main(argv: list[str] | None = None) -> int:
    """Command line entry point; returns the process exit status."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT_DIR, help="output folder")
    parser.add_argument(
        "--verify", action="store_true", help="fail unless md5 sums equal ROS noetic's"
    )
    args = parser.parse_args(argv)
    try:
        msg_out_dir = generate(args.out)
    except GenerationError as exc:
        print(f"generate_msgs: {exc}", file=sys.stderr)
        return 2
    classes = [p for p in msg_out_dir.glob("_*.py") if p.name != "__init__.py"]
    print(f"generated {len(classes)} classes in {msg_out_dir}")
    if not args.verify:
        return 0
    mismatched = 0
    for name, (generated, expected) in verify(args.out).items():
        ok = generated == expected
        mismatched += not ok
        print(f"{'ok      ' if ok else 'MISMATCH'} {name:37} {generated}  noetic {expected}")
    return 1 if mismatched else 0


if __name__ == "__main__":
    sys.exit(main())
