"""`RunLogWriter`: append validated metric messages to a run's single MCAP file.

Durability, the choice and why. A training process can be SIGKILLed at any moment (OOM killer,
cluster preemption, `kill -9`). SIGKILL loses what sits in the *process* (Python's file buffer,
an open MCAP chunk), not what was handed to the OS: the page cache still reaches the disk. So
nothing is held back: the mcap Writer gets `chunk_size=0`, which closes each chunk as soon as it
holds a message, and every `write` then flushes the file object to the OS. Every message whose
`write` returned survives SIGKILL. (mcap 1.6 also has `Writer.flush()`, doing both, but not every
upstream mcap source has it, while `chunk_size` is in all of them.) A time-based flush ("every
second") would need a background thread to keep that promise, because training writes in bursts
(episodes during a rollout, then seconds of silent PPO epochs) and a buffered message could wait
out the whole update. `os.fsync`, which also survives a power loss but costs milliseconds on
network filesystems, runs on every `/update` message (once per rollout) and on `finish`.

So each message is its own chunk: uncompressed, with a CRC over its content, followed by its
message index. Unchunked records would be SIGKILL-safe in the same way and about half the size;
per-message chunks were chosen for what they buy at ~280 bytes and ~30 µs a message (measured,
validation included; a few MB for a 1M-step run): the salvaging reader detects a damaged message
by its CRC instead of guessing, and a finished file is fully indexed (chunk and message indexes
in the summary), which Foxglove and `mcap`'s SeekingReader use. The data-section CRC is on too.

A finished run's log no longer needs that: nothing will be salvaged from it, and a run of short
episodes (a card game: a message every two steps) writes ~11 MB in 60k steps at ~260 bytes a
message. `compact_run_log` rewrites such a file, once its run is done, with zstd-compressed
chunks of about 1 MiB (9x smaller on Leduc hold'em's log; Foxglove and the `mcap` library read
zstd chunks), every message and its log_time kept, atomically: the new file is finished and
synced before it replaces the old. The train command compacts at the end of a run, `iamx eval
--record` after adding to a finished run's log.

log_time is wall-clock nanoseconds since the Unix epoch, forced strictly increasing (+1 ns when
the clock stalls or steps back), so log_time order, which readers use by default, is file order.
"""

from __future__ import annotations

import json
import logging
import os
import time
from collections import defaultdict
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import IO, Any

from mcap.writer import LIBRARY_IDENTIFIER, CompressionType, IndexType, Writer

import iamx
from iamx.runlog.errors import RunLogError, RunLogFileError
from iamx.runlog.reader import LogMessage, RunLog, read_run_log
from iamx.runlog.schemas import MESSAGE_ENCODING, SCHEMA_ENCODING, Channel, encode

logger = logging.getLogger(__name__)

LIBRARY = f"iamx/{iamx.__version__}; {LIBRARY_IDENTIFIER}"

COMPACT_CHUNK_BYTES = 1 << 20
"""Chunk size of a compacted log: large enough for zstd to find the messages' repetition."""


@dataclass(frozen=True)
class ResumeInfo:
    """What `RunLogWriter.resume` did to the existing log.

    Attributes:
        step: global step of the checkpoint resumed from.
        segment: index of the new segment (the original run is 0, the first resume 1).
        kept: messages salvaged and kept (config messages and those with step <= step).
        dropped: salvaged messages dropped because their step is > step (the resumed run
            regenerates them).
        salvage_error: the reader's note on where the old file ended or broke (None if it was
            finished cleanly); a killed run always has one.
        warning: set when something was lost beyond the expected tail, e.g. the log was missing
            and a fresh one was started; also logged at WARNING level.
    """

    step: int
    segment: int
    kept: int
    dropped: int
    salvage_error: str | None
    warning: str | None


