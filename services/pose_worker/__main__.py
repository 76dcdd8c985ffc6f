"""``python -m cotransport.services.pose_worker``."""

from cotransport.runtime.process import run_main

run_main("cotransport.services.pose_worker.service")
