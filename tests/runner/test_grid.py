"""Grid files: validation messages, expansion to run ids and configs, the shipped grids."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from iamx.cli import main
from iamx.learn.config import preset_config
from iamx.learn.final_eval import FinalEval
from iamx.runner.grid import GridError, load_grid, parse_grid, run_id
from tests.runner.conftest import TINY, write_grid

REPO = Path(__file__).resolve().parents[2]
EXPERIMENTS = REPO / "experiments"
WALLS = REPO / "tests" / "golden" / "maps" / "walls12x12.xml"
BASE = {"algorithms": ["on-piam"], "maps": ["4x4"], "seeds": [1]}


def grid_error(data: dict, source: Path | None = None) -> str:
    with pytest.raises(GridError) as info:
        parse_grid(data, source=source)
    return str(info.value)


# ---- validation ------------------------------------------------------------------------------


def test_unknown_top_level_key_names_valid_keys_and_close_match():
    msg = grid_error({**BASE, "name": "g", "seed": [1]})
    assert "unknown top-level key 'seed'" in msg
    assert "did you mean 'seeds'?" in msg
    assert "algorithms, maps, envs, seeds, preset, total_steps, train" in msg


def test_unknown_train_key_names_valid_keys_and_close_match():
    msg = grid_error({**BASE, "name": "g", "train": {"mr_step": 5}})
    assert "[train]: unknown key 'mr_step' (did you mean 'mr_steps'?)" in msg
    assert "num_steps" in msg and "checkpoint_interval" in msg
    assert "'algo'" not in msg.split("valid:")[1]  # axis fields are not offered in [train]


def test_axis_fields_in_train_point_to_the_top_level_key():
    msg = grid_error({**BASE, "name": "g", "train": {"seed": 3}})
    assert "[train] seed is set by the grid itself" in msg and "'seeds'" in msg


def test_unknown_algorithm_lists_valid_ones_with_close_match():
    msg = grid_error({**BASE, "name": "g", "algorithms": ["on-piam", "off-piamm"]})
    assert "algorithms[1]" in msg and "'off-piamm'" in msg
    assert "did you mean 'off-piam'?" in msg and "co-iam" in msg and "penalty-<r>" in msg


def test_unknown_map_lists_valid_ones_with_close_match():
    msg = grid_error({**BASE, "name": "g", "maps": ["10x1O"]})
    assert "maps[0]" in msg and "did you mean '10x10'?" in msg
    assert "4x4, 10x10, 16x16, 24x24" in msg and "XML map file" in msg


def test_map_file_must_exist_and_parse(tmp_path):
    src = tmp_path / "grid.toml"
    msg = grid_error({**BASE, "name": "g", "maps": ["missing.xml"]}, source=src)
    assert "does not exist" in msg and str(tmp_path / "missing.xml") in msg
    (tmp_path / "broken.xml").write_text("<rts.PhysicalGameState><terrain>")
    msg = grid_error({**BASE, "name": "g", "maps": ["broken.xml"]}, source=src)
    assert "maps[0]" in msg and "broken.xml" in msg


@pytest.mark.parametrize(
    ("change", "expected"),
    [
        ({"seeds": [1, 2, 1]}, "seeds has duplicates [1]"),
        ({"seeds": []}, "seeds is empty"),
        ({"seeds": [1, -2]}, "seeds must lie in [0, 2**32 - 1]"),
        ({"seeds": [1, "2"]}, "seeds must be a list of integers"),
        ({"seeds": [True]}, "seeds must be a list of integers"),
        ({"algorithms": []}, "algorithms is empty"),
        ({"algorithms": "on-piam"}, "algorithms must be a list of strings"),
        ({"algorithms": ["penalty-0.1", "penalty-0.10"]}, "the same variant twice"),
        ({"maps": ["4x4", "4x4"]}, "maps lists the same map twice"),
        ({"total_steps": -5}, "total_steps must be a positive integer"),
        ({"total_steps": 1.5}, "total_steps must be a positive integer"),
        ({"preset": "papr"}, "did you mean 'paper'?"),
        ({"name": "../up"}, "name must be a string of letters"),
        ({"name": 3}, "name must be a string"),
        ({"description": 1}, "description must be a string"),
        ({"train": {"num_steps": 0}}, "num_steps must be >= 1, got 0"),
        ({"train": {"num_steps": "many"}}, "num_steps must be int, got 'many'"),
        ({"train": {"num_steps": 100, "num_minibatches": 8}}, "not divisible by num_minibatches"),
        ({"train": 5}, "[train] must be a table"),
    ],
)
def test_bad_values_say_which_and_why(change, expected):
    msg = grid_error({**BASE, "name": "g", **change})
    assert expected in msg


def test_missing_axes_are_named():
    msg = grid_error({"name": "g", "algorithms": ["on-piam"]})
    assert "missing maps or envs, seeds" in msg
    msg = grid_error({"name": "g", "envs": ["4x4"], "seeds": [1]})
    assert "missing algorithms (" in msg


def test_toml_syntax_error_names_the_file(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('algorithms = ["on-piam"\n')
    with pytest.raises(GridError, match="bad.toml: not valid TOML"):
        load_grid(bad)
    with pytest.raises(GridError, match="no such grid file"):
        load_grid(tmp_path / "nope.toml")


@pytest.mark.parametrize(
    "body",
    [
        'algorithms = ["on-piam"]\nmaps = ["4x4"]\nseeds = [1]\nsede = 3\n',
        'algorithms = ["on-piamm"]\nmaps = ["4x4"]\nseeds = [1]\n',
        'algorithms = ["on-piam"]\nmaps = ["5x5"]\nseeds = [1]\n',
        'algorithms = ["on-piam"]\nmaps = ["4x4"]\nseeds = [1, 1]\n',
        'algorithms = ["on-piam"]\nmaps = ["4x4"]\nseeds = [1]\n[train]\nnum_step = 5\n',
        "this is not toml",
    ],
)
def test_cli_bad_grid_exits_2_and_writes_nothing(tmp_path, monkeypatch, capsys, body):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "g.toml").write_text(body)
    before = sorted(p.name for p in tmp_path.iterdir())
    assert main(["sweep", "g.toml"]) == 2
    assert sorted(p.name for p in tmp_path.iterdir()) == before  # no results/ folder
    err = capsys.readouterr().err
    assert err.startswith("iamx sweep: ") and "g.toml" in err


def test_cli_bad_options_exit_2(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    write_grid(tmp_path / "g.toml", {**BASE, "name": "g"})
    assert main(["sweep", "g.toml", "--jobs", "0"]) == 2
    assert "--jobs must be >= 1" in capsys.readouterr().err
    assert main(["sweep", "g.toml", "--gpus-per-run", "1"]) == 2
    assert "only apply to --executor ray" in capsys.readouterr().err
    assert not (tmp_path / "results").exists()


# ---- expansion -------------------------------------------------------------------------------


def test_expansion_ids_order_and_configs():
    grid = parse_grid(
        {
            "name": "g",
            "algorithms": ["on-piam", "penalty-0.010"],
            "maps": ["4x4", "10x10"],
            "seeds": [3, 1],
            "total_steps": 4096,
            "train": {"num_steps": 512, "mr_interval": 2},
        }
    )
    runs = grid.runs()
    # Seed-major, in the grid file's seed order: a part-done sweep has whole seeds.
    assert [r.run_id for r in runs] == [
        "on-piam__4x4__s3",
        "penalty-0.01__4x4__s3",  # the canonical variant name
        "on-piam__10x10__s3",
        "penalty-0.01__10x10__s3",
        "on-piam__4x4__s1",
        "penalty-0.01__4x4__s1",
        "on-piam__10x10__s1",
        "penalty-0.01__10x10__s1",
    ]
    first = runs[0].config
    assert first == preset_config(
        "paper", algo="on-piam", map="4x4", seed=3, total_steps=4096, num_steps=512, mr_interval=2
    )
    assert runs[1].config.algo == "penalty-0.01"
    assert all(r.config.preset == "paper" for r in runs)


def test_total_steps_defaults_to_the_presets():
    grid = parse_grid({**BASE, "name": "g", "preset": "fast"})
    (run,) = grid.runs()
    assert run.config.total_steps == preset_config("fast").total_steps
    assert run.config.num_envs == 16 and run.config.preset == "fast"


def test_name_defaults_to_file_stem(tmp_path):
    path = write_grid(tmp_path / "my-grid.toml", BASE)
    assert load_grid(path).name == "my-grid"


def test_map_file_with_hostile_path(tmp_path):
    folder = tmp_path / "maps 'q\" \n x"
    folder.mkdir()
    shutil.copy(WALLS, folder / "my walls\n'1'.xml")
    grid_file = write_grid(
        tmp_path / "g.toml",
        {**BASE, "name": "g", "maps": ["4x4", f"{folder.name}/my walls\n'1'.xml"]},
    )
    grid = load_grid(grid_file)
    runs = grid.runs()
    assert [r.run_id for r in runs] == ["on-piam__4x4__s1", "on-piam__my_walls_1___s1"]
    # the config names the file absolutely: the train process may run elsewhere
    assert runs[1].config.map == str((folder / "my walls\n'1'.xml").resolve())


def test_map_files_with_the_same_stem_are_refused(tmp_path):
    for sub in ("a", "b"):
        (tmp_path / sub).mkdir()
        shutil.copy(WALLS, tmp_path / sub / "walls.xml")
    msg = grid_error({**BASE, "name": "g", "maps": ["a/walls.xml", "b/walls.xml"]}, tmp_path / "g")
    assert "same run ids" in msg and "on-piam__walls__s1" in msg


def test_run_id():
    assert run_id("co-iam", "24x24", 4) == "co-iam__24x24__s4"
    assert run_id("none", "/x/y/basesWorkers8x8.xml", 0) == "none__basesWorkers8x8__s0"


# ---- the shipped grid files ---------------------------------------------------------------------


def test_experiment_grids():
    grids = {p.stem: load_grid(p) for p in EXPERIMENTS.glob("*.toml")}
    columns = {f"paper-{m}": m for m in ("4x4", "10x10", "16x16", "24x24")}
    assert set(grids) >= {"paper", "huang2020", "smoke", *columns}
    for stem, grid in grids.items():
        assert grid.name == stem
    paper = grids["paper"]
    assert paper.algorithms == ("on-piam", "off-piam", "co-iam", "penalty-0.01", "penalty-0.1")
    assert paper.maps == ("4x4", "10x10", "16x16", "24x24") and paper.seeds == (1, 2, 3, 4)
    runs = {r.run_id: r.config for r in paper.runs()}
    assert len(runs) == 80 and all(c.total_steps == 1_000_000 for c in runs.values())
    assert all(c == preset_config("paper", algo=c.algo, map=c.map, seed=c.seed,
                                  total_steps=1_000_000) for c in runs.values())  # fmt: skip
    # the column grids are exactly paper's runs, so their results can be merged
    for column, map_name in columns.items():
        col = {r.run_id: r.config for r in grids[column].runs()}
        assert col == {rid: c for rid, c in runs.items() if c.map == map_name}
        assert len(col) == 20
    # the 4x4 rerun trains the same 20 configs as the 4x4 column, into its own folder
    rerun = {r.run_id: r.config for r in grids["paper-4x4-rerun"].runs()}
    assert rerun == {r.run_id: r.config for r in grids["paper-4x4"].runs()}
    # the 10x10 rerun: the one run of its column committed without a final policy
    rerun = {r.run_id: r.config for r in grids["paper-10x10-rerun"].runs()}
    assert rerun == {"on-piam__10x10__s1": runs["on-piam__10x10__s1"]}
    # the probes of the 24x24 plateau: paper-16x16's masked runs (seeds 1-2), changed in the
    # network alone
    col16 = {r.run_id: r.config for r in grids["paper-16x16"].runs()}
    for stem, change in (
        ("trunk-16x16-pooled", {"arch": "paper-penalty"}),
        ("trunk-16x16-24x24trunk", {"trunk": "conv3-pool2-conv2-pool2"}),
    ):
        probe = {r.run_id: r.config for r in grids[stem].runs()}
        assert len(probe) == 6 and probe == {
            rid: c.replace(**change)
            for rid, c in col16.items()
            if c.algo in ("on-piam", "off-piam", "co-iam") and c.seed in (1, 2)
        }, stem
        assert grids[stem].final_eval == FinalEval(20, ("sampled", "greedy")), stem
    huang = grids["huang2020"]
    assert huang.algorithms == (
        "on-piam", "co-iam", "penalty-0", "penalty-0.01", "penalty-0.1", "penalty-1"
    )  # fmt: skip
    assert len(huang.runs()) == 96 and huang.total_steps == 500_000
    # the study's grids and the main job evaluate each finished run both ways, 20 games each
    for stem in ("paper", "smoke", "paper-4x4-rerun", "paper-10x10-rerun", *columns):
        assert grids[stem].final_eval == FinalEval(20, ("sampled", "greedy")), stem
    smoke = grids["smoke"].runs()
    assert len(smoke) == 6 and {c.map for c in (r.config for r in smoke)} == {"4x4"}
    assert all(r.config.num_updates == 74 and r.config.batch_size == 2048 for r in smoke)


def test_tiny_grid_of_these_tests_is_valid(tmp_path):
    grid = load_grid(write_grid(tmp_path / "tiny.toml", TINY))
    assert [r.config.num_updates for r in grid.runs()] == [4, 4]
