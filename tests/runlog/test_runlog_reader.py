"""read_run_log on finished, truncated and damaged files; errors for paths that are not logs.

The oracle for "which messages precede byte X" is the mcap library's own chunk index of the
finished file (the writer puts each message in its own chunk), not iamx's reader.
"""

import random
import struct
from dataclasses import dataclass
from pathlib import Path

import pytest
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from iamx.runlog import Channel, RunLogFileError, RunLogWriter, read_run_log

CONFIG = {"seed": 1}


@dataclass
class Finished:
    """A small finished log and, from the mcap library's index, where its chunks lie."""

    path: Path
    blob: bytes
    expected: list  # (topic, data) in write order
    starts: list  # byte offset where message k's chunk starts ...
    ends: list  # ... and where it ends
    summary_start: int

    def offsets(self, width=1):
        """Every offset where the layout varies, and every 29th inside the two big blocks.

        The schema definitions (first chunk) and the summary hold most of the bytes but one kind
        of content each; sampling them keeps the sweeps fast without skipping a kind of field.
        """
        n = len(self.blob)
        dense = [
            range(8, self.starts[0] + 96),  # header, the first chunk's own fields
            range(self.ends[0] - 64, self.summary_start + 96),  # every later message, DataEnd
            range(n - 8 - 29 - 64, n),  # end of the summary, footer, closing magic
        ]
        sampled = [range(8, self.ends[0], 29), range(self.summary_start, n, 29)]
        return sorted({o for r in dense + sampled for o in r if 8 <= o <= n - width})


@pytest.fixture
def finished(run_dir, stream):
    path = run_dir / "run.mcap"
    written = stream(range(1, 3))
    with RunLogWriter(path, config=CONFIG) as log:
        for channel, data in written:
            log.write(channel, data)
    blob = path.read_bytes()
    with open(path, "rb") as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    chunks.sort(key=lambda c: c.chunk_start_offset)
    # Footer: opcode, length, summary_start, summary_offset_start, crc; then the 8-byte magic.
    (summary_start,) = struct.unpack_from("<Q", blob, len(blob) - 8 - 29 + 9)
    expected = [(Channel.CONFIG.topic, CONFIG), *[(c.topic, d) for c, d in written]]
    assert len(chunks) == len(expected)
    return Finished(
        path,
        blob,
        expected,
        starts=[c.chunk_start_offset for c in chunks],
        ends=[c.chunk_start_offset + c.chunk_length for c in chunks],
        summary_start=summary_start,
    )


def _read_bytes(path, blob):
    path.write_bytes(blob)
    log = read_run_log(path)
    return log, [(m.topic, m.data) for m in log.messages]


def test_file_cut_at_many_offsets_yields_exactly_the_messages_before_the_cut(finished, tmp_path):
    f = finished
    cut_path = tmp_path / "cut 'it'.mcap"
    for cut in [*range(8), *f.offsets(), len(f.blob)]:
        log, got = _read_bytes(cut_path, f.blob[:cut])
        assert got == f.expected[: sum(end <= cut for end in f.ends)], f"cut at byte {cut}"
        if cut == len(f.blob):
            assert log.complete and log.error is None
        else:
            assert not log.complete, f"cut at byte {cut}"
            assert f"byte {cut}" in log.error, (cut, log.error)


def test_garbage_anywhere_returns_what_precedes_it_and_says_where(finished, tmp_path):
    f = finished
    rng = random.Random(0)
    bad_path = tmp_path / "bad.mcap"
    width = 4
    for first in f.offsets(width):  # not the magic: that makes it "not MCAP", tested below
        damaged = bytearray(f.blob)
        for i in range(first, first + width):
            damaged[i] ^= rng.randrange(1, 256)  # a non-zero xor: every byte really changes
        log, got = _read_bytes(bad_path, bytes(damaged))
        where = f"garbage at bytes {first}..{first + width - 1}"
        # Never a damaged message or one with a hole before it; all those before the damage ...
        assert got == f.expected[: len(got)], where
        assert len(got) >= sum(end <= first for end in f.ends), where
        # ... and nothing from a damaged chunk on (its CRC covers all of its content).
        spans = enumerate(zip(f.starts, f.ends, strict=True))
        hit = [k for k, (start, end) in spans if start < first + width and first < end]
        if hit:
            assert len(got) == hit[0], where
        assert not log.complete and "byte" in log.error, where


