"""``python -m cotransport.services.predictor``."""

from cotransport.runtime.process import run_main

run_main("cotransport.services.predictor.service")
