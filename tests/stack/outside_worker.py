"""A pose worker written from the contract alone (schemas/scoring.md, schemas/keys.md and the
model file), as a third party would: Zenoh, numpy and the standard library, nothing of
cotransport. ``python -m stack.outside_worker --connect ENDPOINT --id ID --model URDF``.

It serves ``cotransport/evaluate/<id>`` and holds the liveliness token
``cotransport/workers/<id>`` from the same session, and answers every candidate_request
with J* of each candidate, one candidate at a time, in plain numpy.
"""

from __future__ import annotations

import argparse
import json
import math
import signal
import struct
import sys
import threading
import time
import xml.etree.ElementTree as ET
from typing import Any

import numpy as np
import zenoh

# ---------------------------------------------------------------- the model (scoring.md §1)

TORSO_M = 0.2
TOOL = "gripper_link"
THETA = [
    "base_yaw_joint", "shoulder_pan_joint", "shoulder_lift_joint", "upperarm_roll_joint",
    "elbow_flex_joint", "forearm_roll_joint", "wrist_flex_joint", "wrist_roll_joint",
]  # fmt: skip
GIMBAL_MARGIN = 0.01


def rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rodrigues: the rotation by ``angle`` about the unit ``axis``."""
    x, y, z = axis
    k = np.array([[0, -z, y], [z, 0, -x], [-y, x, 0]])
    return np.eye(3) + math.sin(angle) * k + (1 - math.cos(angle)) * (k @ k)


def rpy_matrix(roll: float, pitch: float, yaw: float) -> np.ndarray:
    z, y, x = np.array([0, 0, 1.0]), np.array([0, 1.0, 0]), np.array([1.0, 0, 0])
    return rotation(z, yaw) @ rotation(y, pitch) @ rotation(x, roll)


def numbers(node: ET.Element | None, name: str, default: str) -> np.ndarray:
    """A URDF attribute of three numbers (``xyz``, ``rpy``)."""
    text = node.get(name, default) if node is not None else default
    return np.array([float(v) for v in text.split()])


class Chain:
    """The joints from the model's root to the tool link, as the URDF gives them."""

    def __init__(self, path: str) -> None:
        root = ET.parse(path).getroot()
        by_child = {j.find("child").get("link"): j for j in root.iter("joint")}  # type: ignore[union-attr]
        self.joints: list[tuple[str, np.ndarray, np.ndarray, np.ndarray]] = []
        link = TOOL
        while link in by_child:
            joint = by_child[link]
            origin = joint.find("origin")
            place = rpy_matrix(*numbers(origin, "rpy", "0 0 0"))
            axis = numbers(joint.find("axis"), "xyz", "1 0 0")
            self.joints.append(
                (joint.get("name", ""), numbers(origin, "xyz", "0 0 0"), place, axis)
            )
            link = str(joint.find("parent").get("link"))  # type: ignore[union-attr]
        self.joints.reverse()

    def ee(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray, list[Any]]:
        """EE position and rotation in Ξ (base x, y = 0), and each θ joint's point and
        world axis."""
        p, R = np.zeros(3), np.eye(3)
        joints = []
        for name, xyz, place, axis in self.joints:
            p = p + R @ xyz
            R = R @ place
            if name in THETA:
                joints.append((p.copy(), R @ axis))
                R = R @ rotation(axis, theta[THETA.index(name)])
            elif name == "torso_lift_joint":
                p = p + R @ (TORSO_M * axis)
            # the base's prismatic joints sit at 0; fixed joints only place
        return p, R, joints


def euler_zyx(R: np.ndarray) -> np.ndarray:
    """(roll, pitch, yaw) of R = Rz(yaw)·Ry(pitch)·Rx(roll)."""
    cp = math.hypot(R[0, 0], R[1, 0])
    return np.array(
        [math.atan2(R[2, 1], R[2, 2]), math.atan2(-R[2, 0], cp), math.atan2(R[1, 0], R[0, 0])]
    )


def pose_and_B(chain: Chain, theta: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray | None]:
    """s(θ) in Ξ and B(θ) (6, 9), or None for B at gimbal lock (scoring.md §2-3)."""
    p, R, joints = chain.ee(theta)
    pose = np.concatenate([p, euler_zyx(R)])
    cp = math.hypot(R[0, 0], R[1, 0])
    if cp < math.sin(GIMBAL_MARGIN):
        return pose, None
    cy, sy, sp = R[0, 0] / cp, R[1, 0] / cp, -R[2, 0]
    B = np.zeros((6, 9))
    B[0, 0], B[1, 0] = dt * math.cos(theta[0]), dt * math.sin(theta[0])
    for i, (origin, w) in enumerate(joints):
        B[:3, i + 1] = dt * np.cross(w, p - origin)
        t = (cy * w[0] + sy * w[1]) / cp
        B[3:, i + 1] = dt * np.array([t, -sy * w[0] + cy * w[1], w[2] + sp * t])
    return pose, B


def wrap(a: np.ndarray) -> np.ndarray:
    return math.pi - np.mod(math.pi - a, 2 * math.pi)


