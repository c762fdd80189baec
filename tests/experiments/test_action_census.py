"""experiments/action_census.py on committed runs: its sorting of orders agrees with the engine."""

import pytest
import torch

from tests.experiments import ROOT, load_script

RUNS = ROOT / "results" / "paper-10x10"

census = load_script("action_census")


def test_accepted_reads_the_parameter_of_the_chosen_type_only():
    row = [0] * (29 + 4)
    row[2] = 1  # HARVEST is a legal type
    row[10 + 1] = 1  # harvesting to the right is legal
    harvest = [0, 2, 3, 1, 0, 0, 0, 0]  # move dir 3 is ignored: HARVEST reads harvest dir only
    assert census.accepted(row, harvest)
    assert not census.accepted(row, [0, 2, 0, 2, 0, 0, 0, 0])  # harvest dir 2: illegal
    assert not census.accepted(row, [0, 1, 1, 1, 0, 0, 0, 0])  # MOVE: not a legal type
    row[4], row[18], row[22 + 3] = 1, 1, 1  # PRODUCE up a Worker
    assert census.accepted(row, [0, 4, 0, 0, 0, 0, 3, 0])
    assert not census.accepted(row, [0, 4, 0, 0, 0, 0, 4, 0])  # a Light: the type is illegal


@pytest.mark.parametrize("run", ["off-piam__10x10__s1", "penalty-0.1__10x10__s1"])
def test_census_of_a_committed_run_agrees_with_the_engine(run):
    # census() stops with SystemExit if the reward paid differs from the accepted harvests and
    # returns it counted: returning at all is its agreement with the engine.
    c = census.census(str(RUNS / run), 50, 2, masked=False, deterministic=True)
    assert sum(c.source.values()) == 50 * 2
    idle = sum(n for name, n in c.source.items() if name.endswith(", idle"))
    assert sum(c.orders.values()) == idle
    accepted = {kind for (kind, ok), n in c.orders.items() if ok and n}
    if run.startswith("off-piam"):  # it mines without its mask (REPORT.md: 40.0 greedy)
        assert c.reward > 0 and {"HARVEST", "RETURN"} <= accepted
    else:  # penalty-0.1 s1 never mines: own units only, no order but NONE accepted
        assert c.reward == 0 and accepted <= {"NONE"}
        assert set(c.source) <= {"own Worker, idle", "own Base, idle"}
    text = census.format_census(c)
    assert text.splitlines()[0].endswith("mask removed, as in MR, greedy")


def test_each_finished_games_reward_is_counted_once():
    # 210 steps of 2 games: each finishes one 200-step game, then starts another. Greedy,
    # off-piam s1 mines each game out (its committed greedy MR: 40.0 over 20 games).
    c = census.census(str(RUNS / "off-piam__10x10__s1"), 210, 2, masked=False, deterministic=True)
    assert c.game_rewards == [40, 40]
    assert c.reward >= sum(c.game_rewards)  # the 10 steps after have their own rewards
    line = census.format_census(c).splitlines()[-1]
    assert line == "  per finished game (2): lowest 40, median 40; 0 under 40, 0 under 20"
    short = census.census(
        str(RUNS / "off-piam__10x10__s1"), 20, 1, masked=False, deterministic=True
    )
    assert short.game_rewards == [] and "per finished game" not in census.format_census(short)


def test_a_runs_sampled_games_do_not_depend_on_the_runs_played_before_it():
    def play(run):
        c = census.census(str(RUNS / run), 30, 2, masked=True, deterministic=False)
        return c.timeline, c.source, c.orders

    alone = play("on-piam__10x10__s2")
    torch.rand(1000)  # draws from the global generator, as another run's sampling would
    play("off-piam__10x10__s1")
    assert play("on-piam__10x10__s2") == alone


@pytest.fixture(scope="module")
def penalty_001_game():
    """penalty-0.01 s1's first 80 greedy steps of one 10x10 game, played once for the tests."""
    return census.census(
        str(RUNS / "penalty-0.01__10x10__s1"), 80, 1, masked=False, deterministic=True
    )


def test_timeline_of_penalty_001_stops_at_the_piles_last_three(penalty_001_game):
    # results/FINDINGS.md: the penalty-0.01 policies mine at full speed (MOVE HARVEST MOVE RETURN)
    # for 66 steps, then stop when the pile's one-hot resource plane leaves its ">= 4" bin
    c = penalty_001_game
    assert len(c.timeline) == 80
    assert c.timeline == "MHMR" * 16 + "MH" + "." * 14
    assert c.resources_left == [[3, 20]]  # the near pile (0,0) and the far one (9,9)
    counts = {kind: n for (kind, ok), n in c.orders.items() if ok}
    assert counts == {"MOVE": 33, "HARVEST": 17, "RETURN": 16}
    assert "left on the Resource cells" in census.format_census(c, timeline=True)
    assert "step by step" not in census.format_census(c)


