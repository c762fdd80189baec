"""Per-run metrics from real run logs: last-10 means, t_first / t_solve, paper-compat quirks."""

import json

import pytest

from iamx.report import (
    ReportError,
    compute_metrics,
    run_config,
    summarize_run,
    summary_text,
)
from iamx.report.metrics import (
    collide_mr_into_train,
    episode_metrics,
    first_mean_step,
    first_step,
    last_mean,
)
from iamx.runlog import read_run_log
from tests.report.conftest import episode, series_messages, write_run
from tests.report.conftest import run_config as config_msg

# 12 training episodes (one per update): t_first at episode 2, t_solve at episode 4.
TRAIN = [0, 0, 5, 10, 40, 42, 44, 38, 45, 45, 41, 39]
COUNTS = [(i, 2 * i, 1) for i in range(12)]
# Two MR episodes per update; the first update's first MR episode already scores.
MR = [[3, 0]] + [[1, 2]] * 10 + [[40, 0]]
TOTAL = 2000


@pytest.fixture
def log(results_dir):
    path, _ = write_run(
        results_dir,
        "on-piam__4x4__s1",
        series_messages(TRAIN, MR, train_counts=COUNTS),
        algo="on-piam",
        map_name="4x4",
        seed=1,
        total_steps=TOTAL,
    )
    return read_run_log(path)


def test_default_metrics(log):
    m = compute_metrics(log, "on-piam__4x4__s1")
    assert (m.algo, m.map, m.seed, m.total_steps, m.complete) == ("on-piam", "4x4", 1, TOTAL, True)
    assert m.steps == 1200  # the last update's step
    t = m.train
    assert t.episodes == 12
    assert t.r_episode == pytest.approx(sum(TRAIN[-10:]) / 10)
    assert t.a_null == pytest.approx(sum(range(2, 12)) / 10)
    assert t.a_busy == pytest.approx(2 * sum(range(2, 12)) / 10)
    assert t.a_owner == 1.0
    assert (t.t_first_step, t.t_solve_step) == (210, 410)  # episode i ends at 100 i + 10
    assert (t.t_first, t.t_solve) == (210 / TOTAL, 410 / TOTAL)
    assert m.mr is not None
    assert m.mr.episodes == 24
    assert m.mr.r_episode == pytest.approx((1 + 2) * 4 / 10 + (40 + 0) / 10)
    assert (m.mr.t_first_step, m.mr.t_solve_step) == (100, 1200)  # MR steps are update steps


def test_to_json_shape(log):
    data = compute_metrics(log, "on-piam__4x4__s1").to_json()
    assert json.loads(json.dumps(data)) == data  # plain JSON
    assert set(data) == {
        "train",
        "mr",
        "steps",
        "total_steps",
        "episodes",
        "run_id",
        "algo",
        "map",
        "seed",
        "env",
        "complete",
        "finished",
        "missing_updates",
        "valid_mass",
        "valid_mass_joint",
        "valid_mass_components",
    }
    assert data["missing_updates"] == []  # written in one go
    assert data["complete"] and data["finished"]  # a log alone: complete is finished
    assert data["valid_mass"] is None  # this log's updates predate it
    assert data["valid_mass_joint"] is None and data["valid_mass_components"] is None
    assert set(data["train"]) == {
        "t_solve_mean100",
        "r_episode",
        "a_null",
        "a_busy",
        "a_owner",
        "a_invalid",
        "t_first",
        "t_solve",
    }
    # An old log: μRTS with the study's thresholds, named by its config's map, not recorded.
    assert data["env"] == {
        "name": "4x4",
        "kind": "microrts",
        "source": "4x4",
        "solve_threshold": 40.0,
        "first_threshold": 0.0,
        "invalid_names": ["a_null", "a_busy", "a_owner"],
        "recorded": False,
    }
    assert data["episodes"] == {"train": 12, "mr": 24}
    assert data["train"]["t_solve"] == 410 / TOTAL


def test_never_is_none_and_no_mr_is_null(results_dir):
    path, _ = write_run(
        results_dir,
        "penalty-0.1__4x4__s2",
        series_messages([0, 0, 0, 3]),
        algo="penalty-0.1",
        map_name="4x4",
        seed=2,
        total_steps=TOTAL,
    )
    m = compute_metrics(read_run_log(path), "x")
    assert m.train.r_episode == 0.75  # fewer than 10 episodes: all of them
    assert m.train.t_solve is None and m.train.t_solve_step is None
    assert m.train.t_first == 310 / TOTAL
    assert m.mr is None and m.to_json()["mr"] is None
    assert "never" in summary_text(m)


def test_paper_compat_collision_and_quirks(log):
    default = compute_metrics(log, "r")
    paper = compute_metrics(log, "r", paper_compat=True)
    assert paper.paper_compat
    # The training sequence interleaves train episode i (step 100 i + 10) and update i+1's first
    # MR episode (step 100 (i + 1)); its last 10 are the last 5 of each.
    firsts = [u[0] for u in MR]
    merged = [x for pair in zip(TRAIN, firsts, strict=True) for x in pair]
    assert paper.train.episodes == 24
    assert paper.train.r_episode == pytest.approx(sum(merged[-10:]) / 10)
    assert paper.train.r_episode != default.train.r_episode
    # Update 1's first MR episode (return 3, step 100) becomes the training t_first...
    assert paper.train.t_first_step == 100
    # ...and the MR row reuses it (here it happens to equal the MR curve's own t_first).
    assert paper.mr.t_first_step == paper.train.t_first_step
    # MR rows still average MR episodes only.
    assert paper.mr.r_episode == default.mr.r_episode


