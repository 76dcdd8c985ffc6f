"""MCAP recordings of a robot's keys: typed JSON channels, with Foxglove poses beside them.

Every Zenoh key of a run (``cotransport/<robot>/state``, ``human``, ``horizon``, ``command``,
``events``, and ``estop`` when one is sent) becomes one MCAP channel of message encoding
``json`` whose schema (encoding ``jsonschema``) is the project's own schema of that message,
references inlined. What Foxglove draws of them is written a second time, on channels
below the key in Foxglove's well-known schemas (:mod:`~cotransport.runtime.scene`: the EE
pose, the human's handle, the horizon, the Fetch's link transforms, the step series, the
candidates, the run's log), and the model file once, on ``/robot_description``, so that
Foxglove's 3D panel draws the robot without a converter. The model file is also attached to
the file (``fetch.urdf``).

Log times are Unix-epoch nanoseconds of reception; publish times are the sender's
``stamp_us``. The file is written in chunks of ``chunk_size`` bytes, and the chunk in
progress is closed and flushed to the OS at least every ``flush_interval_s``: a recorder
killed with SIGKILL leaves a file without summary or footer whose chunks up to the last
flush :func:`recover_messages` reads back (and :func:`repair` rewrites as a valid file).
"""

from __future__ import annotations

import json
import logging
import math
import queue
import struct
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import IO, Any, NamedTuple

import zenoh

from cotransport.errors import ParameterError
from cotransport.extras import requires_extra
from cotransport.numerics.trajectories import MAX_PATH_POINTS
from cotransport.runtime.scene import (
    FOXGLOVE_SCHEMAS,
    ROBOT_DESCRIPTION_TOPIC,
    foxglove_views,
    robot_description,
)
from cotransport.wire.frames import PER_LANE, json_form_schema
from cotransport.wire.kinds import kind_of_key
from cotransport.wire.messages import BadMessage, Contract, parse_json

with requires_extra("recorder", "recorder"):
    import zstandard
    from mcap.exceptions import McapError
    from mcap.reader import make_reader
    from mcap.records import Channel, Chunk, Footer, Message, Schema
    from mcap.stream_reader import StreamReader, breakup_chunk
    from mcap.well_known import MessageEncoding, SchemaEncoding
    from mcap.writer import CompressionType, Writer

log = logging.getLogger("cotransport.runtime.recording")

#: Chunks close at this size (bytes, uncompressed): small enough that a killed recorder
#: loses little, large enough that compression and indexes stay worth it.
DEFAULT_CHUNK_BYTES = 64 * 1024
#: The chunk in progress is closed and flushed at least this often (s).
DEFAULT_FLUSH_INTERVAL_S = 0.5
#: Samples waiting for the writer, in payload bytes, before new ones are left out.
MAX_QUEUED_BYTES = 256 * 1024 * 1024
#: Samples waiting for the writer, however small, before new ones are left out (empty ones
#: cost their key and bookkeeping, about 200 bytes each).
MAX_QUEUED_SAMPLES = 65_536
#: Channels of keys of no known kind at most: keys beyond them (a flood of made-up keys) are
#: left out, counted, rather than making a file no viewer opens.
MAX_CHANNELS = 256
#: Channels of the known kinds (a robot's state, human, horizon, command, events, e-stop,
#: handle and their Foxglove views) at most: a budget of their own, so that made-up keys
#: cannot take the run's.
MAX_KNOWN_CHANNELS = 1024
#: Keys whose rejections are counted one by one; those of any further key are counted
#: together under :data:`OTHER_KEYS` (a flood of distinct keys costs no memory per key).
MAX_REJECTED_KEYS = 1024
OTHER_KEYS = "(other keys)"
#: On close, the samples still queued are written for at most this long (s), the rest left
#: out and counted: the file is finished whatever came before.
DRAIN_TIMEOUT_S = 3.0


