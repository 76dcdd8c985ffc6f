"""Planner: Algorithm 1 every control step over the pose-worker pool; runs experiments."""

from cotransport.extras import ensure_installed

# Checked before any module of the planner loads them: a planner without its extra stops
# here, naming it. torch is left out: only runs on the LSTM's horizons need it.
ensure_installed("planner", "planner", "fastapi", "uvicorn", "pydantic_settings", "httpx")
ensure_installed("planner", "planner", "matplotlib", "mcap")