class RunLogWriter:
    """Writes one run's metrics to `<run_dir>/run.mcap`; a context manager.

    ```
    with RunLogWriter(run_dir / "run.mcap", config=run_config) as log:
        log.write(Channel.TRAIN_EPISODE, {"step": 2048, "update": 0, "r_episode": 1.0, ...})
    ```

    Leaving the `with` block (normally or by an exception) writes the summary and footer.
    Create a fresh log with the constructor, continue a checkpointed run with `resume`, add
    evaluation results to an existing log with `append`. Not thread-safe: one writer per process.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        config: Mapping[str, Any],
        overwrite: bool = False,
    ) -> None:
        """Create a new log at `path` and write `config` as its first `/run/config` message.

        Raises RunLogFileError if `path` exists and `overwrite` is False (a run that restarts
        from a checkpoint should call `resume`), RunLogValidationError if `config` is not JSON.
        """
        target = Path(path)
        payload = encode(Channel.CONFIG, config)  # before the file is touched
        if target.exists() and not overwrite:
            raise RunLogFileError(
                target, "already exists; pass overwrite=True, or RunLogWriter.resume to continue it"
            )
        self._open(target)
        self.resume_info: ResumeInfo | None = None
        self._emit(Channel.CONFIG.topic, payload)

    # -- alternative constructors --------------------------------------------------------------

    @classmethod
    def resume(
        cls,
        path: str | os.PathLike[str],
        *,
        step: int,
        update: int,
        config: Mapping[str, Any] | None = None,
    ) -> RunLogWriter:
        """Continue the log of a run resumed from its checkpoint at global step `step`.

        Salvages every readable message of the (possibly truncated) log, keeps the config
        messages and every message with step <= `step`, rewrites them with their original
        log_times into a temp file beside the log, atomically renames it over the log, appends
        a `/run/resume` marker {step, update, segment} and, if given, `config` on `/run/config`.

        Contract with the caller: the checkpoint at `step` was saved after every message with
        step <= `step` had been written (for a masked variant: after that update's MR
        evaluation), and the resumed run writes only messages with step > `step`. Then the
        resumed log has neither gaps nor duplicates.

        A missing log starts a fresh one (the messages up to `step` are lost); that is reported
        in `resume_info.warning` and logged, not raised. Raises RunLogFileError if `path` is not
        an MCAP file (it is left untouched).
        """
        # Validate the arguments before touching anything.
        marker = {"step": step, "update": update, "segment": 1}
        encode(Channel.RESUME, marker)
        config_payload = None if config is None else encode(Channel.CONFIG, config)
        target = Path(path)
        if not target.exists():
            warning = (
                f"no run log at {os.fspath(target)!r} to resume; started a fresh one, so messages "
                f"up to step {step} are missing from it"
            )
            logger.warning(warning)
            self = cls.__new__(cls)
            self._open(target)
            self.resume_info = ResumeInfo(
                step=step, segment=1, kept=0, dropped=0, salvage_error=None, warning=warning
            )
        else:
            log = read_run_log(target)
            kept = [m for m in log.messages if _at_or_before(m, step)]
            marker["segment"] = 1 + sum(m.topic == Channel.RESUME.topic for m in kept)
            steps = [m.data["step"] for m in kept if m.topic != Channel.CONFIG.topic]
            warning = None
            if max(steps, default=-1) < step:
                # The checkpoint's own /update message (step == `step`) should be in the log;
                # if the salvage stops earlier, messages up to the checkpoint are lost for good.
                warning = (
                    f"the salvaged log of {os.fspath(target)!r} ends at step "
                    f"{max(steps, default=None)}, before the checkpoint's step {step}, so the "
                    f"messages in between are lost; {log.error or 'it was finished there'}"
                )
                logger.warning(warning)
            self = cls._rewrite(target, kept)
            self.resume_info = ResumeInfo(
                step=step,
                segment=marker["segment"],
                kept=len(kept),
                dropped=len(log.messages) - len(kept),
                salvage_error=log.error,
                warning=warning,
            )
        self.write(Channel.RESUME, marker)
        if config_payload is not None:
            self._emit(Channel.CONFIG.topic, config_payload)
        return self

    @classmethod
    def append(cls, path: str | os.PathLike[str]) -> RunLogWriter:
        """Reopen a finished log to add messages (e.g. `iamx eval` results).

        Every message is kept, with its log_time; the file is rewritten atomically as in
        `resume`, but no marker is added. Raises RunLogFileError if `path` is missing, not MCAP
        or not finished (`check_appendable`).
        """
        target = Path(path)
        log = check_appendable(target)
        self = cls._rewrite(target, log.messages)
        self.resume_info = None
        return self

    @classmethod
    def _rewrite(
        cls, target: Path, messages: list[LogMessage], *, compact: bool = False
    ) -> RunLogWriter:
        """A writer on a temp copy of `messages` that has been renamed over `target`; with
        `compact`, a finished one (its chunks are buffered: only a finished file is whole)."""
        # Same directory, so the rename is atomic (one filesystem); a fixed name, so a temp file
        # left by a crash during an earlier resume is simply overwritten.
        temp = target.with_name(f".{target.name}.rewrite.tmp")
        self = cls.__new__(cls)
        self._open(temp, compact=compact)
        try:
            for message in messages:
                # Salvaged messages were validated when first written, and re-encoding the
                # decoded JSON reproduces them (Python floats round-trip exactly).
                payload = json.dumps(message.data, separators=(",", ":")).encode()
                self._emit(message.topic, payload, message.log_time, replay=True)
            if compact:
                self._mcap.finish()
                self._finished = True
            self._file.flush()
            os.fsync(self._file.fileno())
            # POSIX rename keeps our open descriptor valid: it now names `target`.
            os.replace(temp, target)
        except BaseException:
            self._file.close()
            temp.unlink(missing_ok=True)
            raise
        self._path = target
        if compact:
            self._file.close()
        _fsync_directory(target.parent)
        return self

    # -- writing -------------------------------------------------------------------------------

    def write(self, channel: Channel, data: Mapping[str, Any]) -> int:
        """Validate `data` against `channel`'s schema and append it; return its log_time in ns.

        Raises RunLogValidationError naming the channel and field (nothing is written), or
        RunLogError if the writer is finished.
        """
        if not isinstance(channel, Channel):
            raise RunLogError(f"expected a Channel member, got {channel!r}")
        return self._emit(channel.topic, encode(channel, data))

    def finish(self) -> None:
        """Write the summary (schemas, channels, statistics, indexes) and footer; idempotent."""
        if self._finished:
            return
        self._finished = True
        try:
            self._mcap.finish()
            self._file.flush()
            os.fsync(self._file.fileno())
        finally:
            self._file.close()

    def __enter__(self) -> RunLogWriter:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        # Finish on errors too: a training crash should still leave a complete, indexed file.
        self.finish()

    @property
    def path(self) -> Path:
        """The log's path."""
        return self._path

    @property
    def finished(self) -> bool:
        """True once `finish` ran; further writes raise."""
        return self._finished

    @property
    def message_count(self) -> int:
        """Messages in the file, including those carried over by `resume`/`append`."""
        return self._count

    # -- internals -----------------------------------------------------------------------------

    def _open(self, path: Path, *, compact: bool = False) -> None:
        try:
            self._file: IO[bytes] = open(path, "wb")  # closed by finish()
        except OSError as exc:
            raise RunLogFileError(path, f"cannot be created: {exc.strerror}") from None
        self._path = path
        self._finished = False
        self._count = 0
        self._last_log_time = 0
        self._sequence: defaultdict[int, int] = defaultdict(int)
        self._mcap = Writer(
            self._file,
            use_chunking=True,
            # a chunk closes once it exceeds 0 bytes: one message per chunk (module doc)
            chunk_size=COMPACT_CHUNK_BYTES if compact else 0,
            compression=CompressionType.ZSTD if compact else CompressionType.NONE,
            index_types=IndexType.ALL,
            enable_crcs=True,
            enable_data_crcs=True,
        )
        self._mcap.start(profile="", library=LIBRARY)
        schema_ids: dict[str, int] = {}
        self._channel_ids: dict[str, int] = {}
        for channel in Channel:
            if channel.schema_name not in schema_ids:
                schema_ids[channel.schema_name] = self._mcap.register_schema(
                    channel.schema_name, SCHEMA_ENCODING, _schema_bytes(channel)
                )
            self._channel_ids[channel.topic] = self._mcap.register_channel(
                channel.topic, MESSAGE_ENCODING, schema_ids[channel.schema_name]
            )
        self._file.flush()

    def _emit(
        self, topic: str, payload: bytes, log_time: int | None = None, *, replay: bool = False
    ) -> int:
        """Append one encoded message; `log_time` is given only when replaying salvaged ones."""
        if self._finished:
            raise RunLogError(f"run log {os.fspath(self._path)!r} is finished; cannot write")
        if log_time is None:
            log_time = max(time.time_ns(), self._last_log_time + 1)
        self._last_log_time = max(self._last_log_time, log_time)
        channel_id = self._channel_ids.get(topic)
        if channel_id is None:
            # Only reachable when replaying: a topic written by another iamx version is kept,
            # without a schema, rather than silently dropped.
            channel_id = self._mcap.register_channel(topic, MESSAGE_ENCODING, 0)
            self._channel_ids[topic] = channel_id
        self._mcap.add_message(
            channel_id,
            log_time=log_time,
            data=payload,
            publish_time=log_time,
            sequence=self._sequence[channel_id],
        )
        self._sequence[channel_id] += 1
        self._count += 1
        if not replay:  # add_message closed the chunk; hand it to the OS (see module doc)
            self._file.flush()
        if topic == Channel.UPDATE.topic and not replay:
            os.fsync(self._file.fileno())
        return log_time


