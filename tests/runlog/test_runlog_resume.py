"""RunLogWriter.resume and .append: the filter, the marker, atomicity, and no gap or duplicate."""

import logging
import os

import pytest
from mcap.reader import make_reader
from mcap.writer import Writer

import iamx.runlog.writer as writer_module
from iamx.runlog import (
    Channel,
    RunLogFileError,
    RunLogValidationError,
    RunLogWriter,
    read_run_log,
)

from .messages import STEPS_PER_UPDATE, training_messages

CONFIG = {"seed": 2, "config": {"total_steps": 600}}


def _write_until_killed(path, messages, killed_after):
    """Write `messages`, then leave the file as SIGKILL would after `killed_after` of them.

    The cut falls in the middle of the next record, as when a kill interrupts a write.
    """
    size_at_kill = None
    with RunLogWriter(path, config=CONFIG) as log:
        for i, (channel, data) in enumerate(messages):
            log.write(channel, data)
            if i + 1 == killed_after:
                size_at_kill = path.stat().st_size
    with open(path, "r+b") as f:
        f.truncate(size_at_kill + 37)


def _topics_and_data(log):
    return [(m.topic, m.data) for m in log.messages]


def test_resume_keeps_messages_up_to_the_checkpoint_drops_later_ones_and_marks_it(run_dir):
    path = run_dir / "run.mcap"
    messages = training_messages(range(1, 5))  # 4 updates, 6 messages each
    _write_until_killed(path, messages, killed_after=3 * 6 + 2)  # 2 messages into update 4
    before = read_run_log(path)

    checkpoint = 2 * STEPS_PER_UPDATE  # saved after update 2 and its MR episodes
    with RunLogWriter.resume(path, step=checkpoint, update=2) as log:
        info = log.resume_info
    after = read_run_log(path)

    kept = [m for m in before.messages if m.topic == "/run/config" or m.data["step"] <= checkpoint]
    assert after.complete
    assert after.messages[:-1] == kept  # same data and the same, original log_times
    assert after.messages[-1].topic == "/run/resume"
    assert after.resumes == [{"step": checkpoint, "update": 2, "segment": 1}]
    assert max(m.data["step"] for m in kept if m.topic != "/run/config") == checkpoint
    assert (info.step, info.segment, info.kept, info.warning) == (checkpoint, 1, len(kept), None)
    assert info.dropped == len(before.messages) - len(kept) == 6 + 2
    assert "needs" in info.salvage_error  # the killed run's half-written record
    assert os.listdir(run_dir) == ["run.mcap"]  # no temp file left behind


def test_resumed_then_finished_log_equals_an_uninterrupted_one(tmp_path):
    # Reference: one run of 6 updates, never interrupted.
    everything = training_messages(range(1, 7))
    reference = tmp_path / "reference.mcap"
    with RunLogWriter(reference, config=CONFIG) as log:
        for channel, data in everything:
            log.write(channel, data)

    # The same run, killed twice and resumed from its latest checkpoint each time.
    path = tmp_path / "run.mcap"
    _write_until_killed(path, training_messages(range(1, 4)), killed_after=2 * 6 + 4)
    with RunLogWriter.resume(path, step=200, update=2, config={"resumed": 1}) as log:
        for channel, data in training_messages(range(3, 5))[:-1]:  # killed in update 4's MR
            log.write(channel, data)
    with RunLogWriter.resume(path, step=300, update=3, config={"resumed": 2}) as log:
        assert log.resume_info.segment == 2
        for channel, data in training_messages(range(4, 7)):
            log.write(channel, data)

    resumed = read_run_log(path)
    bookkeeping = {"/run/config", "/run/resume"}
    assert [(m.topic, m.data) for m in resumed.messages if m.topic not in bookkeeping] == [
        (c.topic, d) for c, d in everything
    ]
    assert resumed.configs == [CONFIG, {"resumed": 1}, {"resumed": 2}]
    assert resumed.resumes == [
        {"step": 200, "update": 2, "segment": 1},
        {"step": 300, "update": 3, "segment": 2},
    ]
    assert resumed.missing_updates == []
    times = [m.log_time for m in resumed.messages]
    assert times == sorted(times) and len(set(times)) == len(times)
    with open(path, "rb") as f:  # still a valid, indexed MCAP for the library
        assert make_reader(f, validate_crcs=True).get_summary().statistics.message_count == len(
            resumed.messages
        )


def test_resume_from_an_earlier_checkpoint_drops_a_later_resume_marker(run_dir):
    path = run_dir / "run.mcap"
    with RunLogWriter(path, config=CONFIG) as log:
        for channel, data in training_messages(range(1, 4)):
            log.write(channel, data)
    RunLogWriter.resume(path, step=300, update=3).finish()
    # The step-300 checkpoint turns out to be unusable; resume from step 100 instead.
    with RunLogWriter.resume(path, step=100, update=1) as log:
        assert log.resume_info.segment == 1
    log = read_run_log(path)
    assert log.resumes == [{"step": 100, "update": 1, "segment": 1}]
    assert max(u["step"] for u in log.updates) == 100


