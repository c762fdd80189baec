"""`read_run_log`: every message of a run log, salvaging truncated and damaged files.

The `mcap` library's readers either trust the summary (SeekingReader) or stop with an exception
and no messages (NonSeekingReader on a truncated file). A run that was killed has no summary, and
the report must still use it, so this module walks the records itself, from the start, checking
each one, and stops at the first thing that does not add up. What it returns is therefore always a
*prefix* of what was written, never a message with a hole before it, so a damaged file cannot
silently lose a point in the middle of a learning curve. It holds every message before the damage,
and none from the damaged chunk on. The one exception is damage to bytes that hold no message
content (the header's library string, the time fields of a message index): the checks cannot see
it where it is, so the intact messages after it are returned, and the data-section CRC at DataEnd
reports the damage in `error`.

Checks, cheapest first: every record must fit in the file and parse to exactly its length; only
record kinds an iamx log contains may appear where they appear; each chunk's CRC (the writer puts
every message in its own CRC'd chunk) and its time range and message index must match its
messages; the data-section CRC at DataEnd and the summary CRC at the footer must match.

The file is read into memory whole: a run log is about 300 bytes a message (~3 MB for 1M steps).
"""

from __future__ import annotations

import json
import os
import struct
import zlib
from dataclasses import dataclass
from io import BytesIO
from pathlib import Path
from typing import Any

from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.records import Channel as McapChannel
from mcap.records import (
    Chunk,
    DataEnd,
    Footer,
    Header,
    Message,
    Schema,
)
from mcap.stream_reader import get_chunk_data_stream

from iamx.runlog.errors import RunLogFileError
from iamx.runlog.schemas import MESSAGE_ENCODING, Channel

MAGIC = b"\x89MCAP0\r\n"
_RECORD_HEADER = struct.Struct("<BQ")  # opcode, body length in bytes
_FOOTER_PREFIX = 1 + 8 + 8 + 8  # opcode, length, summary_start, summary_offset_start: CRC'd

# Record kinds after DataEnd. The summary is covered by the footer's CRC, so its bodies need not
# be parsed. Before DataEnd only Header, Schema, Channel, Message, Chunk and MessageIndex are
# accepted: an iamx log has no attachments or metadata, so such an opcode there can only be a
# damaged byte, and skipping it unverified could splice garbage into the middle of the log.
_SUMMARY_OPCODES = frozenset(
    {
        Opcode.SCHEMA,
        Opcode.CHANNEL,
        Opcode.STATISTICS,
        Opcode.CHUNK_INDEX,
        Opcode.ATTACHMENT_INDEX,
        Opcode.METADATA_INDEX,
        Opcode.SUMMARY_OFFSET,
    }
)
_DEFINITIONS = {Opcode.SCHEMA: Schema.read, Opcode.CHANNEL: McapChannel.read}
# The records a report reads by the hundred thousand, unpacked by struct rather than field by
# field through mcap's stream (the same fields, 3-4x faster; mcap's reader stays the reference
# for the rest): a Chunk's fixed fields up to its compression name's length, a Message's header
# (channel id, sequence, log time, publish time) and a MessageIndex's (channel id, byte length)
# and its (log time, offset) pairs.
_CHUNK_HEAD = struct.Struct("<QQQII")
_MESSAGE_HEAD = struct.Struct("<HIQQ")
_INDEX_HEAD = struct.Struct("<HI")
_INDEX_ENTRY = struct.Struct("<QQ")
_U64 = struct.Struct("<Q")


@dataclass(frozen=True)
class LogMessage:
    """One message of a run log.

    Attributes:
        topic: MCAP topic, e.g. "/episode/train" (see `Channel`).
        log_time: nanoseconds since the Unix epoch when it was written; strictly increasing in
            files written by `RunLogWriter`, also across resumes.
        data: the decoded JSON object.
    """

    topic: str
    log_time: int
    data: dict[str, Any]


