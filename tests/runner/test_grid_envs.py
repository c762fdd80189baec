"""Grid files with an environment axis: ``envs`` strings and inline tables, run ids, the union
with ``maps``, every refusal, validation cost, and `config_changes` on configs saved before the
environment fields existed."""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

import gymnasium as gym
import numba
import pytest

from iamx.cli import main
from iamx.learn.config import ADDED_FIELDS, preset_config
from iamx.runner.grid import (
    ENV_TABLE_KEYS,
    EnvEntry,
    Grid,
    GridError,
    load_grid,
    parse_grid,
    run_id,
)
from iamx.runner.sweep import _changed_runs, config_changes

REPO = Path(__file__).resolve().parents[2]
WALLS = REPO / "tests" / "golden" / "maps" / "walls12x12.xml"
INFO_ENV = "tests.envs.userenvs:InfoMaskEnv-v0"
USER = "tests.envs.userenvs"
BASE = {"name": "g", "algorithms": ["on-piam"], "seeds": [1]}
RAINY = {
    "id": "Taxi-v4",
    "kwargs": {"is_rainy": True},
    "solve_threshold": 5,
    "first_threshold": -100,
    "mask_source": "info",
}


def grid_error(data: dict, source: Path | None = None) -> str:
    with pytest.raises(GridError) as info:
        parse_grid(data, source=source)
    return str(info.value)


def ids(grid: Grid) -> list[str]:
    return [r.run_id for r in grid.runs()]


class ExplodingEnv(gym.Env):
    """An env whose constructor fails the way a missing optional dependency does
    (``"tests.runner.test_grid_envs:ExplodingEnv"``, the module:ClassName form)."""

    def __init__(self) -> None:
        raise RuntimeError("needs a display")


# ---- strings and tables ----------------------------------------------------------------------


def test_env_strings_give_sources_and_run_ids():
    grid = parse_grid({**BASE, "algorithms": ["off-piam"], "envs": ["4x4", "Taxi-v4", INFO_ENV]})
    runs = grid.runs()
    assert [r.run_id for r in runs] == [
        "off-piam__4x4__s1",
        "off-piam__Taxi-v4__s1",
        "off-piam__tests.envs.userenvs_InfoMaskEnv-v0__s1",  # ':' sanitised
    ]
    assert [r.config.map for r in runs] == ["4x4", "Taxi-v4", INFO_ENV]
    assert grid.maps == () and [e.source for e in grid.envs] == ["4x4", "Taxi-v4", INFO_ENV]
    assert [e.kind for e in grid.envs] == ["microrts", "gymnasium", "gymnasium"]
    # a study map in envs trains exactly as it does in maps: same id, same config
    via_maps = parse_grid({**BASE, "algorithms": ["off-piam"], "maps": ["4x4"]}).runs()[0]
    assert (via_maps.run_id, via_maps.config) == (runs[0].run_id, runs[0].config)
    # string entries set no environment field: the configs stay study-shaped
    assert all(k not in r.config.to_dict() for r in runs for k in ADDED_FIELDS)


def test_inline_table_sets_the_runs_env_fields():
    grid = parse_grid({**BASE, "algorithms": ["off-piam"], "envs": [RAINY]})
    (run,) = grid.runs()
    assert run.run_id == "off-piam__Taxi-v4__s1"
    cfg = run.config
    assert cfg.map == "Taxi-v4" and cfg.env_kwargs == {"is_rainy": True}
    assert (cfg.solve_threshold, cfg.first_threshold, cfg.mask_source) == (5, -100, "info")
    assert cfg.vectorization == "auto" and cfg.algo == "off-piam"
    assert dict(grid.envs[0].options) == {
        "env_kwargs": {"is_rainy": True},
        "solve_threshold": 5,
        "first_threshold": -100,
        "mask_source": "info",
    }
    # each run gets its own copy of the kwargs: a run cannot change another's config
    a, b = parse_grid({**BASE, "seeds": [1, 2], "envs": [RAINY]}).runs()
    a.config.env_kwargs["is_rainy"] = False
    assert b.config.env_kwargs == {"is_rainy": True}


