"""``python -m cotransport.services.planner``."""

from cotransport.runtime.process import run_main

run_main("cotransport.services.planner.service")
