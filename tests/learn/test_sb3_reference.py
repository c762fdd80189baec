"""The reference row sb3-maskable-ppo (iamx.learn.reference): sb3-contrib's MaskablePPO trained
on iamx's games, logged, saved and played like iamx's own variants."""

import contextlib
import tempfile

import pytest
import torch

from iamx.cli import main
from iamx.learn.algorithms import family_of, get_algorithm
from iamx.learn.config import preset_config
from iamx.learn.learner import learner_class, load_learner, make_learner
from iamx.learn.reference import sb3 as sb3_module
from iamx.learn.reference.sb3 import MaskablePPOTrainer
from iamx.report import build_report
from iamx.runlog import read_run_log
from tests.envs.domains import TINY

LEDUC = "iamx/LeducHoldemVsRandom-v0"
REF = "sb3-maskable-ppo"


def config(**overrides):
    return preset_config("fast", algo=REF, map=LEDUC, seed=1, **{**TINY, **overrides})


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """Two sb3 updates on Leduc hold'em (seconds), the run folder a sweep would hold."""
    root = tmp_path_factory.mktemp("results")
    run = root / f"{REF}__leduc__s1"
    result = make_learner(config(), run).run()
    assert result["status"] == "done" and result["global_step"] == 128
    return root, run


def test_a_reference_name_is_a_ppo_row_with_its_own_trainer():
    row = get_algorithm(REF)
    assert row.name == REF and row.sample_masked and row.mr_eval and row.penalty == 0
    assert family_of(REF) == "ppo" and learner_class(REF) is MaskablePPOTrainer


def test_the_grids_settings_reach_maskableppo_where_they_mean_the_same(tmp_path):
    cfg = config(clip_value=False, gamma=0.9, gae_lambda=0.8, vf_coef=0.25, max_grad_norm=0.3)
    sb3 = make_learner(cfg, tmp_path / "run").sb3
    assert (sb3.n_steps, sb3.batch_size, sb3.n_epochs) == (32, 32, 1)
    assert (sb3.gamma, sb3.gae_lambda, sb3.vf_coef, sb3.max_grad_norm) == (0.9, 0.8, 0.25, 0.3)
    assert sb3.clip_range(1.0) == cfg.clip_coef and sb3.clip_range_vf is None
    assert sb3.ent_coef == 0.01 and sb3.normalize_advantage == cfg.norm_adv
    assert sb3.lr_schedule(1.0) == cfg.learning_rate and sb3.lr_schedule(0.5) == pytest.approx(
        cfg.learning_rate / 2
    )
    assert sb3.policy.optimizer.defaults["eps"] == 1e-8


def test_a_run_writes_nothing_outside_its_folder(tmp_path, monkeypatch):
    """sb3's own logger set-up makes an SB3-<time> folder in the temp dir; iamx's must not."""
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(tmp))
    monkeypatch.delenv("SB3_LOGDIR", raising=False)
    make_learner(config(), tmp_path / "run")
    assert list(tmp.iterdir()) == []


def test_its_log_has_iamxs_channels_and_reads_back_through_summary_and_report(trained, capsys):
    root, run = trained
    log = read_run_log(run / "run.mcap")
    assert len(log.updates) == 2 and log.train_episodes
    assert log.updates[-1]["lr"] == 0.0 and {"policy_loss", "entropy"} <= set(log.updates[-1])
    assert all(-7.0 <= e["r_episode"] <= 7.0 for e in log.train_episodes)
    assert main(["summary", str(run)]) == 0
    summary = capsys.readouterr().out
    assert f"{REF} on iamx_LeducHoldemVsRandom-v0" in summary and "MR:" in summary
    md = build_report(root, on_warning=None)
    assert f"| {REF} |" in md and f"| {REF}-MR |" in md


def test_its_final_policy_plays_with_the_mask_removed_sampled_and_greedy(trained, capsys):
    _, run = trained
    assert isinstance(load_learner(run), MaskablePPOTrainer)
    for greedy in ([], ["--greedy"]):
        assert main(["eval", str(run), "--mask-removed", "--episodes", "4", *greedy]) == 0
        out = capsys.readouterr().out
        assert "mask removed" in out and "r_episode" in out


