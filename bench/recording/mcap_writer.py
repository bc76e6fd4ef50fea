"""A chunked MCAP writer for one recording: zstd chunks, bounded, flushed about once a second.

Why not ``mcap.writer.Writer``: its ``add_message`` costs ~3 µs (a record object, a
``BytesIO`` round trip and statistics per message), which at eight messages per control
step is a sixth of a paper-c step.  Here a message costs one ``struct.pack`` and a few
appends (~0.7 µs); every other record (header, schemas, channels, chunks, indexes,
summary, footer) is written by the ``mcap`` package's own record classes, so the file
layout is the library's.  Messages are laid out in the order they are given.

Crash behaviour, by construction:

* schemas and channels are written to the data section (outside chunks) the moment they
  are registered, so a reader of a truncated file knows every channel it meets;
* a chunk is closed and handed to the OS (one ``write`` of the chunk and its message
  indexes) when it reaches ``chunk_bytes`` or when ``flush_interval_s`` of wall time has
  passed since the last flush (checked as messages arrive and in :meth:`poll`) — a
  SIGKILL loses at most that much, and what is on disk reads with
  ``mcap.reader.NonSeekingReader``;
* :meth:`McapFileWriter.finish` writes the summary (schemas, channels, statistics, chunk,
  metadata and attachment indexes) and the footer, so finished files also read with the
  seeking reader, Foxglove and Rerun.
"""

from __future__ import annotations

import struct
import sys
import time
import zlib
from array import array
from pathlib import Path
from typing import IO

import numpy as np
import zstandard
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    AttachmentIndex,
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)
from mcap.writer import MCAP0_MAGIC

from bench import __version__
from bench.errors import BenchError, ConfigError, InputError
from bench.units import seconds_to_ns

#: opcode, record length, channel id, sequence, log time, publish time (then the data)
_MESSAGE = struct.Struct("<BQHIQQ")
_MESSAGE_FIXED = 2 + 4 + 8 + 8
_MESSAGE_INDEX_HEAD = struct.Struct("<BQHI")
_CHECK_EVERY = 64  # messages between two looks at the wall clock
_LITTLE = sys.byteorder == "little"

LIBRARY = f"drillbench/{__version__}"


def _utf8(text: str) -> str:
    """``text`` as MCAP can hold it: a lone surrogate (a file name's undecodable byte)
    becomes its backslash escape rather than an error at the end of a run."""
    return text.encode("utf-8", "backslashreplace").decode("utf-8")


class RecordingClosedError(BenchError, RuntimeError):
    """A message was written to a recording that is already finished."""