def test_table_vectorization_and_name():
    grid = parse_grid({**BASE, "envs": [{"id": INFO_ENV, "vectorization": "sync", "name": "pick"}]})
    (run,) = grid.runs()
    assert run.run_id == "on-piam__pick__s1"
    assert run.config.vectorization == "sync" and run.config.map == INFO_ENV


def test_train_may_set_other_fields_and_env_fields_for_every_env():
    grid = parse_grid(
        {
            **BASE,
            "envs": [RAINY, INFO_ENV],
            "train": {"mlp_hidden": 128, "mlp_layers": 3, "vectorization": "sync"},
        }
    )
    cfgs = [r.config for r in grid.runs()]
    assert [(c.mlp_hidden, c.mlp_layers, c.vectorization) for c in cfgs] == [(128, 3, "sync")] * 2
    assert [c.mask_source for c in cfgs] == ["info", "auto"]
    # a mask_source in [train] applies to every env (and is checked against each)
    grid = parse_grid({**BASE, "envs": ["Taxi-v4", INFO_ENV], "train": {"mask_source": "info"}})
    assert [r.config.mask_source for r in grid.runs()] == ["info", "info"]


def test_grid_file_with_envs_and_a_relative_xml(tmp_path):
    (tmp_path / "maps").mkdir()
    shutil.copy(WALLS, tmp_path / "maps" / "my walls.xml")
    path = tmp_path / "envs.toml"
    path.write_text(
        'algorithms = ["off-piam"]\n'
        'envs = ["maps/my walls.xml", "Taxi-v4",\n'
        '        {id = "Taxi-v4", name = "Taxi-rainy", kwargs = {is_rainy = true}, '
        'solve_threshold = 5, first_threshold = -100, mask_source = "info"},\n'
        '        {id = "maps/my walls.xml", name = "walls-short", kwargs = {max_steps = 50}}]\n'
        "seeds = [1]\n"
    )
    grid = load_grid(path)
    assert grid.name == "envs"
    runs = grid.runs()
    assert [r.run_id for r in runs] == [
        "off-piam__my_walls__s1",
        "off-piam__Taxi-v4__s1",
        "off-piam__Taxi-rainy__s1",
        "off-piam__walls-short__s1",
    ]
    walls = str((tmp_path / "maps" / "my walls.xml").resolve())
    assert runs[0].config.map == walls and runs[3].config.map == walls  # absolute
    assert runs[3].config.env_kwargs == {"max_steps": 50}
    assert runs[2].config.env_kwargs == {"is_rainy": True}


# ---- maps and envs together ------------------------------------------------------------------


def test_maps_and_envs_union_is_seed_major_maps_first():
    grid = parse_grid(
        {
            "name": "g",
            "algorithms": ["on-piam", "off-piam"],
            "maps": ["4x4"],
            "envs": ["Taxi-v4"],
            "seeds": [2, 1],
        }
    )
    assert grid.maps == ("4x4",) and [e.source for e in grid.envs] == ["Taxi-v4"]
    assert [e.source for e in grid.environments] == ["4x4", "Taxi-v4"]
    assert ids(grid) == [
        "on-piam__4x4__s2",
        "off-piam__4x4__s2",
        "on-piam__Taxi-v4__s2",
        "off-piam__Taxi-v4__s2",
        "on-piam__4x4__s1",
        "off-piam__4x4__s1",
        "on-piam__Taxi-v4__s1",
        "off-piam__Taxi-v4__s1",
    ]


