"""``python -m cotransport.services.recorder``."""

from cotransport.runtime.process import run_main

run_main("cotransport.services.recorder.service")