class McapFileWriter:
    """Write one MCAP file.

    Parameters
    ----------
    path : path
        Output file (created or truncated).
    chunk_bytes : int
        A chunk is closed once its uncompressed records reach about this size, bytes;
        bounds the time a chunk close takes (~2 ms per 512 KiB).
    flush_interval_s : float
        Wall time after which the open chunk is closed and written even if small, s.
    compression : {"zstd", ""}
        Chunk compression (zstd level 1: as small as level 3 on these records, faster).
    profile : str
        MCAP profile string of the header (empty: none).

    Notes
    -----
    Not thread-safe: one writer belongs to one thread (the orchestrator's recorder).
    :meth:`add` after :meth:`finish` is not checked here (the recorder checks); such
    messages are never written.
    """

    def __init__(
        self,
        path: str | Path,
        *,
        chunk_bytes: int = 512 * 1024,
        flush_interval_s: float = 1.0,
        compression: str = "zstd",
        profile: str = "",
    ) -> None:
        if chunk_bytes < 1024:
            raise ConfigError(f"MCAP chunk size must be >= 1 KiB, got {chunk_bytes}")
        if not flush_interval_s > 0:
            raise ConfigError(f"MCAP flush interval must be > 0 s, got {flush_interval_s}")
        if compression not in ("zstd", ""):
            raise ConfigError(f"MCAP compression must be 'zstd' or '', got {compression!r}")
        self.path = Path(path)
        try:
            self._file: IO[bytes] = open(self.path, "wb", buffering=0)  # noqa: SIM115
        except OSError as err:
            raise ConfigError(f"{self.path}: cannot write: {err.strerror}") from err
        self.chunk_bytes = chunk_bytes
        self.flush_interval_ns = seconds_to_ns(flush_interval_s)
        self.compression = compression
        self._zstd = zstandard.ZstdCompressor(level=1) if compression == "zstd" else None
        self._pos = 0
        self._data_crc = 0  # CRC-32 of the data section written so far
        self._finishing = False
        self._buf = bytearray()
        # per channel id (0 unused): log time, offset, log time, offset … in the open
        # chunk, which is the payload of its MessageIndex record as it stands
        self._index: list[array] = [array("Q")]
        self._schemas: list[Schema] = []
        self._channels: list[Channel] = []
        self._message_counts: list[int] = [0]
        self._chunk_indexes: list[ChunkIndex] = []
        self._metadata_indexes: list[MetadataIndex] = []
        self._attachment_indexes: list[AttachmentIndex] = []
        self._start_time: int | None = None
        self._end_time = 0
        self._countdown = _CHECK_EVERY
        self._next_flush_ns = time.monotonic_ns() + self.flush_interval_ns
        self._finished = False
        #: Longest chunk close so far, s (the stall a caller sees).
        self.max_flush_s = 0.0
        #: Chunks written so far.
        self.chunk_count = 0
        self._write(MCAP0_MAGIC)
        rb = RecordBuilder()
        Header(profile=profile, library=LIBRARY).write(rb)
        self._write(rb.end())

    # ------------------------------------------------------------------ registration
    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        """Add a schema record now; returns its id (1, 2, …)."""
        self._check_open()
        schema = Schema(id=len(self._schemas) + 1, data=data, encoding=encoding, name=name)
        self._schemas.append(schema)
        self._write_record(schema)
        return schema.id

    def register_channel(
        self,
        topic: str,
        message_encoding: str,
        schema_id: int,
        metadata: dict[str, str] | None = None,
    ) -> int:
        """Add a channel record now; returns its id (1, 2, …)."""
        self._check_open()
        if not 0 <= schema_id <= len(self._schemas):
            raise ConfigError(f"MCAP channel {topic}: unknown schema id {schema_id}")
        if len(self._channels) >= 0xFFFE:
            raise ConfigError("MCAP: too many channels")
        channel = Channel(
            id=len(self._channels) + 1,
            topic=topic,
            message_encoding=message_encoding,
            schema_id=schema_id,
            metadata=dict(metadata or {}),
        )
        self._channels.append(channel)
        self._index.append(array("Q"))
        self._message_counts.append(0)
        self._write_record(channel)
        return channel.id

    # ------------------------------------------------------------------ messages
    def add(self, channel_id: int, log_time: int, publish_time: int, data: bytes) -> None:
        """Append one encoded message to the open chunk.

        Parameters
        ----------
        channel_id : int
            From :meth:`register_channel`.
        log_time, publish_time : int
            Nanoseconds (non-negative) on the recording's clock.
        data : bytes
            The encoded message.
        """
        try:
            head = _MESSAGE.pack(
                Opcode.MESSAGE, _MESSAGE_FIXED + len(data), channel_id, 0, log_time, publish_time
            )
        except struct.error as err:
            raise InputError(
                f"MCAP message on channel {channel_id}: times must be integer ns in "
                f"[0, 2**64), got log {log_time!r}, publish {publish_time!r}"
            ) from err
        buf = self._buf
        offset = len(buf)
        # one step each: a signal handler that raises (Ctrl-C, SIGTERM) between two appends
        # would leave half a record that misaligns every record after it in the chunk
        buf += head + data
        self._index[channel_id].extend((log_time, offset))
        if len(buf) >= self.chunk_bytes:
            self.flush()
            return
        self._countdown -= 1
        if self._countdown <= 0:
            self._countdown = _CHECK_EVERY
            if time.monotonic_ns() >= self._next_flush_ns:
                self.flush()

    def poll(self) -> None:
        """Flush if the flush interval has passed (call it when the caller is idle)."""
        if self._buf and time.monotonic_ns() >= self._next_flush_ns:
            self.flush()

    def flush(self) -> None:
        """Close the open chunk (if it holds messages) and hand it to the OS."""
        self._next_flush_ns = time.monotonic_ns() + self.flush_interval_ns
        if self._finished:
            return
        if not self._buf:
            return
        t0 = time.perf_counter()
        records = bytes(self._buf)
        self._buf = bytearray()
        used = [(cid, idx) for cid, idx in enumerate(self._index) if idx]
        times = []
        for cid, idx in used:
            self._index[cid] = array("Q")
            times.append(np.frombuffer(idx, dtype=np.uint64)[0::2])
        all_times = np.concatenate(times)
        start, end = int(all_times.min()), int(all_times.max())
        data = self._zstd.compress(records) if self._zstd is not None else records
        rb = RecordBuilder()
        Chunk(
            compression=self.compression,
            data=data,
            message_start_time=start,
            message_end_time=end,
            uncompressed_crc=zlib.crc32(records),
            uncompressed_size=len(records),
        ).write(rb)
        chunk_start = self._pos
        chunk_length = rb.count
        offsets = {}
        for cid, idx in used:
            offsets[cid] = chunk_start + rb.count
            if not _LITTLE:
                idx.byteswap()
            payload = idx.tobytes()
            # a MessageIndex record, written directly: its entries are the array's bytes
            rb.write(
                _MESSAGE_INDEX_HEAD.pack(
                    Opcode.MESSAGE_INDEX, 2 + 4 + len(payload), cid, len(payload)
                )
            )
            rb.write(payload)
            self._message_counts[cid] += len(idx) // 2
        self._chunk_indexes.append(
            ChunkIndex(
                message_start_time=start,
                message_end_time=end,
                chunk_start_offset=chunk_start,
                chunk_length=chunk_length,
                message_index_offsets=offsets,
                message_index_length=rb.count - chunk_length,
                compression=self.compression,
                compressed_size=len(data),
                uncompressed_size=len(records),
            )
        )
        self._write(rb.end())  # one write: the chunk and its indexes land together
        self._start_time = start if self._start_time is None else min(self._start_time, start)
        self._end_time = max(self._end_time, end)
        self.chunk_count += 1
        self.max_flush_s = max(self.max_flush_s, time.perf_counter() - t0)

    # ------------------------------------------------------------------ metadata
    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        """A metadata record (string to string map), written now, after the open chunk."""
        self._check_open()
        self.flush()
        offset = self._pos
        name = _utf8(name)
        fields = {_utf8(k): _utf8(v) for k, v in data.items()}
        length = self._write_record(Metadata(name=name, metadata=fields))
        self._metadata_indexes.append(MetadataIndex(offset=offset, length=length, name=name))

    def add_attachment(
        self, name: str, media_type: str, data: bytes, log_time: int = 0, create_time: int = 0
    ) -> None:
        """An attachment record (a file kept in the log), written now."""
        self._check_open()
        self.flush()
        offset = self._pos
        name, media_type = _utf8(name), _utf8(media_type)
        length = self._write_record(
            Attachment(
                create_time=create_time,
                log_time=log_time,
                name=name,
                media_type=media_type,
                data=data,
            )
        )
        self._attachment_indexes.append(
            AttachmentIndex(
                offset=offset,
                length=length,
                log_time=log_time,
                create_time=create_time,
                data_size=len(data),
                name=name,
                media_type=media_type,
            )
        )

    # ------------------------------------------------------------------ end
    @property
    def finished(self) -> bool:
        """Whether :meth:`finish` has run."""
        return self._finished

    @property
    def message_count(self) -> int:
        """Messages written so far (flushed or not)."""
        return sum(self._message_counts) + sum(len(idx) // 2 for idx in self._index)

    def finish(self) -> None:
        """Close the last chunk, write the summary and the footer, close the file (idempotent)."""
        if self._finished:
            return
        try:
            self.flush()
            self._finishing = True
            rb = RecordBuilder()
            # a reader checks the records outside chunks (metadata has no CRC of its own)
            DataEnd(data_section_crc=self._data_crc).write(rb)
            self._write(rb.end())
            summary_start = self._pos
            groups: list[tuple[Opcode, list]] = [
                (Opcode.SCHEMA, self._schemas),
                (Opcode.CHANNEL, self._channels),
                (
                    Opcode.STATISTICS,
                    [
                        Statistics(
                            message_count=sum(self._message_counts),
                            schema_count=len(self._schemas),
                            channel_count=len(self._channels),
                            attachment_count=len(self._attachment_indexes),
                            metadata_count=len(self._metadata_indexes),
                            chunk_count=len(self._chunk_indexes),
                            message_start_time=self._start_time or 0,
                            message_end_time=self._end_time,
                            channel_message_counts={
                                cid: n for cid, n in enumerate(self._message_counts) if n
                            },
                        )
                    ],
                ),
                (Opcode.CHUNK_INDEX, self._chunk_indexes),
                (Opcode.ATTACHMENT_INDEX, self._attachment_indexes),
                (Opcode.METADATA_INDEX, self._metadata_indexes),
            ]
            summary = RecordBuilder()
            offsets = []
            for opcode, records in groups:
                if not records:
                    continue
                begin = summary.count
                for record in records:
                    record.write(summary)
                offsets.append(
                    SummaryOffset(
                        group_opcode=opcode,
                        group_start=summary_start + begin,
                        group_length=summary.count - begin,
                    )
                )
            summary_offset_start = summary_start + summary.count
            for offset in offsets:
                offset.write(summary)
            body = summary.end()
            # the footer's CRC covers the summary and the footer's own fields before the CRC
            crc = zlib.crc32(body)
            crc = zlib.crc32(
                struct.pack("<BQQQ", Opcode.FOOTER, 8 + 8 + 4, summary_start, summary_offset_start),
                crc,
            )
            rb = RecordBuilder()
            Footer(
                summary_start=summary_start,
                summary_offset_start=summary_offset_start,
                summary_crc=crc,
            ).write(rb)
            self._write(body + rb.end() + MCAP0_MAGIC)
        finally:
            self._finished = True
            self._file.close()

    # ------------------------------------------------------------------ internals
    def _check_open(self) -> None:
        if self._finished:
            raise RecordingClosedError(f"{self.path}: the recording is finished")

    def _write_record(self, record) -> int:
        rb = RecordBuilder()
        record.write(rb)
        data = rb.end()
        self._write(data)
        return len(data)

    def _write(self, data: bytes) -> None:
        view = memoryview(data)
        if not self._finishing:
            self._data_crc = zlib.crc32(view, self._data_crc)
        while view:
            n = self._file.write(view)
            view = view[n:]
        self._pos += len(data)