def test_grid_built_in_code_and_run_id():
    grid = Grid(
        name="g",
        algorithms=("on-piam",),
        maps=("4x4",),
        seeds=(1,),
        envs=(EnvEntry("Taxi-v4", "taxi", {"mask_source": "info"}),),
    )
    runs = grid.runs()
    assert [r.run_id for r in runs] == ["on-piam__4x4__s1", "on-piam__taxi__s1"]
    assert runs[1].config.mask_source == "info" and runs[1].config.map == "Taxi-v4"
    assert run_id("co-iam", "24x24", 4) == "co-iam__24x24__s4"  # unchanged for maps
    assert run_id("none", "/x/y/my map.xml", 0) == "none__my_map__s0"
    assert run_id("off-piam", EnvEntry("Taxi-v4", "Taxi-v4"), 1) == "off-piam__Taxi-v4__s1"
    clash = Grid(
        name="g",
        algorithms=("on-piam",),
        maps=(),
        seeds=(1,),
        train={"mask_source": "obs"},
        envs=(EnvEntry("Taxi-v4", "taxi", {"mask_source": "info"}),),
    )
    with pytest.raises(GridError, match="run on-piam__taxi__s1: mask_source set both"):
        clash.runs()


# ---- refusals --------------------------------------------------------------------------------


def test_unknown_table_key_names_the_valid_ones_and_the_closest():
    msg = grid_error({**BASE, "envs": ["4x4", {"id": "Taxi-v4", "kwarg": {"is_rainy": True}}]})
    assert "envs[1]: unknown key 'kwarg' (did you mean 'kwargs'?)" in msg
    assert "valid: " + ", ".join(ENV_TABLE_KEYS) in msg
    assert ENV_TABLE_KEYS == (
        "id",
        "name",
        "kwargs",
        "solve_threshold",
        "first_threshold",
        "mask_source",
        "vectorization",
    )


def test_table_without_id():
    msg = grid_error({**BASE, "envs": [{"kwargs": {"is_rainy": True}}]})
    assert "envs[0]: an inline table needs id" in msg and "got no id" in msg
    assert "envs[0]: an inline table needs id" in grid_error({**BASE, "envs": [{"id": 3}]})


def test_bad_mask_source_names_the_choices():
    msg = grid_error({**BASE, "envs": ["Taxi-v4", {"id": "Taxi-v4", "mask_source": "infoo"}]})
    assert "envs[1]: mask_source: expected one of auto, method, info, obs" in msg
    assert "did you mean 'info'?" in msg


def test_unknown_env_id_gives_close_matches():
    msg = grid_error({**BASE, "envs": ["4x4", "Taxi-v9"]})
    assert "envs[1]: unknown environment 'Taxi-v9'" in msg and "close matches: Taxi-v4" in msg
    msg = grid_error({**BASE, "envs": [{"id": "5x5"}]})  # a map typo: not a gymnasium id either
    assert "envs[0]: unknown environment '5x5'" in msg and "4x4, 10x10, 16x16, 24x24" in msg
    msg = grid_error({**BASE, "envs": ["no_such_module_xyz:Env-v0"]})
    assert "envs[0]:" in msg and "cannot import module 'no_such_module_xyz'" in msg


@pytest.mark.parametrize(
    ("entry", "expected"),
    [
        (f"{USER}:BrokenMaskEnv-v0", "no action mask found"),
        ({"id": f"{USER}:BrokenMaskEnv-v0", "kwargs": {"defect": "float"}}, "dtype float32"),
        ({"id": f"{USER}:BrokenMaskEnv-v0", "kwargs": {"defect": "shape"}}, "has shape (4,)"),
        ({"id": f"{USER}:BrokenMaskEnv-v0", "kwargs": {"defect": "empty"}}, "all zero"),
        ({"id": f"{USER}:BrokenMaskEnv-v0", "kwargs": {"defect": "box_action"}}, "not supported"),
        (f"{USER}:BrokenComponentEnv-v0", "all zero for component 1"),
        ({"id": INFO_ENV, "mask_source": "method"}, "action_masks() is missing"),
        ({"id": "Taxi-v4", "kwargs": {"rainy": True}}, "cannot create the env with kwargs"),
        ({"id": "4x4", "mask_source": "info"}, "a μRTS map has its own masks"),
        ({"id": "4x4", "kwargs": {"max_steps": 0}}, "max_steps >= 1"),
        ({"id": "4x4", "kwargs": {"num_envs": 2}}, "set by the vector layer"),
    ],
)
def test_env_that_fails_to_resolve_names_its_entry(entry, expected):
    msg = grid_error({**BASE, "envs": ["Taxi-v4", entry]})
    assert msg.startswith("grid: envs[1]: ") and expected in msg


