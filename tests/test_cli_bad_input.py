"""Bad input across the commands: exit 2, one line naming the culprit, nothing played or written.

Each case here once went wrong (a traceback, exit 0 or 1, a page of text, a table printed before
the refusal, or a log rewritten); a fuzzing pass over the command line found them.
"""

import shutil
from pathlib import Path

import pytest

from iamx.cli import main

TAXI_RUN = Path(__file__).resolve().parents[1] / "results" / "taxi" / "on-piam__Taxi-v4__s1"


def refused(capsys, argv: list[str]) -> str:
    """Run `argv`; it must exit 2 and print nothing on stdout; returns its last stderr line."""
    assert main(argv) == 2
    captured = capsys.readouterr()
    assert captured.out == "", captured.out
    assert "Traceback" not in captured.err
    return captured.err.strip().splitlines()[-1]


@pytest.mark.parametrize(
    ("argv", "culprit"),
    [
        (["bench"], "env or train"),
        (["bench", "train", "--updates", "0"], "--updates 0"),
        (["bench", "train", "--threads", "0"], "--threads 0"),
        (["bench", "train", "--e2e-updates", "-1"], "--e2e-updates -1"),
        (["bench", "env", "--min-steps", "-5"], "--min-steps -5"),
        (["bench", "env", "--num-envs", "8", "0"], "--num-envs 0"),
        (["maps", "no-such-map.xml"], "no-such-map.xml"),
        (["train", "--algo", "on-pian", "--seed", "1"], "sb3-maskable-ppo"),
    ],
)
def test_bad_options_are_refused_before_any_work(capsys, argv, culprit):
    assert culprit in refused(capsys, argv)


def test_verify_env_names_a_folder_without_traces(capsys, tmp_path):
    assert "a folder without trace files" in refused(capsys, ["verify-env", str(tmp_path)])


def test_a_config_that_does_not_parse_says_which_format_was_expected(capsys, tmp_path):
    path = tmp_path / "cfg.yaml"
    path.write_text("algo: on-piam\n")
    line = refused(capsys, ["train", "--config", str(path)])
    assert str(path) in line and "TOML" in line


def test_eval_of_a_file_says_it_is_a_file(capsys, tmp_path):
    path = tmp_path / "notes.txt"
    path.write_text("hello\n")
    assert "a file, expected a run folder" in refused(capsys, ["eval", str(path)])


def test_eval_of_a_policy_that_is_not_a_torch_file_is_one_short_line(capsys, tmp_path):
    (tmp_path / "policy.pt").write_text("not a torch file\n")
    line = refused(capsys, ["eval", str(tmp_path)])
    assert "policy.pt: not a loadable iamx checkpoint" in line
    assert "weights_only" not in line  # torch's advice to load it unsafely stays out


@pytest.fixture
def taxi_run(tmp_path) -> Path:
    """A copy of a committed Taxi run (its log, config and policy)."""
    if not TAXI_RUN.is_dir():
        pytest.skip("the committed Taxi runs are not in this checkout")
    run = tmp_path / TAXI_RUN.name
    shutil.copytree(TAXI_RUN, run)
    return run


def test_eval_video_of_a_run_that_cannot_render_is_refused_before_playing(
    capsys, taxi_run, tmp_path
):
    video = tmp_path / "play.gif"
    line = refused(capsys, ["eval", str(taxi_run), "--episodes", "1", "--video", str(video)])
    assert "only μRTS runs render" in line and "Taxi-v4" in line
    assert not video.exists()


def test_eval_record_refuses_a_cut_log_and_leaves_it_as_it_was(capsys, taxi_run):
    log = taxi_run / "run.mcap"
    cut = log.read_bytes()[: log.stat().st_size // 2]
    log.write_bytes(cut)
    argv = ["eval", str(taxi_run), "--mask-removed", "--episodes", "1", "--record"]
    assert "not a finished log" in refused(capsys, argv)
    assert log.read_bytes() == cut  # not rewritten into a log that looks whole


def test_summary_of_a_log_damaged_before_its_config_names_the_file(capsys, taxi_run):
    log = taxi_run / "run.mcap"
    log.write_bytes(log.read_bytes()[:3])
    line = refused(capsys, ["summary", str(taxi_run)])
    assert str(log) in line


def test_report_and_compare_of_folders_with_no_readable_run_write_nothing(
    capsys, taxi_run, tmp_path
):
    bad = tmp_path / "bad"
    bad.mkdir()
    shutil.copytree(taxi_run, bad / "damaged")
    (bad / "damaged" / "run.mcap").write_bytes(b"not mcap")
    out = tmp_path / "report" / "REPORT.md"
    assert "no readable run" in refused(capsys, ["report", str(bad), "--out", str(out)])
    assert not out.parent.exists()
    good = tmp_path / "good"
    good.mkdir()
    shutil.copytree(taxi_run, good / taxi_run.name)
    compared = tmp_path / "COMPARE.md"
    line = refused(capsys, ["compare", str(good), str(bad), "--out", str(compared)])
    assert "no readable run" in line and str(bad) in line
    assert not compared.exists()


def test_sweep_into_a_run_folder_is_refused(capsys, taxi_run, tmp_path):
    grid = tmp_path / "g.toml"
    grid.write_text('name = "g"\nalgorithms = ["on-piam"]\nenvs = ["Taxi-v4"]\nseeds = [1]\n')
    line = refused(capsys, ["sweep", str(grid), "--out", str(taxi_run), "--dry-run"])
    assert "a run's folder" in line