def test_paper_compat_never_solved_is_zero(results_dir):
    path, _ = write_run(
        results_dir,
        "co-iam__4x4__s1",
        series_messages([0, 1, 2], [[5], [0], [0]]),
        algo="co-iam",
        map_name="4x4",
        seed=1,
        total_steps=TOTAL,
    )
    log = read_run_log(path)
    default = compute_metrics(log, "r")
    paper = compute_metrics(log, "r", paper_compat=True)
    assert default.train.t_solve is None and default.mr.t_solve is None
    assert paper.train.t_solve == 0.0 and paper.mr.t_solve == 0.0
    # MR t_first: its own curve by default (update 1: step 100), the training one in paper mode,
    # where the collision puts that same MR episode (step 100) after train episode 0 (step 10).
    assert default.train.t_first_step == 110
    assert default.mr.t_first_step == 100
    assert paper.mr.t_first_step == paper.train.t_first_step == 100


def test_paper_compat_mr_reuses_training_t_first(results_dir):
    # MR scores only at update 3; the training curve at episode 1. Paper mode reports the latter.
    path, _ = write_run(
        results_dir,
        "off-piam__4x4__s1",
        series_messages([0, 4, 4], [[0], [0], [2]]),
        algo="off-piam",
        map_name="4x4",
        seed=1,
        total_steps=TOTAL,
    )
    paper = compute_metrics(read_run_log(path), "r", paper_compat=True)
    assert paper.train.t_first_step == 110
    assert paper.mr.t_first_step == 110
    assert compute_metrics(read_run_log(path), "r").mr.t_first_step == 300


def test_collision_inserts_each_updates_first_mr_episode():
    train = [episode(10, 1, 0), episode(110, 2, 1), episode(210, 3, 2)]
    mr = [episode(100, 10, 1), episode(100, 11, 1), episode(200, 20, 2), episode(300, 30, 3)]
    merged = collide_mr_into_train(train, mr)
    assert [e["r_episode"] for e in merged] == [1, 10, 2, 20, 3, 30]
    # An MR episode at the same step as a training episode goes after it (MR runs after the
    # update's rollout).
    merged = collide_mr_into_train([episode(100, 1, 0)], [episode(100, 9, 1)])
    assert [e["r_episode"] for e in merged] == [1, 9]


def test_solved_by_the_mean_of_100_episodes_beside_the_first_episode():
    # 99 episodes at 0, one lucky 10 (t_solve, the study's), then 100 at 8: the 100-episode
    # mean first reaches 8 when the lucky one has left the window and only 8s remain in it.
    returns = [0.0] * 50 + [10.0] + [0.0] * 49 + [8.0] * 100
    eps = [episode(10 * (i + 1), r) for i, r in enumerate(returns)]
    m = episode_metrics(eps, 2000, solve_threshold=8.0)
    assert m.t_solve_step == 510 and m.t_solve == 510 / 2000
    assert m.t_solve_mean_step == 2000 and m.t_solve_mean == 1.0
    assert first_mean_step(eps[:150], 8.0) is None  # the mean of the last 100 is 4.1
    assert first_mean_step(eps[:99], 0.0) is None  # fewer than 100 episodes: never
    assert first_mean_step(eps, None) is None
    assert first_mean_step([episode(1, 0.1)] * 100, 0.1) == 1  # 100 x 0.1 sums below 10.0


def test_pure_helpers():
    assert last_mean([]) is None
    assert last_mean(list(range(20))) == pytest.approx(14.5)
    eps = [episode(10, 0), episode(20, 40), episode(30, 41)]
    assert first_step(eps, 0, strict=True) == 20
    assert first_step(eps, 40, strict=False) == 20
    assert first_step(eps, 41, strict=True) is None


def test_last_config_wins(results_dir):
    # A resumed segment re-states the config with a longer run: its total_steps is the T.
    longer = config_msg("on-piam", "4x4", 1, 4000)
    path, _ = write_run(
        results_dir,
        "r",
        series_messages([1]),
        algo="on-piam",
        map_name="4x4",
        seed=1,
        total_steps=TOTAL,
        extra_configs=[longer],
    )
    assert run_config(read_run_log(path)).total_steps == 4000


def test_unusable_config_is_an_error(results_dir):
    path, _ = write_run(
        results_dir,
        "r",
        series_messages([1]),
        algo="on-piam",
        map_name="4x4",
        seed=1,
        total_steps=0,
    )
    with pytest.raises(ReportError, match="total_steps"):
        compute_metrics(read_run_log(path), "r")


def test_summarize_run_and_text(log, results_dir):
    m = summarize_run(results_dir / "on-piam__4x4__s1")
    assert m.run_id == "on-piam__4x4__s1"
    assert m == summarize_run(results_dir / "on-piam__4x4__s1" / "run.mcap")
    text = summary_text(m)
    assert "on-piam on 4x4, seed 1" in text
    assert "t_solve step 410 (20.5%)" in text