def test_env_whose_constructor_raises_is_a_grid_error():
    msg = grid_error({**BASE, "envs": ["tests.runner.test_grid_envs:ExplodingEnv"]})
    assert "envs[0]: cannot create" in msg and "RuntimeError: needs a display" in msg


def test_train_settings_are_checked_against_each_env():
    msg = grid_error({**BASE, "maps": ["4x4"], "train": {"mask_source": "info"}})
    assert "maps[0]: " in msg and "a μRTS map has its own masks" in msg
    msg = grid_error({**BASE, "envs": ["Taxi-v4"], "train": {"env_kwargs": 5}})
    assert "[train]: env_kwargs must be dict, got 5" in msg


@pytest.mark.parametrize(
    ("envs", "expected"),
    [
        ("Taxi-v4", "envs must be a list of env ids and inline tables"),
        (["Taxi-v4", 3], "envs must be a list of env ids and inline tables"),
        ([], "envs is empty"),
        ([{"id": "Taxi-v4", "kwargs": "is_rainy"}], "envs[0]: kwargs must be a table"),
        ([{"id": "Taxi-v4", "solve_threshold": "5"}], "solve_threshold must be a finite number"),
        ([{"id": "Taxi-v4", "first_threshold": True}], "first_threshold must be a finite number"),
        ([{"id": "Taxi-v4", "solve_threshold": float("inf")}], "must be a finite number"),
        ([{"id": "Taxi-v4", "vectorization": "asyncc"}], "did you mean 'async'?"),
        ([{"id": "4x4", "vectorization": "sync"}], "vectorization applies to gymnasium envs"),
        ([{"id": "Taxi-v4", "name": "a__b"}], "envs[0]: name must be a string"),
        ([{"id": "Taxi-v4", "name": "../up"}], "envs[0]: name must be a string"),
        (["missing.xml"], "envs[0]: map file"),
    ],
)
def test_bad_envs_values(envs, expected):
    assert expected in grid_error({**BASE, "envs": envs})


def test_missing_envs_file_says_where_it_looked(tmp_path):
    msg = grid_error({**BASE, "envs": ["maps/gone.xml"]}, source=tmp_path / "g.toml")
    assert "does not exist" in msg and str(tmp_path / "maps" / "gone.xml") in msg


def test_inline_field_also_in_train_is_refused():
    msg = grid_error({**BASE, "envs": [RAINY], "train": {"mask_source": "info"}})
    assert "envs[0] sets mask_source inline, and [train] sets mask_source" in msg
    msg = grid_error({**BASE, "envs": [RAINY], "train": {"env_kwargs": {"is_rainy": False}}})
    assert "envs[0] sets kwargs inline, and [train] sets env_kwargs" in msg
    # the same field in [train] is fine for a grid whose envs do not set it inline
    assert ids(parse_grid({**BASE, "envs": ["Taxi-v4"], "train": {"mask_source": "info"}})) == [
        "on-piam__Taxi-v4__s1"
    ]


def test_map_in_train_points_to_maps_and_envs():
    msg = grid_error({**BASE, "envs": ["Taxi-v4"], "train": {"map": "Taxi-v4"}})
    assert "[train] map is set by the grid itself" in msg and "'maps' or 'envs'" in msg


@pytest.mark.parametrize(
    ("data", "first", "second"),
    [
        ({"maps": ["4x4"], "envs": ["4x4"]}, "maps[0]", "envs[0]"),
        ({"envs": ["Taxi-v4", {"id": "Taxi-v4"}]}, "envs[0]", "envs[1]"),
        # "auto" is what an absent mask_source means: the same runs
        ({"envs": ["Taxi-v4", {"id": "Taxi-v4", "mask_source": "auto"}]}, "envs[0]", "envs[1]"),
        # two names for the same runs are still the same runs
        (
            {"envs": [{"id": "Taxi-v4", "name": "a"}, {"id": "Taxi-v4", "name": "b"}]},
            "envs[0]",
            "envs[1]",
        ),  # fmt: skip
    ],
)
def test_duplicate_envs_are_refused(data, first, second):
    msg = grid_error({**BASE, **data})
    assert f"{first} and {second} are the same env" in msg and "list each env once" in msg