def test_garbage_in_a_message_payload_is_reported_at_its_chunk(finished, tmp_path):
    f = finished
    k = 5  # the JSON of the sixth message; everything else intact
    damaged = bytearray(f.blob)
    damaged[f.ends[k] - 10 : f.ends[k] - 2] = b"\xff" * 8
    log, got = _read_bytes(tmp_path / "bad.mcap", bytes(damaged))
    assert got == f.expected[:k]
    assert log.error.startswith(f"damaged CHUNK record at byte {f.starts[k]}: ")
    assert "crc validation failed" in log.error


def test_a_log_being_written_reads_like_a_truncated_one(finished, tmp_path):
    f = finished
    log, got = _read_bytes(tmp_path / "live.mcap", f.blob[: f.summary_start - 13])  # no DataEnd
    assert got == f.expected
    assert "without a footer" in log.error and not log.complete


def test_empty_file_is_an_unstarted_log_not_an_error(tmp_path):
    path = tmp_path / "run.mcap"
    path.write_bytes(b"")
    log = read_run_log(path)
    assert log.messages == [] and not log.complete and "inside the MCAP magic" in log.error


def test_missing_path_raises_naming_it(run_dir):
    path = run_dir / "nope.mcap"
    with pytest.raises(RunLogFileError, match="does not exist") as info:
        read_run_log(path)
    assert info.value.path == str(path)
    assert repr(str(path)) in str(info.value)


def test_directory_raises(run_dir):
    with pytest.raises(RunLogFileError, match="is a directory"):
        read_run_log(run_dir)


@pytest.mark.parametrize("content", [b"step,r\n1,2\n", b"\x89MCAP1\r\n" + b"\0" * 40])
def test_a_file_that_is_not_mcap_raises_naming_it(run_dir, content):
    path = run_dir / "metrics.csv"
    path.write_bytes(content)
    with pytest.raises(RunLogFileError, match="is not an MCAP file") as info:
        read_run_log(path)
    assert info.value.path == str(path)


def _foreign(path, steps, **writer_options):
    """An MCAP file written by mcap's own Writer, as another tool would: `steps` /update
    messages {"step": i}, the writer's options as given."""
    with open(path, "wb") as f:
        writer = Writer(f, **writer_options)
        writer.start()
        schema = writer.register_schema("x", "jsonschema", b"{}")
        channel = writer.register_channel("/update", "json", schema)
        for i in range(steps):
            writer.add_message(channel, log_time=i, data=b'{"step": %d}' % i, publish_time=i)
        writer.finish()
    return path


def test_reads_an_unchunked_mcap_written_by_another_tool(tmp_path):
    # Unchunked records carry no CRC: the reader then relies on structure and JSON alone.
    path = _foreign(
        tmp_path / "foreign.mcap", 3, use_chunking=False, compression=CompressionType.NONE
    )
    log = read_run_log(path)
    assert log.complete and [u["step"] for u in log.updates] == [0, 1, 2]
    blob = path.read_bytes()
    log, got = _read_bytes(tmp_path / "cut.mcap", blob[: len(blob) // 2])
    assert not log.complete and got == [("/update", {"step": i}) for i in range(len(got))]


@pytest.mark.parametrize("compression", [CompressionType.NONE, CompressionType.ZSTD])
def test_chunks_without_a_crc_are_checked_record_by_record(tmp_path, compression):
    # Another tool's chunks with their CRCs off: only the records' own structure vouches for
    # them, so a message length that overruns its chunk must stop the read at that chunk.
    path = _foreign(
        tmp_path / "foreign.mcap", 6, chunk_size=64, compression=compression, enable_crcs=False
    )
    log = read_run_log(path)
    assert log.complete and [u["step"] for u in log.updates] == list(range(6))
    if compression != CompressionType.NONE:
        return  # the damage below is written into an uncompressed chunk's bytes
    blob = bytearray(path.read_bytes())
    payload = b'{"step": 3}'
    at = blob.index(payload)
    # the message record's 8-byte length sits 22 + 8 bytes before its payload
    struct.pack_into("<Q", blob, at - 22 - 8, 10_000)
    log, got = _read_bytes(tmp_path / "bad.mcap", bytes(blob))
    assert not log.complete and "damaged CHUNK record" in log.error
    assert "a record inside it needs 10000 bytes" in log.error
    assert [d["step"] for _topic, d in got] == list(range(len(got))) and len(got) < 4
