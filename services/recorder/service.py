"""Recorder service: every key of a robot, or of any key expression, into one MCAP file.

``cotransport-recorder record --robot fetch0 --out run.mcap`` records
``cotransport/fetch0/**`` until SIGTERM or SIGINT, then writes the summary: a complete,
indexed file that Foxglove opens. A recorder killed with SIGKILL leaves its chunks up to the
last flush (at most ``--flush-interval`` seconds old); ``cotransport-recorder repair
killed.mcap --out fixed.mcap`` rewrites them as a complete file.
"""

from __future__ import annotations

import argparse
import logging
import threading
from collections.abc import Sequence
from pathlib import Path

import zenoh

from cotransport.runtime import zenoh_config
from cotransport.runtime.process import stop_on_signals
from cotransport.runtime.recording import (
    DEFAULT_CHUNK_BYTES,
    DEFAULT_FLUSH_INTERVAL_S,
    SessionRecorder,
    recover_messages,
    repair,
)
from cotransport.wire import keys
from cotransport.wire.messages import Contract

log = logging.getLogger("cotransport.recorder")


def record(
    conf: zenoh.Config,
    key_expr: str,
    out: Path,
    stop: threading.Event,
    chunk_size: int = DEFAULT_CHUNK_BYTES,
    flush_interval_s: float = DEFAULT_FLUSH_INTERVAL_S,
) -> SessionRecorder:
    """Record ``key_expr`` to ``out`` until ``stop`` is set; returns the closed recorder."""
    with zenoh.open(conf) as session:
        recorder = SessionRecorder(
            session, key_expr, out, Contract(),
            chunk_size=chunk_size, flush_interval_s=flush_interval_s,
        )  # fmt: skip
        log.info("recording %s to %s", key_expr, out)
        stop.wait()
        recorder.close()
    written = recorder.recorder.counts
    rejected = sum(recorder.recorder.rejected.values())
    log.info(
        "recorded %d samples (%d messages on %d channels, %d rejected) to %s",
        recorder.received,
        sum(written.values()),
        len(written),
        rejected,
        out,
    )
    return recorder


def cmd_record(args: argparse.Namespace) -> int:
    key_expr = args.key_expr or f"{keys.PREFIX}/{args.robot}/**"
    stop = stop_on_signals()
    record(zenoh_config.from_args(args), key_expr, Path(args.out), stop, args.chunk_size,
           args.flush_interval)  # fmt: skip
    return 0


def cmd_repair(args: argparse.Namespace) -> int:
    recovered = recover_messages(Path(args.source))
    if recovered.complete:
        log.info("%s is complete; writing a copy anyway", args.source)
    count = repair(Path(args.source), Path(args.out))
    print(f"{count} messages recovered from {args.source} into {args.out}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="cotransport-recorder", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    rec = sub.add_parser("record", help="record a robot's keys to MCAP until stopped")
    zenoh_config.add_arguments(rec)
    rec.add_argument("--robot", default="fetch0", help="records cotransport/<robot>/**")
    rec.add_argument("--key-expr", default=None, help="record this key expression instead")
    rec.add_argument("--out", required=True, help="the MCAP file to write")
    rec.add_argument("--chunk-size", type=int, default=DEFAULT_CHUNK_BYTES, help="bytes")
    rec.add_argument(
        "--flush-interval",
        type=float,
        default=DEFAULT_FLUSH_INTERVAL_S,
        help="close and flush the chunk in progress at least this often (s)",
    )
    fix = sub.add_parser("repair", help="rewrite a killed recorder's file as a complete one")
    fix.add_argument("source")
    fix.add_argument("--out", required=True)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    if args.command == "record":
        return cmd_record(args)
    return cmd_repair(args)
