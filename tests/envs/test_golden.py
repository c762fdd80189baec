"""The compiled engine against every reference trace shipped in tests/golden/ (100% of steps)."""

import gzip
import json
from pathlib import Path

import pytest

from iamx.cli import main
from iamx.envs.golden import TraceError, load_trace, verify_trace

GOLDEN = Path(__file__).parents[1] / "golden"
TRACES = sorted(GOLDEN.glob("*.jsonl.gz"))


def test_traces_are_shipped():
    # Fail, never skip, when the golden files are missing: the suite is self-contained.
    assert len(TRACES) == 41, f"expected 41 traces in {GOLDEN}, found {len(TRACES)}"
    assert sum(1 for p in TRACES if p.name.startswith("walls12x12")) == 6


@pytest.mark.parametrize("path", TRACES, ids=lambda p: p.name.removesuffix(".jsonl.gz"))
def test_engine_matches_trace(path):
    trace = load_trace(path)
    steps, mismatch = verify_trace(trace)
    assert mismatch is None, str(mismatch)
    assert steps == len(trace.steps) > 0


def _copy_with(tmp_path, src, edit_step, key, value):
    lines = [json.loads(line) for line in gzip.open(src, "rt")]
    lines[1 + edit_step][key] = value
    out = tmp_path / "edited trace.jsonl"
    out.write_text("".join(json.dumps(line) + "\n" for line in lines))
    return out


def test_verify_env_cli_all_ok(capsys):
    assert main(["verify-env", str(GOLDEN)]) == 0
    assert "41 traces, 8161 steps matched" in capsys.readouterr().out


def test_verify_env_cli_reports_first_mismatch(tmp_path, capsys):
    edited = _copy_with(tmp_path, GOLDEN / "4x4_expert.jsonl.gz", 7, "reward", 5)
    assert main(["verify-env", str(edited)]) == 1
    out = capsys.readouterr().out
    assert "edited trace.jsonl: step 7: reward: expected 5, actual" in out


def test_verify_env_plane_mismatch_names_cell(tmp_path):
    src = GOLDEN / "10x10_seed1.jsonl.gz"
    lines = [json.loads(line) for line in gzip.open(src, "rt")]
    lines[4]["obs"][1][55] += 3  # resources plane at cell 55 of step 3
    path = tmp_path / "t.jsonl"
    path.write_text("".join(json.dumps(line) + "\n" for line in lines))
    _, mismatch = verify_trace(load_trace(path))
    assert mismatch is not None and mismatch.step == 3
    assert "obs[1] resources at cell 55 (x=5, y=5)" in mismatch.field


def test_trace_with_unknown_map_names_the_file(tmp_path):
    lines = [json.loads(line) for line in gzip.open(GOLDEN / "walls12x12_seed0.jsonl.gz", "rt")]
    lines[0]["map_file"] = "elsewhere.xml"
    path = tmp_path / "t.jsonl"
    path.write_text("".join(json.dumps(line) + "\n" for line in lines[:3]))
    with pytest.raises(TraceError, match=r"elsewhere.xml.*is not a study map.*does not exist"):
        verify_trace(load_trace(path))


def test_unreadable_trace(tmp_path):
    path = tmp_path / "t.jsonl.gz"
    path.write_bytes(b"not gzip")
    with pytest.raises(TraceError, match="cannot read trace"):
        load_trace(path)
