"""mr_retention.png (iamx.report.retention): MR retention per run against the hidden fraction."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces

import iamx.report.retention as retention
from iamx.cli import main
from iamx.envs.census import RANDOM_EPISODES, random_return
from iamx.report import build_report, load_runs
from iamx.report.retention import (
    HiddenFractions,
    measure_retention,
    retention_points,
    write_retention,
)
from tests.report.conftest import TAXI_ENV, microrts_env, series_messages, write_run

LEDUC_ENV = {**TAXI_ENV, "name": "leduc", "source": "leduc", "nvec": [4], "obs_shape": [36]}
HIDDEN = {"4x4": 0.8, "leduc": 0.3}  # by construction, instead of a census
RANDOM = {"4x4": 2.0, "leduc": -0.5}  # by construction, instead of masked random play


def run(root, run_id, algo, env, trained, mr, seed=1):
    """A run whose last training episodes return `trained` and last MR episodes `mr` (None:
    no MR evaluation, as for the penalty variants)."""
    write_run(
        root,
        run_id,
        series_messages([trained] * 12, [[mr]] * 12 if mr is not None else (), fmt="gymnasium"),
        algo=algo,
        map_name=env["name"],
        seed=seed,
        total_steps=1200,
        env=env,
    )


@pytest.fixture
def runs(tmp_path):
    root = tmp_path / "results"
    root.mkdir()
    run(root, "on-piam__4x4__s1", "on-piam", microrts_env("4x4"), 40.0, 10.0)
    run(root, "off-piam__4x4__s1", "off-piam", microrts_env("4x4"), 40.0, 40.0)
    # a domain with negative returns: its floor is its worst run's, -1
    run(root, "on-piam__leduc__s1", "on-piam", LEDUC_ENV, 1.0, -1.0)
    run(root, "co-iam__leduc__s1", "co-iam", LEDUC_ENV, 1.5, 0.25)
    run(root, "penalty-0.1__leduc__s1", "penalty-0.1", LEDUC_ENV, 0.5, None)  # no mark
    return root


def metrics(root):
    return [r.metrics for r in load_runs(root, on_warning=None).runs]


def test_retention_is_the_share_kept_above_each_domains_worst_floor(runs):
    points = {p.run_id: p for p in retention_points(metrics(runs), HIDDEN.get, floor="worst")}
    assert set(points) == {
        "on-piam__4x4__s1",
        "off-piam__4x4__s1",
        "on-piam__leduc__s1",
        "co-iam__leduc__s1",
    }
    assert points["on-piam__4x4__s1"].retention == pytest.approx(0.25)  # floor 0: MR / trained
    assert points["off-piam__4x4__s1"].retention == pytest.approx(1.0)
    assert points["on-piam__leduc__s1"].retention == pytest.approx(0.0)  # the floor itself
    assert points["co-iam__leduc__s1"].retention == pytest.approx(1.25 / 2.5)
    assert {p.hidden for p in points.values() if p.env == "leduc"} == {0.3}


def test_an_env_that_cannot_be_measured_gets_no_mark_and_is_measured_once(runs):
    calls = []

    def measure(source):
        calls.append(source)
        if source == "leduc":
            raise ValueError("leduc: needs the 'rlcard' package (pip install 'iamx[zoo]')")
        return 0.8

    hidden = HiddenFractions(measure)
    points = retention_points(metrics(runs), hidden, floor="worst")
    retention_points(metrics(runs), hidden, floor="worst")
    assert {p.env for p in points} == {"4x4"} and sorted(calls) == ["4x4", "leduc"]
    assert "pip install" in hidden.failures["leduc"]


def test_no_mr_result_draws_nothing(tmp_path):
    root = tmp_path / "results"
    root.mkdir()
    run(root, "penalty-0.1__leduc__s1", "penalty-0.1", LEDUC_ENV, 0.5, None)
    no_mr = [m for m in metrics(root) if m.algo == "penalty-0.1"]
    assert write_retention(no_mr, tmp_path / "plots", HIDDEN.get) is None


def test_the_report_draws_and_links_it(runs, tmp_path, monkeypatch):
    measured = []
    monkeypatch.setattr(
        retention, "_census_joint", lambda source: measured.append(source) or HIDDEN[source]
    )
    monkeypatch.setattr(retention, "_random_return", RANDOM.__getitem__)
    out = tmp_path / "report" / "REPORT.md"
    md = build_report(runs, out, on_warning=None)
    png = out.parent / "mr_retention.png"
    assert png.read_bytes().startswith(b"\x89PNG") and png.stat().st_size > 10_000
    assert "](mr_retention.png)" in md and sorted(measured) == ["4x4", "leduc"]


def test_the_retention_table_gives_each_envs_iqm_per_algorithm(runs):
    from iamx.report.retention import retention_markdown
    from tests.report.test_report_table import cells

    text = retention_markdown(retention_points(metrics(runs), HIDDEN.get, floor="worst"), "worst")
    table = cells("## R\n\n" + text, "R")
    # one run per cell: the IQM is its retention, the interval collapses onto it
    assert table["4x4", "80.0%"]["on-piam"] == "0.25 [0.25, 0.25] (1)"
    assert table["4x4", "80.0%"]["off-piam"] == "1.00 [1.00, 1.00] (1)"
    assert table["4x4", "80.0%"]["co-iam"] == "–" and table["4x4", "80.0%"]["floor"] == "0"
    leduc = table["leduc", "30.0%"]
    assert (leduc["floor"], leduc["on-piam"], leduc["co-iam"]) == (
        "-1",
        "0.00 [0.00, 0.00] (1)",
        "0.50 [0.50, 0.50] (1)",
    )
    assert "penalty-0.1" not in text  # no mask, no MR row, no mark
    assert retention_markdown([]) == ""


def test_the_report_tables_the_hidden_fraction_and_the_retention(runs, tmp_path, monkeypatch):
    monkeypatch.setattr(retention, "_census_joint", HIDDEN.__getitem__)
    monkeypatch.setattr(retention, "_random_return", RANDOM.__getitem__)
    md = build_report(runs, tmp_path / "report" / "REPORT.md", on_warning=None)
    hidden = md.split("## Hidden fraction per environment\n", 1)[1].split("\n## ", 1)[0]
    # the last column: the masked random return, the default floor
    assert "| 4x4 | – | – | 80.0% | – | 2 |" in hidden
    assert "| leduc | – | – | 30.0% | – | -0.5 |" in hidden
    assert "## MR retention per environment" in md
    assert md.index("## MR retention per environment") < md.index("## Learning curves")


def test_envs_of_one_column_share_a_label():
    from iamx.report.retention import RetentionPoint, _labels

    def at(env, x):
        return RetentionPoint(f"on-piam__{env}", env, "on-piam", x, 1.0)

    points = [at("10x10", 0.9995), at("iamx_Leduc", 0.27), at("4x4", 0.982), at("x", 0.9996)]
    points.append(at("24x24", 1.0))  # drawn as 1 - 1e-6, its log-odds infinite otherwise
    points.append(at("iamx_ChessVsRandom-v0", 0.994))  # named short, to stay above the marks
    labels = _labels(points)
    names = [["Leduc"], ["4x4"], ["Chess"], ["10x10", "x"], ["24x24"]]
    assert [n for _, n in labels] == names
    assert [x for x, _ in labels] == pytest.approx([-0.432, 1.737, 2.219, 3.301, 6.0], abs=1e-3)


def test_the_hidden_axis_spreads_the_fractions_near_one():
    from iamx.envs.census import format_hidden
    from iamx.report.retention import RetentionPoint, log_odds, retention_figure

    # 98.2%, 99.6% and 99.999% a decade of odds or more apart; 50% in the middle, at 0
    assert log_odds([0.5, 0.9, 0.99, 0.999]) == pytest.approx([0.0, 0.9542, 1.9956, 2.9996], 1e-3)
    points = [
        RetentionPoint(f"on-piam__{e}__s1", e, "on-piam", h, 0.5)
        for e, h in [("Leduc", 0.27), ("4x4", 0.982), ("24x24", 0.999988)]
    ]
    ax = retention_figure(points).axes[0]
    labels = [t.get_text() for t in ax.get_xticklabels()]
    assert labels == ["10%", "50%", "90%", "99%", "99.9%", "99.99%", "99.999%"]
    lo, hi = ax.get_xlim()
    assert lo < log_odds([0.27])[0] and log_odds([0.999988])[0] < hi
    # and the tables print the share left where one decimal would round it to 100%
    assert [format_hidden(h) for h in (0.035, 0.982, 0.9995, 0.999988, 1.0)] == [
        "3.5%",
        "98.2%",
        "99.950%",
        "99.9988%",
        "100.0%",
    ]


class FixedReturnEnv(gym.Env):
    """Masked random play returns exactly `LENGTH` here: actions 1 and 3 of 4 are the valid
    ones (``info["action_mask"]``) and score 1, the invalid ones -10, and every episode ends
    after `LENGTH` steps. Unmasked random play would average (1 - 10) / 2 a step."""

    LENGTH = 5
    action_space = spaces.Discrete(4)
    observation_space = spaces.Box(0.0, 1.0, (2,), np.float32)
    MASK = np.array([0, 1, 0, 1], np.int8)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return np.zeros(2, np.float32), {"action_mask": self.MASK.copy()}

    def step(self, action):
        self.t += 1
        reward = 1.0 if self.MASK[int(action)] else -10.0
        return (
            np.zeros(2, np.float32),
            reward,
            self.t >= self.LENGTH,
            False,
            {"action_mask": self.MASK.copy()},
        )


FIXED = "tests.report.test_retention:FixedReturnEnv"
FIXED_ENV = {
    **TAXI_ENV,
    "name": "fixed",
    "source": FIXED,
    "nvec": [4],
    "obs_shape": [2],
    "max_episode_steps": None,
}


def test_masked_random_play_returns_what_the_env_gives_its_valid_actions():
    r = random_return(FIXED, episodes=10, num_envs=4, seed=3)
    assert (r.mean, r.std, r.episodes) == (5.0, 0.0, 10)
    # 4 games play 3, 3, 2 and 2 episodes from reset: all stop after the third's 15 steps
    assert r.steps == 4 * 3 * FixedReturnEnv.LENGTH
    with pytest.raises(ValueError, match="random return: episodes must be >= 1, got 0"):
        random_return(FIXED, episodes=0)


@pytest.fixture
def fixed_runs(tmp_path):
    root = tmp_path / "fixed-results"
    root.mkdir()
    run(root, "on-piam__fixed__s1", "on-piam", FIXED_ENV, 15.0, 10.0)
    run(root, "on-piam__fixed__s2", "on-piam", FIXED_ENV, 4.0, -40.0, seed=2)  # below random
    run(root, "off-piam__fixed__s1", "off-piam", FIXED_ENV, 15.0, 15.0)
    return root


def test_the_default_floor_is_the_envs_masked_random_return(fixed_runs):
    got = measure_retention(metrics(fixed_runs), {FIXED: 0.5}.get)
    assert got.floor == "random" and got.at_floor == ("on-piam__fixed__s2",)
    points = {p.run_id: p for p in got.points}
    assert points["on-piam__fixed__s1"].retention == pytest.approx((10 - 5) / (15 - 5))
    assert points["off-piam__fixed__s1"].retention == pytest.approx(1.0)
    assert {p.floor for p in got.points} == {5.0}
    # worst: the domain's lowest return, the left-out run's MR, so every run is kept
    worst = measure_retention(metrics(fixed_runs), {FIXED: 0.5}.get, floor="worst")
    assert worst.at_floor == () and {p.floor for p in worst.points} == {-40.0}
    by_id = {p.run_id: p.retention for p in worst.points}
    assert by_id["on-piam__fixed__s1"] == pytest.approx(50 / 55)
    assert by_id["on-piam__fixed__s2"] == pytest.approx(0.0)
    # an env whose floor cannot be measured gets no mark
    assert measure_retention(metrics(fixed_runs), {FIXED: 0.5}.get, random={}.get).points == ()


def _tables(md):
    from tests.report.test_report_table import cells

    return cells(md, "MR retention per environment"), md.split(
        "## Hidden fraction per environment\n", 1
    )[1].split("\n## ", 1)[0]


def test_the_cli_switches_the_floor_and_says_which(fixed_runs, tmp_path, capsys):
    out = tmp_path / "report" / "REPORT.md"
    assert main(["report", str(fixed_runs), "--out", str(out)]) == 0
    kept, hidden = _tables(out.read_text())
    assert kept["fixed", "50.0%"]["floor"] == "5"
    assert kept["fixed", "50.0%"]["on-piam"] == "0.50 [0.50, 0.50] (1)"
    assert "| fixed | Discrete(4) | info | 50.0% | – | 5 ± 0 |" in hidden
    assert "no better than masked random play" in out.read_text()
    assert "1 run trained at or below the floor" in out.read_text()
    assert main(["report", str(fixed_runs), "--out", str(out), "--retention-floor", "worst"]) == 0
    kept, hidden = _tables(out.read_text())
    assert kept["fixed", "50.0%"]["floor"] == "-40" and "random return" not in hidden
    assert "--retention-floor worst" in out.read_text()
    capsys.readouterr()
    assert main(["envs", FIXED, "--episodes", "8", "--steps", "8"]) == 0
    assert "| 50.0% | – | 5 ± 0 |" in capsys.readouterr().out  # the report's numbers


def test_a_bad_floor_is_one_line_and_writes_nothing(fixed_runs, tmp_path, capsys):
    out, plots = tmp_path / "r" / "REPORT.md", tmp_path / "plots"
    argv = ["report", str(fixed_runs), "--out", str(out), "--plots", str(plots)]
    assert main([*argv, "--retention-floor", "foo"]) == 2
    err = capsys.readouterr().err
    assert err == "iamx: --retention-floor: expected one of random, worst, got 'foo'\n"
    assert not out.parent.exists() and not plots.exists()
    with pytest.raises(ValueError, match="expected one of random, worst"):
        build_report(fixed_runs, floor_check := tmp_path / "x.md", retention_floor="best")
    assert not floor_check.exists()


def test_the_help_names_both_floors(capsys):
    with pytest.raises(SystemExit):
        main(["report", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "--retention-floor {random,worst}" in text
    assert f"({RANDOM_EPISODES} episodes, seed 0" in text and "(default: random)" in text


def test_a_trained_return_within_random_plays_standard_error_is_at_the_floor(fixed_runs):
    from iamx.envs.census import RandomReturn
    from iamx.report.retention import RandomReturns

    # std 20 over 10 episodes: a band of 20 / sqrt(10) = 6.3 above the floor of 5
    played = RandomReturn(FIXED, episodes=1000, steps=5000, seed=0, mean=5.0, std=20.0)
    got = measure_retention(
        metrics(fixed_runs), {FIXED: 0.5}.get, random=RandomReturns(lambda source: played)
    )
    # trained 15 clears 5 + 6.3; trained 4 does not
    assert got.at_floor == ("on-piam__fixed__s2",)
    run(fixed_runs, "co-iam__fixed__s1", "co-iam", FIXED_ENV, 11.0, 0.0)  # 6 above: inside
    got = measure_retention(
        metrics(fixed_runs), {FIXED: 0.5}.get, random=RandomReturns(lambda source: played)
    )
    assert set(got.at_floor) == {"on-piam__fixed__s2", "co-iam__fixed__s1"}
    # a bare number has no spread to measure: only at or below it is at the floor
    bare = measure_retention(metrics(fixed_runs), {FIXED: 0.5}.get, random={FIXED: 5.0}.get)
    assert bare.at_floor == ("on-piam__fixed__s2",)


def test_marks_beyond_the_axis_are_drawn_at_its_edge_and_counted():
    from iamx.report.retention import Y_RANGE, RetentionPoint, retention_figure

    points = [
        RetentionPoint("on-piam__taxi__s1", "Taxi-v4", "on-piam", 0.5, -9.0),
        RetentionPoint("off-piam__taxi__s1", "Taxi-v4", "off-piam", 0.5, 0.99),
    ]
    ax = retention_figure(points).axes[0]
    low, high = ax.get_ylim()
    assert low < Y_RANGE[0] < 0 < 1 < Y_RANGE[1] < high  # the -9 does not stretch the axis
    drawn = np.concatenate([c.get_offsets()[:, 1] for c in ax.collections if len(c.get_offsets())])
    assert sorted(drawn) == [Y_RANGE[0], 0.99]
    assert any(t.get_text().startswith("1 mark beyond -1 to 2") for t in ax.texts)
    ax = retention_figure(points[1:]).axes[0]
    assert not any("beyond" in t.get_text() for t in ax.texts)