def test_resume_of_a_missing_log_starts_fresh_and_warns(run_dir, caplog):
    path = run_dir / "run.mcap"
    with caplog.at_level(logging.WARNING, logger="iamx.runlog.writer"):
        with RunLogWriter.resume(path, step=500, update=5, config=CONFIG) as log:
            info = log.resume_info
            log.write(Channel.TRAIN_EPISODE, training_messages(range(6, 7))[0][1])
    assert info.warning and "no run log" in info.warning and "step 500" in info.warning
    assert info.warning in caplog.text
    assert _topics_and_data(read_run_log(path))[:2] == [
        ("/run/resume", {"step": 500, "update": 5, "segment": 1}),
        ("/run/config", CONFIG),
    ]


def test_a_log_resumed_without_its_log_lacks_the_updates_up_to_the_checkpoint(run_dir):
    path = run_dir / "run.mcap"
    with RunLogWriter.resume(path, step=500, update=5, config=CONFIG) as log:
        for channel, data in training_messages(range(6, 8)):  # what the trainer writes next
            log.write(channel, data)
    assert read_run_log(path).missing_updates == [(1, 5)]


def test_resume_warns_when_the_salvage_ends_before_the_checkpoint(run_dir, caplog):
    path = run_dir / "run.mcap"
    _write_until_killed(path, training_messages(range(1, 4)), killed_after=3)  # mid update 1
    with caplog.at_level(logging.WARNING, logger="iamx.runlog.writer"):
        with RunLogWriter.resume(path, step=300, update=3) as log:
            warning = log.resume_info.warning
    assert "ends at step 90, before the checkpoint's step 300" in warning
    assert warning in caplog.text


def test_resume_of_a_file_that_is_not_mcap_raises_and_leaves_it(run_dir):
    path = run_dir / "run.mcap"
    path.write_bytes(b"not a log at all")
    with pytest.raises(RunLogFileError, match="is not an MCAP file"):
        RunLogWriter.resume(path, step=100, update=1)
    assert path.read_bytes() == b"not a log at all"


def test_a_failed_rewrite_leaves_the_old_log_untouched(run_dir, monkeypatch):
    path = run_dir / "run.mcap"
    _write_until_killed(path, training_messages(range(1, 3)), killed_after=8)
    original = path.read_bytes()

    def refuse(src, dst):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(writer_module.os, "replace", refuse)
    with pytest.raises(OSError, match="No space left"):
        RunLogWriter.resume(path, step=100, update=1)
    assert path.read_bytes() == original
    assert os.listdir(run_dir) == ["run.mcap"]


def test_resume_validates_its_arguments_before_touching_the_file(run_dir):
    path = run_dir / "run.mcap"
    _write_until_killed(path, training_messages(range(1, 2)), killed_after=3)
    original = path.read_bytes()
    with pytest.raises(RunLogValidationError, match="field 'step' expected integer"):
        RunLogWriter.resume(path, step=100.0, update=1)
    with pytest.raises(RunLogValidationError, match="field 'config.device'"):
        RunLogWriter.resume(path, step=100, update=1, config={"config": {"device": object()}})
    assert path.read_bytes() == original


def test_append_keeps_every_message_and_adds_eval_results(run_dir):
    path = run_dir / "run.mcap"
    with RunLogWriter(path, config=CONFIG) as log:
        for channel, data in training_messages(range(1, 3)):
            log.write(channel, data)
    before = read_run_log(path)
    result = {
        "step": 200,
        "mask_removed": True,
        "episodes": 10,
        "r_episode": {"mean": 38.5, "std": 1.5},
    }
    with RunLogWriter.append(path) as log:
        assert log.resume_info is None and log.message_count == len(before.messages)
        log.write(Channel.EVAL, result)
    after = read_run_log(path)
    assert after.complete and after.messages[:-1] == before.messages
    assert after.evals == [result] and after.resumes == []
    with pytest.raises(RunLogFileError, match="does not exist"):
        RunLogWriter.append(run_dir / "missing.mcap")


def test_append_reads_compressed_multi_message_chunks_and_keeps_unknown_topics(tmp_path):
    # A log from another writer (zstd chunks of many messages, a topic iamx does not know):
    # nothing is dropped by the rewrite.
    path = tmp_path / "other.mcap"
    with open(path, "wb") as f:
        writer = Writer(f)  # mcap's defaults: zstd-compressed 1 MiB chunks
        writer.start()
        schema = writer.register_schema("x", "jsonschema", b"{}")
        update = writer.register_channel("/update", "json", schema)
        custom = writer.register_channel("/custom", "json", 0)
        for i in range(4):
            writer.add_message(update if i % 2 else custom, i, b'{"step": %d}' % i, i)
        writer.finish()
    before = read_run_log(path)
    assert before.complete and len(before.messages) == 4
    RunLogWriter.append(path).finish()
    after = read_run_log(path)
    assert after.complete and after.messages == before.messages
    assert after.topic("/custom") == [{"step": 0}, {"step": 2}]