def test_an_unknown_reference_algorithm_in_a_grid_lists_the_valid_ones(
    tmp_path, monkeypatch, capsys
):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "g.toml").write_text(
        f'algorithms = ["on-piam", "sb3-ppo"]\nenvs = ["{LEDUC}"]\nseeds = [1]\n'
    )
    assert main(["sweep", "g.toml"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "unknown reference algorithm 'sb3-ppo'" in err
    assert f"valid reference algorithms: {REF}" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["g.toml"]  # nothing written


def test_a_stopped_run_resumes_from_its_checkpoint(tmp_path):
    run = tmp_path / "run"
    first = make_learner(config(checkpoint_interval=1), run).run(max_updates=1)
    assert first["status"] == "stopped" and first["global_step"] == 64
    again = make_learner(config(checkpoint_interval=1), run).run()
    assert again["status"] == "done" and again["resumed_from"] == 64
    log = read_run_log(run / "run.mcap")
    assert [u["update"] for u in log.updates] == [1, 2] and (run / "policy.pt").exists()


def test_training_without_the_distributions_checks_changes_no_value(tmp_path, monkeypatch):
    """sb3 runs with torch's argument checks off (they only check): the same run with them on
    trains the same weights and logs the same losses, and the default is restored after."""
    default = torch.distributions.Distribution._validate_args
    fast = make_learner(config(), tmp_path / "fast")
    seen = []
    collect = fast.sb3.collect_rollouts

    def recording(*args, **kwargs):
        seen.append(torch.distributions.Distribution._validate_args)
        return collect(*args, **kwargs)

    fast.sb3.collect_rollouts = recording
    fast.run()
    assert seen == [False, False]
    assert torch.distributions.Distribution._validate_args is default
    monkeypatch.setattr(sb3_module, "_unchecked_distributions", contextlib.nullcontext)
    monkeypatch.setattr(torch.distributions.Distribution, "_validate_args", True)
    checked = make_learner(config(), tmp_path / "checked")
    checked.run()
    for a, b in zip(
        fast.model.state_dict().values(), checked.model.state_dict().values(), strict=True
    ):
        assert torch.equal(a, b)
    losses = ("policy_loss", "value_loss", "entropy", "approx_kl")
    for a, b in zip(
        *(read_run_log(r / "run.mcap").updates for r in (fast.out_dir, checked.out_dir)),
        strict=True,
    ):
        assert [a[k] for k in losses] == [b[k] for k in losses]


def test_a_run_on_saved_games_resumes_exactly(tmp_path):
    """μRTS's games are saved in the checkpoint (Leduc's are not, and start again): sb3's
    rollout goes on from sb3's own last observation, normalised before the MR evaluation moved
    the normaliser on, so the resumed run is the uninterrupted one, record for record."""
    cfg = preset_config("fast", algo=REF, map="4x4", seed=1, **{**TINY, "total_steps": 64 * 3})
    cfg = cfg.replace(checkpoint_interval=1)
    assert make_learner(cfg, tmp_path / "whole").run()["status"] == "done"
    assert make_learner(cfg, tmp_path / "resumed").run(max_updates=2)["status"] == "stopped"
    again = make_learner(cfg, tmp_path / "resumed").run()
    assert again["status"] == "done" and again["resumed_from"] == 64 * 2

    def records(run):
        log = read_run_log(run / "run.mcap")
        timing = ("sps", "rollout_s", "update_s", "mr_s")
        return [{k: v for k, v in u.items() if k not in timing} for u in log.updates]

    assert records(tmp_path / "resumed") == records(tmp_path / "whole")
    whole, resumed = (torch.load(tmp_path / r / "policy.pt") for r in ("whole", "resumed"))
    assert all(torch.equal(whole["model"][k], resumed["model"][k]) for k in whole["model"])
    # a checkpoint of saved games without sb3's rollout state (an earlier iamx's) is refused
    state = torch.load(tmp_path / "resumed" / "checkpoints" / "latest.pt")
    del state["sb3"]
    with pytest.raises(ValueError, match="cannot resume exactly"):
        make_learner(cfg, tmp_path / "other").load_state(state)
