"""``python -m cotransport.services.sim``."""

from cotransport.runtime.process import run_main

run_main("cotransport.services.sim.service")