@dataclass
class RunLog:
    """The readable content of a run log.

    Attributes:
        path: the file read.
        messages: all messages before the end or the first damage, in file order.
        complete: True if the file ended with a valid summary, footer and closing magic, i.e. the
            writer finished and nothing is damaged.
        error: None for a complete file; otherwise what went wrong and at which byte offset (for
            a killed run: where the file ends). `messages` are still valid then.
        compressed: True if a chunk of it is compressed (a compacted log, `compact_run_log`).
    """

    path: Path
    messages: list[LogMessage]
    complete: bool
    error: str | None = None
    compressed: bool = False

    def topic(self, name: str | Channel) -> list[dict[str, Any]]:
        """The data of every message on `name`, in file order.

        Raises ValueError (listing the valid topics) for a name that is neither an iamx topic
        nor present in this file, which is almost always a typo.
        """
        topic = name.topic if isinstance(name, Channel) else name
        found = [m.data for m in self.messages if m.topic == topic]
        if not found and not isinstance(name, Channel):
            Channel.from_topic(topic)
        return found

    @property
    def train_episodes(self) -> list[dict[str, Any]]:
        """`/episode/train` messages: {step, update, r_episode, length, a_null, a_busy, a_owner}."""
        return self.topic(Channel.TRAIN_EPISODE)

    @property
    def mr_episodes(self) -> list[dict[str, Any]]:
        """`/episode/mr` messages (masking-removed evaluation), same fields as training ones."""
        return self.topic(Channel.MR_EPISODE)

    @property
    def updates(self) -> list[dict[str, Any]]:
        """`/update` messages: {step, update, policy_loss, ..., sps, extras}."""
        return self.topic(Channel.UPDATE)

    @property
    def missing_updates(self) -> list[tuple[int, int]]:
        """Ranges (first, last) of update numbers absent from `/update` before its last one.

        Empty for a log written in one go or resumed with its log intact. A run resumed from
        its checkpoint without its log (deleted, or salvaged short of the checkpoint) goes on
        writing from the checkpoint, so the updates before it, and their episodes, are gone:
        t_first and t_solve read from such a log can only be late.
        """
        seen = sorted({int(u["update"]) for u in self.updates})
        gaps = []
        expected = 1
        for number in seen:
            if number > expected:
                gaps.append((expected, number - 1))
            expected = number + 1
        return gaps

    @property
    def evals(self) -> list[dict[str, Any]]:
        """`/eval` messages."""
        return self.topic(Channel.EVAL)

    @property
    def resumes(self) -> list[dict[str, Any]]:
        """`/run/resume` markers: {step, update, segment}, one per resume."""
        return self.topic(Channel.RESUME)

    @property
    def configs(self) -> list[dict[str, Any]]:
        """Every `/run/config` message: the original run's first, then any resumed segments'."""
        return self.topic(Channel.CONFIG)

    @property
    def config(self) -> dict[str, Any] | None:
        """The original run's config (the first `/run/config` message), or None if lost."""
        configs = self.configs
        return configs[0] if configs else None


def read_run_log(path: str | os.PathLike[str]) -> RunLog:
    """Read every message of the run log at `path`, salvaging a truncated or damaged file.

    Never raises for damage inside an MCAP file: a file that stops or breaks part-way returns
    the messages before that point with `complete=False` and `error` saying where (a file cut
    inside the 8-byte magic, or empty, is an MCAP file with no messages yet).
    Raises RunLogFileError for a path that is missing, unreadable or not MCAP at all.
    """
    p = Path(path)
    try:
        data = p.read_bytes()
    except FileNotFoundError:
        raise RunLogFileError(p, "does not exist") from None
    except IsADirectoryError:
        raise RunLogFileError(p, "is a directory, not a run log file") from None
    except OSError as exc:
        raise RunLogFileError(p, f"cannot be read: {exc.strerror}") from None
    if not data.startswith(MAGIC):
        if MAGIC.startswith(data):
            return RunLog(p, [], False, f"file ends at byte {len(data)}, inside the MCAP magic")
        raise RunLogFileError(
            p, f"is not an MCAP file: it starts with {data[:8]!r}, expected {MAGIC!r}"
        )
    scan = _Scan(data)
    scan.run()
    return RunLog(p, scan.messages, scan.complete, scan.error, scan.compressed)


