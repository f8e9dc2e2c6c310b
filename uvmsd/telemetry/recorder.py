"""The MCAP recorder (JSON-schema channels that Foxglove opens) and a reader that survives crashes.

Files are ``<dir>/<name>-<YYYYmmdd-HHMMSS>-<NNN>.mcap``, one run numbered from 000, rotated when
one passes ``rotate_mb`` or ``rotate_s``; every file carries all schemas and channels. The writer
closes its chunk when it passes ``chunk_kb`` and at least every ``flush_s``, and the file is
unbuffered, so a process killed without warning (SIGKILL, power loss before the page cache is
written aside) loses at most its open chunk: the last ``flush_s`` seconds. Such a file has no
summary or footer; :func:`read_messages` reads it front to back (mcap's non-seeking reader) and
stops at the torn record, which is what ``mcap recover`` would keep.
"""

from __future__ import annotations

import os
import struct
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO

from mcap.exceptions import McapError
from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from ..config.telemetry import McapConfig
from .encode import dumps
from .schemas import schema_text

# MCAP topic -> schema file in uvmsd/schemas (the schema's name is its "title")
CHANNELS = {
    "/state": "state",
    "/timing": "timing",
    "/status": "status",
    "/events": "event",
    "/commands": "command",
    "/tf": "foxglove.FrameTransforms",
    "/scene": "foxglove.SceneUpdate",
}


def schema_name(schema: str) -> str:
    """The schema's name on a channel (MCAP and live): ``foxglove.*`` as is, else ``uvms.*``."""
    return (
        schema
        if schema.startswith("foxglove.")
        else "uvms."
        + {
            "state": "State",
            "timing": "Timing",
            "status": "Status",
            "event": "Event",
            "command": "CommandRecord",
        }[schema]
    )


class Recorder:
    """Writes MCAP files under ``directory`` with the channels of :data:`CHANNELS`.

    ``write(topic, log_ns, obj)`` encodes ``obj`` as JSON; ``on_open(path)`` is called with each
    new file (e.g. to write the scene into it). Not thread-safe: one thread writes.
    """

    def __init__(self, cfg: McapConfig, directory: str | os.PathLike[str], stem: str):
        self.cfg = cfg
        self.directory = Path(directory)
        self.stem = stem
        self.path: Path | None = None
        self.paths: list[Path] = []
        self.messages = 0
        self._file: BinaryIO | None = None
        self._writer: Writer | None = None
        self._channels: dict[str, int] = {}
        self._opened = 0.0
        self._flushed = 0.0
        self._run = time.strftime("%Y%m%d-%H%M%S")
        self._seq: dict[str, int] = {}

    def open(self) -> Path:
        """Start the next file; returns its path."""
        self.close()
        self.directory.mkdir(parents=True, exist_ok=True)
        path = self.directory / f"{self.stem}-{self._run}-{len(self.paths):03d}.mcap"
        self._file = open(path, "wb", buffering=0)  # noqa: SIM115 (closed by close())
        writer = Writer(
            self._file,
            chunk_size=int(self.cfg.chunk_kb * 1024),
            compression=CompressionType.ZSTD,
        )
        writer.start(profile="", library="uvmsd")
        self._channels = {}
        for topic, schema in CHANNELS.items():
            sid = writer.register_schema(
                name=schema_name(schema), encoding="jsonschema", data=schema_text(schema).encode()
            )
            self._channels[topic] = writer.register_channel(
                topic=topic, message_encoding="json", schema_id=sid
            )
        self._writer = writer
        self.path = path
        self.paths.append(path)
        self._opened = self._flushed = time.monotonic()
        writer.flush()  # header, schemas and channels reach the disk at once
        return path

    def write(self, topic: str, log_ns: int, obj: Any, publish_ns: int | None = None) -> None:
        """Append one message on ``topic`` at log time ``log_ns`` (ns since the Unix epoch)."""
        self.write_raw(topic, log_ns, dumps(obj), publish_ns)

    def write_raw(
        self, topic: str, log_ns: int, data: bytes, publish_ns: int | None = None
    ) -> None:
        """Append an already encoded JSON message."""
        if self._writer is None:
            self.open()
        assert self._writer is not None
        seq = self._seq.get(topic, 0)
        self._seq[topic] = seq + 1
        self._writer.add_message(
            channel_id=self._channels[topic],
            log_time=int(log_ns),
            data=data,
            publish_time=int(log_ns if publish_ns is None else publish_ns),
            sequence=seq & 0xFFFFFFFF,
        )
        self.messages += 1

    def due(self) -> bool:
        """Whether the current file should be rotated now (size or age)."""
        if self._file is None:
            return False
        age = time.monotonic() - self._opened
        return self._file.tell() >= self.cfg.rotate_mb * 2**20 or age >= self.cfg.rotate_s

    def tick(self) -> None:
        """Close the open chunk when ``flush_s`` has passed (call often)."""
        now = time.monotonic()
        if self._writer is not None and now - self._flushed >= self.cfg.flush_s:
            self._writer.flush()
            self._flushed = now

    def close(self) -> None:
        """Finish the current file (summary and footer); safe twice."""
        if self._writer is not None:
            self._writer.finish()
            self._writer = None
        if self._file is not None:
            self._file.close()
            self._file = None


@dataclass
class LogMessage:
    """One message read back: topic, schema name, log time (ns) and the raw JSON payload."""

    topic: str
    schema: str
    log_time: int
    data: bytes


def read_messages(path: str | os.PathLike[str]) -> Iterator[LogMessage]:
    """Every readable message of one MCAP file, in file order, complete or truncated.

    A crashed writer leaves a torn last record and no summary: reading stops there (what
    ``mcap recover`` keeps) instead of raising.
    """
    with open(path, "rb") as f:
        yield from _iter_stream(f)


def _iter_stream(f: BinaryIO) -> Iterator[LogMessage]:
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    records = StreamReader(f, skip_magic=False).records
    while True:
        try:
            record = next(records)
        except StopIteration:
            return
        except (McapError, struct.error, EOFError):
            return  # a torn record at the end of a crashed file
        if isinstance(record, Schema):
            schemas[record.id] = record
        elif isinstance(record, Channel):
            channels[record.id] = record
        elif isinstance(record, Message) and record.channel_id in channels:
            channel = channels[record.channel_id]
            schema = schemas.get(channel.schema_id)
            yield LogMessage(
                channel.topic, schema.name if schema else "", record.log_time, record.data
            )
