"""experiments/fork_run.py: a fork with nothing changed is its run again, update for update;
a changed field applies from the fork's next update on, and the updates before are the run's."""

import shutil

import pytest

from iamx.learn.config import preset_config
from iamx.learn.ppo import Trainer
from iamx.runlog import read_run_log
from tests.experiments import load_script

fork_run = load_script("fork_run")
TIMING = {"sps", "rollout_s", "update_s", "mr_s"}


def updates(run_dir):
    log = read_run_log(run_dir / "run.mcap")
    return [{k: v for k, v in u.items() if k not in TIMING} for u in log.updates]


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """A 4x4 penalty-0.01 run of three updates and a copy of its checkpoint after the first."""
    tmp = tmp_path_factory.mktemp("fork")
    cfg = preset_config(
        "paper", algo="penalty-0.01", map="4x4", seed=1, total_steps=192, num_steps=64,
        num_minibatches=2, update_epochs=1, checkpoint_interval=1,
    )  # fmt: skip
    run = tmp / "run"
    Trainer(cfg, run).run(max_updates=1)
    shutil.copy(run / "checkpoints" / "latest.pt", tmp / "update-1.pt")
    assert Trainer(cfg, run).run()["status"] == "done"
    return run, tmp / "update-1.pt"


def test_a_fork_with_nothing_changed_is_the_run_again(run, tmp_path):
    run_dir, snap = run
    fork_run.fork(run_dir, snap, tmp_path / "same").run()
    assert len(updates(run_dir)) == 3
    assert updates(tmp_path / "same") == updates(run_dir)


def test_a_changed_field_applies_from_the_next_update(run, tmp_path):
    run_dir, snap = run
    fork_run.fork(run_dir, snap, tmp_path / "ent0", ent_coef=0.0).run()
    ours, theirs = updates(tmp_path / "ent0"), updates(run_dir)
    assert ours[0] == theirs[0]  # the checkpoint's update, from the copied log
    assert [u["ent_coef"] for u in ours] == [theirs[0]["ent_coef"], 0.0, 0.0]
    assert theirs[1]["ent_coef"] > 0.0
    assert ours[1]["policy_loss"] != theirs[1]["policy_loss"]
    assert (tmp_path / "ent0" / fork_run.FORKED).exists()


def test_a_fork_refuses_what_it_cannot_do(run, tmp_path):
    run_dir, snap = run
    with pytest.raises(SystemExit, match="exists"):
        fork_run.fork(run_dir, snap, run_dir)
    with pytest.raises(SystemExit, match="not an iamx checkpoint"):
        fork_run.fork(run_dir, run_dir / "policy.pt", tmp_path / "p")
    with pytest.raises(Exception, match="ent_cof"):
        fork_run.fork(run_dir, snap, tmp_path / "typo", ent_cof=0.0)


def test_compare_sets_the_fork_beside_its_run_row_by_row(run, tmp_path):
    run_dir, snap = run
    fork_run.fork(run_dir, snap, tmp_path / "same").run()
    fork_run.fork(run_dir, snap, tmp_path / "ent0", ent_coef=0.0).run()
    same = fork_run.compare(tmp_path / "same", every=1).splitlines()
    ent0 = fork_run.compare(tmp_path / "ent0", every=1).splitlines()
    assert "forked at update 1 with {'ent_coef': 0.0}" in ent0[0]
    # One row per update after the fork (updates 2 and 3), the run's cells then the fork's.
    assert [row.split("|")[0].strip() for row in same[2:]] == ["2-2", "3-3"]
    for row in same[2:]:
        _, theirs, ours = row.split("|")
        assert theirs.split() == ours.split()
    assert any(row.split("|")[1] != row.split("|")[2] for row in ent0[2:])
