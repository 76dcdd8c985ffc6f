"""Planner: Algorithm 1 every control step over the pose-worker pool; runs experiments."""