def test_piles_give_the_step_each_level_is_first_read(penalty_001_game):
    # the same game as above: MOVE HARVEST MOVE RETURN from step 0, so the n-th harvest is
    # ordered at step 4(n-1)+1 and its pile first reads 20-n before step 4(n-1)+2
    c = penalty_001_game
    near, far = c.piles.values()  # the unit order of the map: (0,0) first, then (9,9)
    assert near.shape == (80, 1) and near[0, 0] == 20 and (far == 20).all()
    assert census.first_steps(near[:, 0]) == {
        15: 18,
        10: 38,
        5: 58,
        4: 62,
        3: 66,
        2: None,
        1: None,
        0: None,
    }
    text = census.format_census(c, piles=True)
    assert "game 0, pile at cell 0 (20 at the start): 18 38 58 62 66 - - -" in text
    assert "cell 99" not in text  # the far pile is not mined, so not listed


def test_step_kind_splits_the_workers_orders_and_lumps_the_rest():
    assert census.step_kind("own Base, idle", "PRODUCE", True) == "Base"
    assert census.step_kind("own Worker, idle", "NONE", True) == "NONE"
    assert census.step_kind("own Worker, idle", "ATTACK", False) == "ATTACK"
    assert census.step_kind("own Worker, idle", "HARVEST", False) == "refused"
    assert census.step_kind("own Worker, idle", "RETURN", True) == "HARVEST+RETURN"
    assert census.step_kind("own Worker, idle", "MOVE", True) == "MOVE"
    assert census.step_kind("own Worker, idle", "PRODUCE", True) == "other"
    assert census.step_kind("empty", None, False) == "other"
    assert census.step_kind("own unit, busy", None, False) == "other"


def test_table_counts_the_timelines_steps(penalty_001_game):
    # the game above: 33 accepted MOVEs, 17 HARVESTs and 16 RETURNs, then 14 empty cells
    run = str(RUNS / "penalty-0.01__10x10__s1")
    c = penalty_001_game
    assert dict(c.kinds) == {"MOVE": 33, "HARVEST+RETURN": 33, "other": 14}
    assert c.kinds["HARVEST+RETURN"] == c.reward  # one reward per accepted harvest or return
    row = census.format_table([c]).splitlines()[2].split()
    assert row[0] == run and float(row[1]) == 33 * 200 / 80
    shares = dict(zip(census.STEP_KINDS, map(float, row[2:]), strict=True))
    assert shares == pytest.approx({k: 100 * c.kinds[k] / 80 for k in census.STEP_KINDS}, abs=0.05)


def _near_pile_at(tmp_path, amount):
    """The study's 10x10 map with its near pile (0,0) at `amount` instead of 20."""
    text = (ROOT / "iamx" / "envs" / "maps" / "basesWorkers10x10.xml").read_text()
    old = 'x="0" y="0" resources="20"'
    assert text.count(old) == 1
    path = tmp_path / f"near{amount}.xml"
    path.write_text(text.replace(old, f'x="0" y="0" resources="{amount}"'))
    return str(path)


def test_on_another_map_the_policy_plays_that_map(tmp_path):
    # penalty-0.01 s1 stops when its pile reads 3 (the test above: 17 harvests from 20, the last
    # load never returned): started at 23 it harvests 20 and stops at 3 again, started at 3 it
    # mines none. What it stops at is the reading, not a count of loads or the clock.
    run = str(RUNS / "penalty-0.01__10x10__s1")
    more = _near_pile_at(tmp_path, 23)
    c = census.census(run, 120, 1, masked=False, deterministic=True, game_map=more)
    near, far = c.piles.values()
    assert near[0, 0] == 23 and (far == 20).all()
    assert c.timeline == "MHMR" * 19 + "MH" + "." * 42
    assert c.reward == 39 and c.resources_left == [[3, 20]]
    assert census.format_census(c).splitlines()[0].endswith(f"greedy, on {more}")
    c = census.census(
        run, 80, 1, masked=False, deterministic=True, game_map=_near_pile_at(tmp_path, 3)
    )
    assert c.reward == 0 and c.resources_left == [[3, 20]]


def test_a_map_of_another_size_is_refused_by_name():
    with pytest.raises(SystemExit, match=r"plays 10x10 μRTS maps only .* this map is 4x4"):
        census.census(
            str(RUNS / "off-piam__10x10__s1"),
            10,
            1,
            masked=False,
            deterministic=True,
            game_map=str(ROOT / "iamx" / "envs" / "maps" / "basesWorkers4x4.xml"),
        )


@pytest.mark.parametrize(
    ("run", "first"), [("off-piam__10x10__s1", "own Worker, idle"), ("on-piam__10x10__s2", "empty")]
)
def test_start_choice_is_the_distribution_greedy_play_starts_from(run, first):
    # Greedy without its mask, off-piam s1 mines (40.0) and on-piam s2 picks an empty cell at
    # every step (a_null 200.0): the first state's unmasked unit choice, by what each cell holds,
    # is a distribution whose most likely kind is the one greedy play picks at step 0.
    c = census.census(str(RUNS / run), 1, 1, masked=False, deterministic=True)
    assert sum(c.start.values()) == pytest.approx(1.0, abs=1e-5)
    assert set(c.start) <= {"empty", "Resource", "enemy unit", "own Worker, idle", "own Base, idle"}
    assert max(c.start, key=c.start.get) == first
    assert c.source == {first: 1}
    text = census.format_census(c, start=True)
    assert f"    {first:20s} {100 * c.start[first]:8.3f} %" in text.splitlines()
    assert "at the first state" not in census.format_census(c)