def check_appendable(path: str | os.PathLike[str]) -> RunLog:
    """The log at `path`, read, if `RunLogWriter.append` may add to it: a finished one.

    Appending rewrites the file whole, so a cut log would come back looking finished, and one
    a trainer is still writing would lose what it writes meanwhile. Raises RunLogFileError for
    such a log (and for one that is missing or not MCAP).
    """
    log = read_run_log(path)
    if not log.complete:
        raise RunLogFileError(
            path, f"is not a finished log ({log.error}): finish or resume its run first"
        )
    return log


def compact_run_log(path: str | os.PathLike[str]) -> tuple[int, int]:
    """Rewrite a finished log with zstd chunks of ~1 MiB (module doc); (bytes before, after).

    A log already compact, or one that is not complete (a run still writing, or a damaged
    file, whose salvage wants one message per chunk), is left as it is: (size, size).
    Raises RunLogFileError for a missing or non-MCAP file.
    """
    target = Path(path)
    log = read_run_log(target)
    before = target.stat().st_size
    if not log.complete or log.compressed:
        return before, before
    RunLogWriter._rewrite(target, log.messages, compact=True)
    return before, target.stat().st_size


def _at_or_before(message: LogMessage, step: int) -> bool:
    """The resume filter: keep config messages and every message with step <= `step`."""
    if message.topic == Channel.CONFIG.topic:
        return True
    value = message.data.get("step")
    return isinstance(value, int) and value <= step


def _schema_bytes(channel: Channel) -> bytes:
    return json.dumps(channel.schema, separators=(",", ":")).encode()


def _fsync_directory(directory: Path) -> None:
    # Makes the rename itself durable; not all platforms can open a directory, hence the guard.
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)
