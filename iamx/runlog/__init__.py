"""The run log: every metric of a training run in one MCAP file, `<run_dir>/run.mcap`.

Foxglove and the `mcap` library open it directly (JSON messages with JSON schemas). Write it with
`RunLogWriter` (a context manager; `RunLogWriter.resume` continues a checkpointed run), read it,
salvaging truncated or damaged files, with `read_run_log`; a finished run's log shrinks with
`compact_run_log`. Channels and schemas: `Channel`.
"""

from iamx.runlog.errors import RunLogError, RunLogFileError, RunLogValidationError
from iamx.runlog.reader import LogMessage, RunLog, read_run_log
from iamx.runlog.schemas import Channel
from iamx.runlog.writer import ResumeInfo, RunLogWriter, check_appendable, compact_run_log

__all__ = [
    "Channel",
    "LogMessage",
    "ResumeInfo",
    "RunLog",
    "RunLogError",
    "RunLogFileError",
    "RunLogValidationError",
    "RunLogWriter",
    "check_appendable",
    "compact_run_log",
    "read_run_log",
]
