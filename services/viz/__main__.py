"""``python -m cotransport.services.viz``."""

from cotransport.runtime.process import run_main

run_main("cotransport.services.viz.service")
