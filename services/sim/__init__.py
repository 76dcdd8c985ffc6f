"""Simulator: the Fetch under MuJoCo (or exact kinematics) and the human, on the bridge's keys."""