def test_name_collisions_name_both_entries(tmp_path):
    rainy = {"id": "Taxi-v4", "kwargs": {"is_rainy": True}}
    msg = grid_error({**BASE, "envs": ["Taxi-v4", rainy]})
    assert "envs[0] ('Taxi-v4') and envs[1] ('Taxi-v4') give the same run ids" in msg
    assert "on-piam__Taxi-v4__s1" in msg and "both are named 'Taxi-v4'" in msg
    assert 'name = "Taxi-v4-2"' in msg  # how to fix it
    # named, they are two envs
    grid = parse_grid({**BASE, "envs": ["Taxi-v4", {**rainy, "name": "Taxi-rainy"}]})
    assert ids(grid) == ["on-piam__Taxi-v4__s1", "on-piam__Taxi-rainy__s1"]
    # an explicit name may collide with another env's label too
    msg = grid_error({**BASE, "maps": ["4x4"], "envs": [{"id": "10x10", "name": "4x4"}]})
    assert "maps[0] ('4x4') and envs[0] ('10x10') give the same run ids" in msg
    # map files with one stem, one in maps and one in envs
    for sub in ("a", "b"):
        (tmp_path / sub).mkdir()
        shutil.copy(WALLS, tmp_path / sub / "walls.xml")
    msg = grid_error({**BASE, "maps": ["a/walls.xml"], "envs": ["b/walls.xml"]}, tmp_path / "g")
    assert "maps[0] ('a/walls.xml') and envs[0] ('b/walls.xml')" in msg
    assert "on-piam__walls__s1" in msg


def test_cli_bad_env_exits_2_and_writes_nothing(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "g.toml").write_text('algorithms = ["on-piam"]\nenvs = ["Taxi-v9"]\nseeds = [1]\n')
    assert main(["sweep", "g.toml"]) == 2
    assert sorted(p.name for p in tmp_path.iterdir()) == ["g.toml"]
    err = capsys.readouterr().err
    assert err.startswith("iamx sweep: ") and "envs[0]" in err and "Taxi-v4" in err


def test_cli_dry_run_lists_env_runs(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "g.toml").write_text(
        'algorithms = ["off-piam"]\nmaps = ["4x4"]\n'
        'envs = [{id = "Taxi-v4", name = "taxi", mask_source = "info"}]\nseeds = [1]\n'
    )
    assert main(["sweep", "g.toml", "--dry-run"]) == 0
    out = capsys.readouterr().out
    assert "off-piam__4x4__s1" in out and "off-piam__taxi__s1" in out and "2 runs" in out
    assert not (tmp_path / "results").exists()


# ---- validation cost ---------------------------------------------------------------------------


def test_every_env_is_resolved_once(monkeypatch):
    import iamx.envs.description as description

    calls = []
    real = description.resolve_env

    def counting(source, **kwargs):
        calls.append(source)
        return real(source, **kwargs)

    monkeypatch.setattr(description, "resolve_env", counting)
    grid = parse_grid(
        {
            "name": "g",
            "algorithms": ["on-piam", "off-piam", "penalty-0.1"],
            "maps": ["4x4", "10x10"],
            "envs": ["Taxi-v4", RAINY | {"name": "rainy"}, INFO_ENV],
            "seeds": [1, 2, 3],
        }
    )
    assert len(grid.runs()) == 45
    assert calls == ["4x4", "10x10", "Taxi-v4", "Taxi-v4", INFO_ENV]