class _Damage(Exception):
    """Raised inside `_Scan` for a record that parses but does not add up."""


def _opcode_name(opcode: int) -> str:
    try:
        return Opcode(opcode).name
    except ValueError:
        return f"unknown (opcode {opcode:#04x})"


class _ExactStream(ReadDataStream):
    """mcap's ReadDataStream, except that a short read is an error, not a shorter field.

    mcap's raises only when nothing at all is left, so a damaged string length inside a record
    would quietly swallow the rest of the record instead of being caught.
    """

    def __init__(self, body: bytes) -> None:
        super().__init__(BytesIO(body))
        self._size = len(body)

    def read(self, length: int) -> bytes:
        left = self._size - self.count
        if length > left:
            raise _Damage(f"a field needs {length} bytes, only {left} are left in the record")
        return super().read(length)


def _stream(body: bytes) -> ReadDataStream:
    return _ExactStream(body)


class _Scan:
    """One pass over an MCAP byte string; fills `messages`, `complete` and `error`."""

    def __init__(self, data: bytes) -> None:
        self.data = data
        self.messages: list[LogMessage] = []
        self.complete = False
        self.error: str | None = None
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, McapChannel] = {}
        self.summary_begin: int | None = None  # offset just after DataEnd
        self.all_crc_checked = True  # every message so far was inside a CRC-checked chunk
        self.compressed = False  # a chunk so far was compressed
        # log_times per channel of the chunk just read, to check the message indexes after it.
        self.last_chunk: dict[int, list[int]] | None = None

    def run(self) -> None:
        data, n, pos = self.data, len(self.data), len(MAGIC)
        while True:
            if pos == n:
                self.error = (
                    f"file ends at byte {n} without a footer: the writer did not finish "
                    "(killed, or still running)"
                )
                return
            if n - pos < _RECORD_HEADER.size:
                self.error = f"file ends at byte {n}, inside the record header at byte {pos}"
                return
            opcode, length = _RECORD_HEADER.unpack_from(data, pos)
            end = pos + _RECORD_HEADER.size + length
            if end > n:
                self.error = (
                    f"{_opcode_name(opcode)} record at byte {pos} needs {length} bytes but the "
                    f"file ends at byte {n} (truncated, or a corrupt length)"
                )
                return
            try:
                done = self.record(opcode, pos, data[pos + _RECORD_HEADER.size : end], end)
            except _Damage as exc:
                self.error = f"damaged {_opcode_name(opcode)} record at byte {pos}: {exc}"
                return
            except (McapError, struct.error, ValueError, KeyError, OverflowError) as exc:
                # ValueError covers UnicodeDecodeError, JSONDecodeError and mcap's CRC error;
                # OverflowError a corrupt length too large to even allocate.
                self.error = (
                    f"damaged {_opcode_name(opcode)} record at byte {pos}: "
                    f"{type(exc).__name__}: {exc}"
                )
                return
            if done:
                return
            pos = end

    # -- per record ----------------------------------------------------------------------------

    def record(self, opcode: int, pos: int, body: bytes, end: int) -> bool:
        """Handle one record; True when the scan is over (footer reached)."""
        after_chunk, self.last_chunk = self.last_chunk, None
        if pos == len(MAGIC):
            if opcode != Opcode.HEADER:
                raise _Damage("an MCAP file must start with a Header record")
            _read_exactly(Header.read, body)
            return False
        if self.summary_begin is not None:
            return self.summary_record(opcode, pos, body, end)
        if opcode == Opcode.CHUNK:
            self.chunk(_chunk(body))
        elif opcode == Opcode.MESSAGE_INDEX:
            channel_id, times = _index_times(body)
            if after_chunk is None or after_chunk.get(channel_id) != times:
                raise _Damage("does not index the messages of the chunk before it")
            self.last_chunk = after_chunk  # one index per channel of that chunk may follow
        elif opcode == Opcode.MESSAGE:
            # An unchunked message (not written by iamx): only its JSON vouches for it.
            self.all_crc_checked = False
            message = Message.read(_stream(body), len(body))
            self.messages.append(self.decode(message.channel_id, message.log_time, message.data))
        elif opcode in (Opcode.SCHEMA, Opcode.CHANNEL):
            self.define(_read_exactly(_DEFINITIONS[opcode], body))
        elif opcode == Opcode.DATA_END:
            data_end = _read_exactly(DataEnd.read, body)
            self.summary_begin = end
            crc = data_end.data_section_crc
            if crc != 0 and zlib.crc32(self.data[:pos]) != crc:
                also = " (every message passed its chunk CRC)" if self.all_crc_checked else ""
                raise _Damage(f"data section CRC mismatch: bytes before it are damaged{also}")
        else:
            raise _Damage("not a record an iamx run log has before its DataEnd")
        return False

    def summary_record(self, opcode: int, pos: int, body: bytes, end: int) -> bool:
        if opcode in (Opcode.SCHEMA, Opcode.CHANNEL):
            self.define(_read_exactly(_DEFINITIONS[opcode], body))
            return False
        if opcode in _SUMMARY_OPCODES:
            return False
        if opcode != Opcode.FOOTER:
            raise _Damage("not a record of an MCAP summary section")
        footer = _read_exactly(Footer.read, body)
        if footer.summary_start not in (0, self.summary_begin):
            raise _Damage(
                f"summary_start is {footer.summary_start}, but the summary starts at byte "
                f"{self.summary_begin}"
            )
        if footer.summary_crc != 0:
            start = footer.summary_start or pos
            if zlib.crc32(self.data[start : pos + _FOOTER_PREFIX]) != footer.summary_crc:
                raise _Damage("summary CRC mismatch: the summary section is damaged")
        tail = self.data[end:]
        if tail != MAGIC:
            if MAGIC.startswith(tail):
                problem = f"is cut short: the file ends at byte {len(self.data)}"
            elif tail.startswith(MAGIC):
                problem = f"is followed by {len(tail) - len(MAGIC)} unexpected bytes"
            else:
                problem = "is damaged"
            raise _Damage(f"the closing magic at byte {end} {problem}")
        self.complete = True
        return True

    def chunk(self, chunk: Chunk) -> None:
        if chunk.uncompressed_crc == 0:
            self.all_crc_checked = False
        self.compressed = self.compressed or chunk.compression != ""
        if chunk.compression == "" and len(chunk.data) != chunk.uncompressed_size:
            raise _Damage(f"uncompressed_size {chunk.uncompressed_size} != {len(chunk.data)}")
        decoded: list[LogMessage] = []
        times: dict[int, list[int]] = {}
        stream, size = get_chunk_data_stream(chunk, validate_crc=True)  # mcap's decompression
        data = stream.read(size)
        pos = 0
        while pos < size:
            if size - pos < _RECORD_HEADER.size:
                raise _Damage(f"its records end inside a record header at byte {pos} of {size}")
            opcode, length = _RECORD_HEADER.unpack_from(data, pos)
            start = pos + _RECORD_HEADER.size
            pos = start + length
            if pos > size:
                raise _Damage(f"a record inside it needs {length} bytes, {size - start} are left")
            if opcode == Opcode.MESSAGE:
                if length < _MESSAGE_HEAD.size:
                    raise _Damage(f"a message record of {length} bytes, short of its header")
                channel_id, _seq, log_time, _pub = _MESSAGE_HEAD.unpack_from(data, start)
                payload = data[start + _MESSAGE_HEAD.size : pos]
                decoded.append(self.decode(channel_id, log_time, payload))
                times.setdefault(channel_id, []).append(log_time)
            elif opcode in _DEFINITIONS:
                self.define(_read_exactly(_DEFINITIONS[opcode], data[start:pos]))
            # any other record inside a chunk is skipped, as mcap's reader does
        if decoded:
            all_times = [t for ts in times.values() for t in ts]
            if (chunk.message_start_time, chunk.message_end_time) != (
                min(all_times),
                max(all_times),
            ):
                raise _Damage("its time range does not match its messages")
        # Only a fully checked chunk contributes: its messages enter together or not at all.
        self.messages.extend(decoded)
        self.last_chunk = times

    def define(self, record: object) -> None:
        """Register a Schema or Channel; a redefinition must be identical (e.g. in the summary)."""
        table: dict[int, Any]
        if isinstance(record, Schema):
            table = self.schemas
        elif isinstance(record, McapChannel):
            table = self.channels
        else:
            return
        previous = table.setdefault(record.id, record)
        if previous != record:
            raise _Damage(f"redefines {type(record).__name__} id {record.id} differently")

    def decode(self, channel_id: int, log_time: int, payload: bytes) -> LogMessage:
        channel = self.channels.get(channel_id)
        if channel is None:
            raise _Damage(f"message on channel id {channel_id}, which was never defined")
        if channel.message_encoding != MESSAGE_ENCODING:
            raise _Damage(f"message encoding {channel.message_encoding!r}, expected 'json'")
        # MCAP's json encoding is UTF-8; decoding first spares json.loads its encoding sniff
        data = json.loads(payload.decode("utf-8"))
        if not isinstance(data, dict):
            raise _Damage(f"message on {channel.topic} is not a JSON object")
        return LogMessage(channel.topic, log_time, data)


