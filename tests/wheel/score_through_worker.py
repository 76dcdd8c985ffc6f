"""Run by tests/test_wheel.py with the fresh environment's interpreter, from outside the
source tree: one scoring request to the installed pose worker through the installed pool.

Prints one JSON object: where cotransport was imported from, and the costs.
Usage: python score_through_worker.py ENDPOINT WORKER_ID REQUEST.npz
"""

import json
import sys

import numpy as np
import zenoh

import cotransport
from cotransport.numerics import _kernels
from cotransport.numerics.dare import CostWeights
from cotransport.numerics.kinematics import FetchKinematics
from cotransport.numerics.planning import Block, ScoreError
from cotransport.runtime import zenoh_config
from cotransport.runtime.pool import WorkerPool
from cotransport.wire.messages import Contract

endpoint, worker_id, request = sys.argv[1:4]
arrays = np.load(request)
block = Block(
    CostWeights(Q=arrays["Q"], R=arrays["R"], Sigma=arrays["Sigma"], kappa=float(arrays["kappa"])),
    arrays["candidates"],
    arrays["base_xy"],
    arrays["theta0"],
    arrays["r_horizon"],
    0.1,
    ScoreError.CANDIDATE,
)
conf = zenoh_config.config("client", [endpoint], [], None)
with zenoh.open(conf) as session:
    pool = WorkerPool(
        session,
        Contract(),
        FetchKinematics(),
        deadline_s=5.0,
        max_deadline_s=10.0,
        local_choice=False,
    )
    if not pool.wait_for(1, 30.0):
        sys.exit("the pose worker did not come up")
    (scores,) = pool([block])
    pool.close()
print(
    json.dumps(
        {
            "package": cotransport.__file__,
            "kernels": _kernels.__file__,
            "costs": scores.costs.tolist(),
            "origins": [scores.origins[i] for i in scores.origin.ravel()],
        }
    )
)
