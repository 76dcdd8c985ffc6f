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
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NoReturn

import zenoh

from cotransport.runtime import zenoh_config
from cotransport.runtime.process import serve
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

#: Writing the summary of a long recording takes a while; compose waits 10 s before SIGKILL.
CLOSE_TIMEOUT_S = 8.0


class Recording:
    """The service: one recorder on the session; closing it finishes the file."""

    def __init__(self, session: zenoh.Session, key_expr: str, out: Path, **options: Any) -> None:
        self.recorder = SessionRecorder(session, key_expr, out, Contract(), **options)
        log.info("recording %s to %s", key_expr, out)

    def close(self) -> None:
        """Finish the file; raises when the writer failed (the process then exits 1)."""
        self.recorder.close()
        inner = self.recorder.recorder
        log.info(
            "recorded %d samples (%d messages on %d channels, %d rejected, %d left out while "
            "the writer was behind) to %s",
            self.recorder.received,
            sum(inner.counts.values()),
            len(inner.counts),
            inner.rejected_total,
            self.recorder.dropped,
            inner.path,
        )


def cmd_record(args: argparse.Namespace) -> NoReturn:
    key_expr = args.key_expr or f"{keys.PREFIX}/{args.robot}/**"
    options = {"chunk_size": args.chunk_size, "flush_interval_s": args.flush_interval}
    serve(
        zenoh_config.from_args(args),
        "recorder",
        lambda session: Recording(session, key_expr, Path(args.out), **options),
        close_timeout_s=CLOSE_TIMEOUT_S,
    )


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
    if args.command == "record":
        cmd_record(args)  # serves until SIGTERM or SIGINT, then exits
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    return cmd_repair(args)