def _need(body: bytes, at: int, size: int) -> None:
    """_Damage unless `body` holds `size` bytes from `at` (what _ExactStream checks)."""
    if at + size > len(body):
        left = max(0, len(body) - at)
        raise _Damage(f"a field needs {size} bytes, only {left} are left in the record")


def _chunk(body: bytes) -> Chunk:
    """A Chunk record's body, as mcap's `Chunk.read` parses it, all of it consumed."""
    _need(body, 0, _CHUNK_HEAD.size)
    start, end, size, crc, name_length = _CHUNK_HEAD.unpack_from(body)
    at = _CHUNK_HEAD.size
    _need(body, at, name_length)
    compression = str(body[at : at + name_length], "utf-8")
    at += name_length
    _need(body, at, _U64.size)
    (data_length,) = _U64.unpack_from(body, at)
    at += _U64.size
    _need(body, at, data_length)
    if at + data_length != len(body):
        raise _Damage(f"its fields take {at + data_length} of its {len(body)} bytes")
    return Chunk(
        compression=compression,
        data=body[at:],
        message_end_time=end,
        message_start_time=start,
        uncompressed_crc=crc,
        uncompressed_size=size,
    )


def _index_times(body: bytes) -> tuple[int, list[int]]:
    """A MessageIndex record's channel id and the log times of its entries, as mcap's
    `MessageIndex.read` parses it, all of it consumed."""
    _need(body, 0, _INDEX_HEAD.size)
    channel_id, length = _INDEX_HEAD.unpack_from(body)
    at = _INDEX_HEAD.size
    size = length + (-length) % _INDEX_ENTRY.size  # mcap reads whole (time, offset) pairs
    _need(body, at, size)
    if at + size != len(body):
        raise _Damage(f"its fields take {at + size} of its {len(body)} bytes")
    return channel_id, [t for t, _offset in _INDEX_ENTRY.iter_unpack(body[at : at + size])]


def _read_exactly(read: Any, body: bytes) -> Any:
    """Parse `body` with an mcap `Record.read`, which must consume all of it."""
    stream = _stream(body)
    record = read(stream)
    if stream.count != len(body):
        raise _Damage(f"its fields take {stream.count} of its {len(body)} bytes")
    return record


__all__ = ["LogMessage", "RunLog", "read_run_log"]