def j_star(B: np.ndarray, e0: np.ndarray, r: np.ndarray, Q: np.ndarray, R: np.ndarray,
           S: np.ndarray, cH: float) -> float:  # fmt: skip
    """Theorem 1 (scoring.md §4): the expected cost of the horizon r (H+1, 6) from e0."""
    d = r[:-1] - r[1:]
    d[:, 3:] = wrap(d[:, 3:])
    P, p, c = Q.copy(), np.zeros(6), cH
    for k in range(len(d) - 1, -1, -1):
        M = np.linalg.solve(R + B.T @ P @ B, B.T)
        g = P @ d[k] + p
        c = c + d[k] @ P @ d[k] + np.trace(S @ P) - g @ B @ M @ g + 2 * d[k] @ p
        p = p + P @ d[k] - P @ B @ M @ P @ d[k] - P @ B @ M @ p
        P = Q + P - P @ B @ M @ P
    return float(e0 @ P @ e0 + 2 * e0 @ p + c)


# ---------------------------------------------------------------- frames (keys.md, Frames)


def unpack(payload: bytes) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    magic, length = struct.unpack_from("<4sI", payload)
    assert magic == b"CTF1"
    header = json.loads(payload[8 : 8 + length])
    offset = 8 + length + (-(8 + length) % 8)
    arrays = {}
    for name, shape in header["arrays"]:
        count = math.prod(shape)
        arrays[name] = np.frombuffer(payload, "<f8", count, offset).reshape(shape)
        offset += 8 * count
    return header, arrays


def pack(header: dict[str, Any], arrays: list[tuple[str, np.ndarray]]) -> bytes:
    head = {**header, "arrays": [[n, list(a.shape)] for n, a in arrays]}
    text = json.dumps(head, separators=(",", ":")).encode()
    pad = b"\0" * (-(8 + len(text)) % 8)
    data = b"".join(np.ascontiguousarray(a, "<f8").tobytes() for _, a in arrays)
    return struct.pack("<4sI", b"CTF1", len(text)) + text + pad + data


# ---------------------------------------------------------------- the worker


def score(chain: Chain, payload: bytes, worker: str) -> bytes:
    started = time.perf_counter()
    header, arrays = unpack(payload)
    out, blocks = [], []
    for j, block in enumerate(header["blocks"]):
        problem = header["problems"][block["problem"]]
        i = block["problem"]
        Q, R, Sigma = arrays[f"p{i}.Q"], arrays[f"p{i}.R"], arrays[f"p{i}.Sigma"]
        S = np.zeros((6, 6))
        S[:3, :3] = Sigma
        dt, kappa = problem["dt_s"], problem["kappa"]
        cands, bases = arrays[f"b{j}.candidates"], arrays[f"b{j}.base_xy"]
        theta0s, horizons = arrays[f"b{j}.theta0"], arrays[f"b{j}.r_horizon"]
        costs = np.empty(cands.shape[:2])
        for t in range(cands.shape[0]):
            current, _ = pose_and_B(chain, theta0s[t], dt)
            for n in range(cands.shape[1]):
                theta = cands[t, n]
                pose, B = pose_and_B(chain, theta, dt)
                if B is None:
                    costs[t, n] = math.inf
                    continue
                s = current if problem["score_error"] == "current" else pose
                e0 = s - horizons[t, 0]
                e0[:2] += bases[t]
                e0[3:] = wrap(e0[3:])
                cH = kappa * float(np.sum((theta - theta0s[t]) ** 2))
                costs[t, n] = j_star(B, e0, horizons[t], Q, R, S, cH)
        out.append((f"b{j}.costs", costs))
        blocks.append({"trials": block["trials"], "candidates": block["candidates"]})
    elapsed = (time.perf_counter() - started) * 1e6
    reply = {"request_id": header["request_id"], "worker": worker, "elapsed_us": elapsed,
             "blocks": blocks}  # fmt: skip
    return pack(reply, out)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--connect", required=True)
    parser.add_argument("--id", required=True)
    parser.add_argument("--model", required=True)
    args = parser.parse_args()
    chain = Chain(args.model)
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", json.dumps([args.connect]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    served = 0

    def on_query(query: zenoh.Query) -> None:
        nonlocal served
        with query:  # always finalized
            payload = query.payload.to_bytes() if query.payload is not None else b""
            try:
                reply = score(chain, payload, args.id)
            except Exception as exc:  # a request it cannot read: refused, never a crash
                error = {"ok": False, "service": args.id, "error": str(exc)[:500]}
                query.reply_err(json.dumps(error).encode())
                return
            query.reply(query.key_expr, reply)
            served += 1

    with zenoh.open(conf) as session:
        queryable = session.declare_queryable(f"cotransport/evaluate/{args.id}", on_query)
        token = session.liveliness().declare_token(f"cotransport/workers/{args.id}")
        print(f"outside worker {args.id} ready", flush=True)
        while not stop.wait(0.1):
            pass
        token.undeclare()
        queryable.undeclare()
    print(f"outside worker {args.id} served {served}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
