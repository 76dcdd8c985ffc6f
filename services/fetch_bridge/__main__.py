"""``python -m cotransport.services.fetch_bridge``."""

from cotransport.runtime.process import run_main

run_main("cotransport.services.fetch_bridge.service")
