"""Pose worker: scores candidate poses θ̄ for the planner (stateless, horizontally scaled)."""