def test_microrts_validation_compiles_and_steps_nothing(monkeypatch):
    """Reading a μRTS grid loads its maps; it never runs (so never compiles) a game kernel."""
    from iamx.envs import engine
    from iamx.envs.vector import MiningVecEnv

    def refuse(*args, **kwargs):
        raise AssertionError("validation stepped a game")

    monkeypatch.setattr(MiningVecEnv, "reset", refuse)
    monkeypatch.setattr(MiningVecEnv, "step", refuse)
    kernels = {
        name: f
        for name, f in vars(engine).items()
        if isinstance(f, numba.core.registry.CPUDispatcher)
    }
    assert kernels
    before = {name: len(f.signatures) for name, f in kernels.items()}
    parse_grid(
        {
            **BASE,
            "maps": ["4x4", "10x10", "16x16", "24x24", str(WALLS)],
            "envs": [{"id": "4x4", "name": "short", "kwargs": {"max_steps": 50}}],
        }
    )
    assert {name: len(f.signatures) for name, f in kernels.items()} == before


# ---- config_changes: configs saved before a field existed ------------------------------------


def test_config_changes_treats_absent_keys_as_defaults():
    cfg = preset_config("fast", algo="off-piam", map="4x4", seed=1, total_steps=150_000)
    saved = cfg.to_dict()
    assert not set(ADDED_FIELDS) & set(saved)  # what a study run's config.json holds
    assert config_changes(saved, cfg) == {}
    # a field added to iamx after the run was saved (here: one the file lacks) is no change
    older = {k: v for k, v in saved.items() if k not in ("mr_num_envs", "norm_obs")}
    assert config_changes(older, cfg) == {}
    # a file written with every field, defaults included, is no change either
    full = dataclasses.asdict(cfg)
    assert set(ADDED_FIELDS) <= set(full)
    assert config_changes(full, cfg) == {}
    # a grid that now sets a new field away from its default is a change, from the default
    wider = cfg.replace(mlp_hidden=128, env_kwargs={"max_steps": 50})
    assert config_changes(saved, wider) == {
        "env_kwargs": ({}, {"max_steps": 50}),
        "mlp_hidden": (64, 128),
    }
    # a saved value that differs from the default is compared as it is
    assert config_changes({**saved, "mlp_layers": 3}, cfg) == {"mlp_layers": (3, 2)}
    # real changes are still reported; a key iamx no longer has reads <absent>
    assert config_changes({**older, "total_steps": 99, "gone": 1}, cfg) == {
        "total_steps": (99, 150_000),
        "gone": (1, "<absent>"),
    }
    # the machine fields: absent from the file is their default, ignored unless the grid sets
    # them (the sweep then passes ignore=() for them)
    no_threads = {k: v for k, v in saved.items() if k != "torch_threads"}
    machine = cfg.replace(torch_threads=2, channels_last=True)
    assert config_changes(no_threads, machine) == {}
    assert config_changes(no_threads, machine, ignore=()) == {
        "torch_threads": (0, 2),
        "channels_last": (False, True),
    }


def test_changed_runs_ignores_keys_missing_from_old_results(tmp_path):
    grid = parse_grid({**BASE, "maps": ["4x4"], "envs": ["Taxi-v4"], "train": {"num_steps": 64}})
    results = tmp_path / "results"
    for spec in grid.runs():
        run_dir = results / spec.run_id
        run_dir.mkdir(parents=True)
        (run_dir / "run.mcap").write_bytes(b"")
        old = spec.config.to_dict()
        for key in ("mr_num_envs", *ADDED_FIELDS):  # as written before these fields existed
            old.pop(key, None)
        (run_dir / "config.json").write_text(json.dumps(old))
    assert _changed_runs(grid, grid.runs(), results) == {}
    wider = parse_grid(
        {**BASE, "maps": ["4x4"], "envs": ["Taxi-v4"], "train": {"num_steps": 64, "mlp_hidden": 8}}
    )
    assert _changed_runs(wider, wider.runs(), results) == {
        "on-piam__4x4__s1": {"mlp_hidden": (64, 8)},
        "on-piam__Taxi-v4__s1": {"mlp_hidden": (64, 8)},
    }
