"""Simulator: the Fetch under MuJoCo (or exact kinematics) and the human, on the bridge's keys."""

from cotransport.extras import ensure_installed

# MuJoCo is imported by the first run that asks for it; a simulator without it stops at once.
ensure_installed("sim", "simulator", "mujoco")