class McapRecorder:
    """Writes the messages of cotransport keys to one MCAP file. Thread-safe.

    Args:
        path: The file to write (created or truncated).
        contract: Validates what is written; a message that breaks its schema is counted
            in ``rejected`` and left out (a typed channel holds only what its schema says).
        chunk_size: Chunks close at this many bytes (uncompressed).
        flush_interval_s: The chunk in progress is closed and flushed to the OS at least
            this often, by :meth:`write` or :meth:`flush_if_due`.
        foxglove: Also write the Foxglove channels and the model file (module docstring).
    """

    def __init__(
        self,
        path: Path,
        contract: Contract | None = None,
        *,
        chunk_size: int = DEFAULT_CHUNK_BYTES,
        flush_interval_s: float = DEFAULT_FLUSH_INTERVAL_S,
        foxglove: bool = True,
    ) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.contract = contract or Contract()
        self.flush_interval_s = flush_interval_s
        self.foxglove = foxglove
        self.counts: Counter[str] = Counter()  # topic -> messages written
        self.rejected: Counter[str] = Counter()  # key (or OTHER_KEYS) -> messages left out
        self.rejected_total = 0
        self._lock = threading.Lock()
        self._stream: IO[bytes] = self.path.open("wb")
        self._writer = Writer(self._stream, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        self._writer.start(profile="", library="cotransport")
        self._schema_ids: dict[str, int] = {}
        self._channel_ids: dict[str, int] = {}
        self._other_channels = 0  # of those, schema-less: keys of no known kind
        self._described = not foxglove  # the model file is on /robot_description
        self._last_flush = time.monotonic()
        self._closed = False

    # ------------------------------------------------------------------ channels

    def _schema(self, name: str) -> int:
        if name not in self._schema_ids:
            if name in FOXGLOVE_SCHEMAS:
                document = FOXGLOVE_SCHEMAS[name]
            elif name in PER_LANE:
                document = json_form_schema(name, self.contract.schemas[name])
            else:
                document = self.contract.schemas[name]
            data = json.dumps(document, separators=(",", ":")).encode()
            self._schema_ids[name] = self._writer.register_schema(
                name=name, encoding=SchemaEncoding.JSONSchema, data=data
            )
        return self._schema_ids[name]

    def _channel(self, topic: str, schema: str | None) -> int:
        if topic not in self._channel_ids:
            schema_id = self._schema(schema) if schema is not None else 0
            self._other_channels += schema is None
            self._channel_ids[topic] = self._writer.register_channel(
                topic=topic, message_encoding=MessageEncoding.JSON, schema_id=schema_id
            )
        return self._channel_ids[topic]

    # ------------------------------------------------------------------ writing

    def write(self, key: str, payload: bytes, log_time_ns: int | None = None) -> bool:
        """Record one message received on ``key``; False if it was left out.

        Known kinds are validated against their schema; other keys (an e-stop, a key of a
        later version) are recorded on a schema-less JSON channel if they are a JSON object.
        Keys below a known kind's (``…/state/ee_pose``: the Foxglove channels) are the
        recorder's own. At most :data:`MAX_CHANNELS` channels are made for keys of no known
        kind, and apart from them at most :data:`MAX_KNOWN_CHANNELS` for the known kinds:
        what else comes is left out and counted in ``rejected``.
        """
        log_time_ns = time.time_ns() if log_time_ns is None else log_time_ns
        kind = kind_of_key(key)
        try:
            parent = key.rpartition("/")[0]
            if kind is None and kind_of_key(parent) is not None:
                raise BadMessage("json", "$", "a key below a known one: the recorder's own")
            if key not in self._channel_ids:
                if kind is None and self._other_channels >= MAX_CHANNELS:
                    raise BadMessage("json", "$", f"over {MAX_CHANNELS} channels of other keys")
                known = len(self._channel_ids) - self._other_channels
                if kind is not None and known >= MAX_KNOWN_CHANNELS:
                    raise BadMessage(kind, "$", f"over {MAX_KNOWN_CHANNELS} channels")
            if kind in PER_LANE:  # a frame: recorded as its JSON form
                message = self.contract.decode_frame(kind, payload).json_form()
                payload = json.dumps(message, separators=(",", ":")).encode()
            elif kind is not None:
                message = self.contract.decode(kind, payload)
            else:
                message = parse_json(payload)
                if not isinstance(message, dict):
                    raise BadMessage("json", "$", "not an object")
        except (BadMessage, ValueError, UnicodeDecodeError) as exc:
            self._reject(key, exc)
            return False
        stamp = message.get("stamp_us")
        publish_ns = 1000 * stamp if isinstance(stamp, int) and stamp >= 0 else log_time_ns
        views = foxglove_views(kind, message) if self.foxglove and kind is not None else []
        with self._lock:
            if self._closed:
                return False
            self._add(key, kind, payload, log_time_ns, publish_ns)
            if views and not self._described:
                self._describe(log_time_ns, publish_ns)
            for suffix, schema, data in views:
                encoded = json.dumps(data, separators=(",", ":")).encode()
                self._add(f"{key}/{suffix}", schema, encoded, log_time_ns, publish_ns)
            self._flush_if_due_locked()
        return True

    def _reject(self, key: str, why: Exception) -> None:
        """Count a message left out, in constant time and memory whatever the keys."""
        self.rejected_total += 1
        known = key in self.rejected or len(self.rejected) < MAX_REJECTED_KEYS
        self.rejected[key if known else OTHER_KEYS] += 1
        count = self.rejected_total
        if count <= 10 or count % 1000 == 0:  # a flood is counted, not logged line by line
            log.warning("%s: left out of the recording (%d so far): %s", key, count, why)

    def _describe(self, log_ns: int, publish_ns: int) -> None:
        """The model file, once: a message for the 3D panel's URDF layer, and attached."""
        self._described = True
        urdf = robot_description()
        description = json.dumps({"data": urdf}).encode()
        self._add(ROBOT_DESCRIPTION_TOPIC, "std_msgs/String", description, log_ns, publish_ns)
        self._writer.add_attachment(log_ns, log_ns, "fetch.urdf", "application/xml", urdf.encode())

    def _add(
        self, topic: str, schema: str | None, data: bytes, log_ns: int, publish_ns: int
    ) -> None:
        channel = self._channel(topic, schema)
        self.counts[topic] += 1
        self._writer.add_message(
            channel_id=channel,
            log_time=log_ns,
            publish_time=publish_ns,
            data=data,
            sequence=self.counts[topic],
        )

    def _flush_if_due_locked(self) -> None:
        if time.monotonic() - self._last_flush >= self.flush_interval_s:
            self._writer.flush()
            self._last_flush = time.monotonic()

    def flush_if_due(self) -> None:
        """Close and flush the chunk in progress if ``flush_interval_s`` has passed."""
        with self._lock:
            if not self._closed:
                self._flush_if_due_locked()

    def flush(self) -> None:
        """Close the chunk in progress and hand everything to the OS now."""
        with self._lock:
            if not self._closed:
                self._writer.flush()
                self._last_flush = time.monotonic()

    def close(self) -> None:
        """Write the summary and footer: the file is complete and indexed."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._writer.finish()
            self._stream.close()

    def __enter__(self) -> McapRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class RecordingError(RuntimeError):
    """The recorder could not write its file (disk full, permissions, ...)."""


class SessionRecorder:
    """Records every sample of a key expression (e.g. ``cotransport/fetch0/**``) to MCAP.

    The Zenoh callback only queues the sample with its reception time; a thread of this
    recorder writes, and flushes on time even when nothing arrives. The queue holds at most
    ``max_queued_bytes`` of payload and ``max_queued_samples`` samples: a writer slower than
    the bus leaves samples out, counted in ``dropped``, rather than growing without bound. A
    writer that fails stops writing; the failure is raised by :meth:`close`.
    """

    def __init__(
        self,
        session: zenoh.Session,
        key_expr: str,
        path: Path,
        contract: Contract | None = None,
        *,
        chunk_size: int = DEFAULT_CHUNK_BYTES,
        flush_interval_s: float = DEFAULT_FLUSH_INTERVAL_S,
        max_queued_bytes: int = MAX_QUEUED_BYTES,
        max_queued_samples: int = MAX_QUEUED_SAMPLES,
    ) -> None:
        self.key_expr = key_expr
        self.recorder = McapRecorder(
            path, contract, chunk_size=chunk_size, flush_interval_s=flush_interval_s
        )
        self.received = 0
        self.dropped = 0
        self.failure: Exception | None = None
        self.max_queued_bytes = max_queued_bytes
        self.max_queued_samples = max_queued_samples
        self._queued_bytes = 0
        self._queued_samples = 0
        self._drain_until = math.inf  # monotonic time after which queued samples are let go
        self._lock = threading.Lock()
        self._queue: queue.SimpleQueue[tuple[str, bytes, int] | None] = queue.SimpleQueue()
        self._thread = threading.Thread(target=self._drain, name="mcap-writer", daemon=True)
        self._thread.start()
        self._subscriber = session.declare_subscriber(key_expr, self._on_sample)

    @property
    def path(self) -> Path:
        return self.recorder.path

    def _on_sample(self, sample: zenoh.Sample) -> None:
        payload = sample.payload.to_bytes()
        with self._lock:
            if (
                self._queued_bytes + len(payload) > self.max_queued_bytes
                or self._queued_samples >= self.max_queued_samples
            ):
                self.dropped += 1
                if self.dropped in (1, 10, 100) or self.dropped % 1000 == 0:
                    log.warning("recorder behind: %d samples left out", self.dropped)
                return
            self._queued_bytes += len(payload)
            self._queued_samples += 1
        self._queue.put((str(sample.key_expr), payload, time.time_ns()))

    def _drain(self) -> None:
        timeout_s = max(0.01, self.recorder.flush_interval_s / 2)
        while True:
            try:
                item = self._queue.get(timeout=timeout_s)
            except queue.Empty:
                self._write(self.recorder.flush_if_due)
                continue
            if item is None:
                return
            with self._lock:
                self._queued_bytes -= len(item[1])
                self._queued_samples -= 1
                if time.monotonic() > self._drain_until:
                    self.dropped += 1  # closing, out of time: the file comes first
                    continue
            self.received += 1
            self._write(self.recorder.write, *item)

    def _write(self, work: Callable[..., object], *args: Any) -> None:
        if self.failure is not None:
            return  # the file is broken: what follows is read and let go
        try:
            work(*args)
        except Exception as exc:  # kept, raised by close()
            log.error("recorder cannot write %s: %s", self.path, exc)
            self.failure = exc

    def close(self, drain_timeout_s: float = DRAIN_TIMEOUT_S) -> None:
        """Stop listening, write what is queued (for at most ``drain_timeout_s``: what is
        left then is counted in ``dropped``), finish the file; raises
        :class:`RecordingError` if any of it could not be written."""
        self._subscriber.undeclare()
        self._drain_until = time.monotonic() + drain_timeout_s
        self._queue.put(None)
        self._thread.join()
        if self.failure is None:
            self._write(self.recorder.close)
        if self.failure is not None:
            raise RecordingError(f"{self.path}: {self.failure}") from self.failure


# ---------------------------------------------------------------------- reading


class RecordedMessage(NamedTuple):
    """One message of a recording."""

    topic: str
    schema: str  # the schema's name ("" for a schema-less channel)
    schema_encoding: str
    message_encoding: str
    log_time_ns: int
    publish_time_ns: int
    data: bytes

    def json(self) -> Any:
        return json.loads(self.data)


class Recovered(NamedTuple):
    """What :func:`recover_messages` read: the schemas and channels, the messages, and
    whether the file ended cleanly (footer and closing magic)."""

    schemas: dict[int, Schema]
    channels: dict[int, Channel]
    messages: list[RecordedMessage]
    complete: bool


def read_messages(path: Path) -> list[RecordedMessage]:
    """Every message of a complete, indexed file, in log-time order (raises McapError on a
    file without summary: use :func:`recover_messages` for those)."""
    with Path(path).open("rb") as stream:
        reader = make_reader(stream, validate_crcs=True)
        if reader.get_summary() is None:
            raise McapError(f"{path}: no summary (an unfinished file: recover_messages reads it)")
        return [
            RecordedMessage(
                channel.topic,
                schema.name if schema is not None else "",
                schema.encoding if schema is not None else "",
                channel.message_encoding,
                message.log_time,
                message.publish_time,
                message.data,
            )
            for schema, channel, message in reader.iter_messages(log_time_order=True)
        ]


def _records(stream: IO[bytes]) -> Iterator[Any]:
    """The file's records in order, chunks opened; stops at a truncated or corrupt tail."""
    reader = StreamReader(stream, emit_chunks=True, record_size_limit=1 << 30)
    records = reader.records
    while True:
        try:
            record = next(records)
        except StopIteration:
            return
        except (McapError, struct.error, ValueError, EOFError):
            return  # the write in progress when the writer died
        if isinstance(record, Chunk):
            try:
                inner = breakup_chunk(record, validate_crc=True)
            except (McapError, struct.error, ValueError, zstandard.ZstdError):
                return  # a cut chunk fails in zstd, in its records or at its CRC
            yield from inner
        else:
            yield record


def recover_messages(path: Path) -> Recovered:
    """Read a file record by record, as far as it is intact: a finished file whole, a file
    whose writer was killed up to its last complete chunk."""
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    messages: list[RecordedMessage] = []
    complete = False
    with Path(path).open("rb") as stream:
        for record in _records(stream):
            if isinstance(record, Schema):
                schemas[record.id] = record
            elif isinstance(record, Channel):
                channels[record.id] = record
            elif isinstance(record, Message):
                channel = channels[record.channel_id]
                schema = schemas.get(channel.schema_id)
                messages.append(
                    RecordedMessage(
                        channel.topic,
                        schema.name if schema is not None else "",
                        schema.encoding if schema is not None else "",
                        channel.message_encoding,
                        record.log_time,
                        record.publish_time,
                        record.data,
                    )
                )
            elif isinstance(record, Footer):
                complete = True
    return Recovered(schemas, channels, messages, complete)


def repair(source: Path, target: Path) -> int:
    """Write what :func:`recover_messages` reads of ``source`` as a complete file ``target``;
    returns the number of messages."""
    recovered = recover_messages(source)
    with Path(target).open("wb") as stream:
        writer = Writer(stream, chunk_size=DEFAULT_CHUNK_BYTES, compression=CompressionType.ZSTD)
        writer.start(profile="", library="cotransport")
        schema_ids = {
            old: writer.register_schema(s.name, s.encoding, s.data)
            for old, s in sorted(recovered.schemas.items())
        }
        channel_ids: dict[str, int] = {}
        for channel in sorted(recovered.channels.values(), key=lambda c: c.id):
            channel_ids[channel.topic] = writer.register_channel(
                channel.topic, channel.message_encoding, schema_ids.get(channel.schema_id, 0)
            )
        sequence: Counter[str] = Counter()
        for message in recovered.messages:
            sequence[message.topic] += 1
            writer.add_message(
                channel_ids[message.topic],
                log_time=message.log_time_ns,
                data=message.data,
                publish_time=message.publish_time_ns,
                sequence=sequence[message.topic],
            )
        writer.finish()
    return len(recovered.messages)


def topic_counts(messages: Sequence[RecordedMessage]) -> Counter[str]:
    return Counter(m.topic for m in messages)


def recorded_human(path: Path) -> list[list[float]]:
    """The human's handle in a recording, one pose a step (lane 0) from its first run's
    ``cotransport/<robot>/human`` channel: what ``--human FILE.mcap`` replays.

    Raises:
        ParameterError: unreadable, no human channel, or steps missing.
    """
    try:
        messages = read_messages(path)
    except (OSError, McapError) as exc:
        raise ParameterError("human", "a readable MCAP recording", f"{path}: {exc}") from None
    poses: dict[int, list[float]] = {}
    run_id = None
    for message in messages:
        if kind_of_key(message.topic) != "human_observation" or message.message_encoding != "json":
            continue
        try:
            observed = message.json()
            step, pose = observed["step"], [float(v) for v in observed["pose"][0]]
            if not (isinstance(step, int) and 0 <= step < MAX_PATH_POINTS and len(pose) == 6):
                raise ValueError(f"step {step!r}, pose of {len(pose)}")
            run_id = run_id or observed["run_id"]
        except (ValueError, TypeError, KeyError, IndexError, RecursionError) as exc:
            raise ParameterError(
                "human", "human observations as the recorder writes them", f"{path}: {exc!r}"
            ) from None
        if observed["run_id"] == run_id:
            poses.setdefault(step, pose)  # a repeat is the same
    if not poses:
        raise ParameterError("human", "a recording with a cotransport/<robot>/human channel", path)
    missing = sorted(set(range(max(poses) + 1)) - set(poses))
    if missing:
        raise ParameterError("human", "every step's observation", f"{path}: steps {missing[:5]}")
    return [poses[step] for step in range(len(poses))]
