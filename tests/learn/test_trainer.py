"""The PPO loop end to end: every variant on every map, logs, checkpoints, resume, schedule."""

import os
import pickle
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from mcap.reader import make_reader

from iamx.learn.checkpoint import CheckpointError, load_checkpoint
from iamx.learn.config import ConfigError, preset_config
from iamx.learn.ppo import Trainer
from iamx.runlog import read_run_log
from iamx.runner.progress import read_progress
from tests.runner.conftest import wait_for

TIMING = {"sps", "rollout_s", "update_s", "mr_s"}
TINY = dict(num_steps=64, num_minibatches=2, update_epochs=1, mr_steps=32, mr_num_envs=2)


def tiny(algo="on-piam", map="4x4", **kw):
    return preset_config(
        "paper", algo=algo, map=map, **{**TINY, "seed": 1, "total_steps": 128, **kw}
    )


def messages(run_dir, topic):
    out = [m.data for m in read_run_log(Path(run_dir) / "run.mcap").messages if m.topic == topic]
    return [{k: v for k, v in d.items() if k not in TIMING} for d in out]


@pytest.mark.parametrize("map_name", ["4x4", "10x10", "16x16", "24x24"])
@pytest.mark.parametrize("algo", ["on-piam", "off-piam", "co-iam", "penalty-0.01", "none"])
def test_every_variant_trains_on_every_map(tmp_path, algo, map_name):
    run = tmp_path / "run dir"
    # two MR games of 200 steps: one MR episode each
    result = Trainer(tiny(algo, map_name, total_steps=64, mr_steps=400), run).run()
    assert result["status"] == "done" and result["global_step"] == 64
    with open(run / "run.mcap", "rb") as f:  # the mcap library's own reader
        topics = [channel.topic for _, channel, _ in make_reader(f).iter_messages()]
    assert topics[0] == "/run/config" and topics.count("/update") == 1
    masked = algo in ("on-piam", "off-piam", "co-iam")
    assert topics.count("/episode/mr") == (2 if masked else 0)
    assert (run / "checkpoints" / "final.pt").exists()
    (update,) = messages(run, "/update")
    # only a variant that collects masks can say how much of π lies on valid actions
    assert ("valid_mass" in update) == ("valid_mass_joint" in update) == masked
    if masked:
        assert 0 < update["valid_mass"] < 1
        components = [v for k, v in update.items() if k.startswith("valid_mass_c")]
        assert 2 <= len(components) <= 8  # those of μRTS's 8 not empty in the whole batch
        # every component valid is no likelier than the likeliest one being valid
        assert 0 < update["valid_mass_joint"] <= max(components)


class Spy(Trainer):
    """The real trainer, recording what each step of the games saw: the mask of the state, the
    actions taken, the raw reward and the invalid counts the game reported."""

    def __init__(self, *a, **kw):
        super().__init__(*a, **kw)
        self.steps = []

    def _step_env(self, env, actions, **kw):
        mask = env.action_masks().copy()
        obs, reward, done, info = super()._step_env(env, actions, **kw)
        self.steps.append(
            {
                "env": "mr" if env is self.mr_env else "train",
                "mask": mask,
                "actions": actions.cpu().numpy().copy(),
                "reward": reward.copy(),
                "invalid": info["invalid"].copy(),
            }
        )
        return obs, reward, done, info


def _chosen_allowed(mask, actions, nvec):
    """(N,) bool: every component of each game's action is allowed by that game's mask."""
    offsets = np.concatenate([[0], np.cumsum(nvec)[:-1]])
    return mask[np.arange(len(actions))[:, None], offsets[None, :] + actions].all(axis=1)


def test_penalty_shapes_training_reward_but_logs_raw_return(tmp_path, monkeypatch):
    import iamx.learn.ppo as ppo

    # 4x4 with 200-step episodes: 400 steps = 2 full episodes per game
    cfg = tiny("penalty-1", total_steps=400, num_steps=400, mr_eval=False)
    rewards_into_gae = []
    real_gae = ppo.compute_gae

    def gae_spy(rewards, *args):
        rewards_into_gae.append(rewards.clone())
        return real_gae(rewards, *args)

    monkeypatch.setattr(ppo, "compute_gae", gae_spy)
    trainer = Spy(cfg, tmp_path)
    trainer.run()
    raw = np.stack([s["reward"] for s in trainer.steps])  # (T, N)
    invalid = np.stack([s["invalid"].sum(axis=1) for s in trainer.steps])
    assert invalid.sum() > 0
    shaped = rewards_into_gae[0].numpy()
    np.testing.assert_allclose(shaped, (raw - 1.0 * invalid).astype(np.float32), rtol=0, atol=1e-6)
    episodes = messages(tmp_path, "/episode/train")
    assert len(episodes) == 2
    # logged before the penalty: the episode returns are the raw rewards' sums
    np.testing.assert_allclose(
        [ep["r_episode"] for ep in episodes], [raw[:200].sum(), raw[200:].sum()], atol=1e-9
    )
    assert sum(ep["a_null"] + ep["a_busy"] + ep["a_owner"] for ep in episodes) == invalid.sum()


@pytest.mark.parametrize("algo", ["on-piam", "off-piam", "co-iam"])
def test_masked_rollouts_only_take_allowed_actions_and_mr_plays_without_the_mask(tmp_path, algo):
    cfg = tiny(algo, "10x10", num_envs=2, total_steps=256, mr_steps=400)
    trainer = Spy(cfg, tmp_path)
    trainer.run()
    train = [s for s in trainer.steps if s["env"] == "train"]
    mr = [s for s in trainer.steps if s["env"] == "mr"]
    nvec = trainer.nvec
    # every component of every training action is allowed: never an empty or a foreign cell
    assert all(_chosen_allowed(s["mask"], s["actions"], nvec).all() for s in train)
    # the MR games are played by the unmasked policy: an untrained one picks forbidden actions
    forbidden = sum(int((~_chosen_allowed(s["mask"], s["actions"], nvec)).sum()) for s in mr)
    assert len(mr) == 2 * 200 and forbidden > 100  # 2 updates, 2 games x 200 steps each


def test_lr_anneals_to_zero_on_the_overshooting_update(tmp_path):
    cfg = tiny(total_steps=200, num_steps=64)  # 4 updates: t = 64, 128, 192, 256 > 200
    Trainer(cfg, tmp_path).run()
    lrs = [u["lr"] for u in messages(tmp_path, "/update")]
    expected = [3e-4 * max(0.0, 1 - t / 200) for t in (64, 128, 192, 256)]
    np.testing.assert_allclose(lrs, expected)
    assert lrs[-1] == 0.0


def test_same_seed_same_metrics_other_seed_not(tmp_path):
    for name, seed in (("a", 1), ("b", 1), ("c", 2)):
        Trainer(tiny(total_steps=256, seed=seed), tmp_path / name).run()
    for topic in ("/episode/train", "/episode/mr", "/update"):
        assert messages(tmp_path / "a", topic) == messages(tmp_path / "b", topic)
    assert messages(tmp_path / "a", "/update") != messages(tmp_path / "c", "/update")


def test_training_episodes_are_full_episodes_only(tmp_path):
    # 2048-step rollouts reset each time: 10 episodes + a 48-step tail that is not logged
    cfg = tiny(total_steps=4096, num_steps=2048, num_minibatches=8, mr_eval=False)
    Trainer(cfg, tmp_path).run()
    eps = messages(tmp_path, "/episode/train")
    assert len(eps) == 20 and all(e["length"] == 200 for e in eps)
    assert [e["step"] for e in eps[:3]] == [200, 400, 600]
    assert eps[10]["step"] == 2048 + 200


def test_checkpoint_is_data_only(tmp_path):
    Trainer(tiny(), tmp_path).run()
    state = torch.load(tmp_path / "checkpoints" / "final.pt", weights_only=True)
    assert state["global_step"] == 128 and "model" in state and "rng" in state

    class Evil:
        def __reduce__(self):
            return (os.system, ("echo pwned > " + str(tmp_path / "pwned"),))

    evil = tmp_path / "evil.pt"
    # protocol 2, the one torch.save writes: a file that looks like a checkpoint in every way
    # but its payload (a newer protocol only adds torch's warning about the protocol)
    evil.write_bytes(pickle.dumps({"model": Evil()}, protocol=2))
    with pytest.raises(CheckpointError, match="not a loadable iamx checkpoint"):
        load_checkpoint(evil)
    assert not (tmp_path / "pwned").exists()


def test_resume_refuses_a_checkpoint_of_another_config(tmp_path):
    Trainer(tiny(total_steps=256, checkpoint_interval=1), tmp_path).run()
    (tmp_path / "checkpoints" / "final.pt").unlink()
    (tmp_path / "done.json").unlink()  # as if killed before the end
    with pytest.raises(ValueError, match="another config; differing fields"):
        Trainer(tiny(total_steps=256, gamma=0.9), tmp_path).run()


def test_bad_config_names_valid_keys():
    with pytest.raises(ConfigError, match=r"unknown key 'num_step' \(did you mean 'num_steps'\?\)"):
        preset_config("paper", num_step=3)
    with pytest.raises(ConfigError, match="unknown preset 'papr'"):
        preset_config("papr")


def test_trunk_option_is_checked_and_trains_with_that_trunk(tmp_path):
    with pytest.raises(
        ConfigError, match=r"trunk must be one of conv2, .* \(did you mean 'conv3-pool2-conv3'\?\)"
    ):
        preset_config("paper", trunk="conv3-pol2-conv3")
    assert "trunk" not in tiny().to_dict()  # a study run's config.json is as it was
    trainer = Trainer(
        tiny("penalty-0.01", "10x10", trunk="conv3-pool2-conv3", mr_eval=False), tmp_path
    )
    assert trainer.model.trunk_name == "conv3-pool2-conv3"  # 10x10's study trunk: conv3-conv3
    assert trainer.run()["status"] == "done"
    (config,) = messages(tmp_path, "/run/config")
    assert config["config"]["trunk"] == "conv3-pool2-conv3"
    with pytest.raises(ValueError, match="for image observations; Taxi-v4 has flat ones"):
        Trainer(preset_config("paper", map="Taxi-v4", trunk="conv2"), tmp_path / "taxi")


def _train_cmd(out, steps, *sets):
    return [
        sys.executable,
        "-m",
        "iamx",
        "train",
        "--algo",
        "off-piam",
        "--map",
        "4x4",
        "--seed",
        "3",
        "--steps",
        str(steps),
        "--threads",
        "1",
        "--quiet",
        "--out",
        str(out),
        "--set",
        "num_steps=128",
        "--set",
        "num_minibatches=2",
        "--set",
        "update_epochs=2",
        "--set",
        "mr_steps=64",
        "--set",
        "checkpoint_interval=2",
        "--set",
        "mr_num_envs=2",
        *(a for s in sets for a in ("--set", s)),  # later --set wins
    ]


def _wait_for_update(out, update, timeout=240):
    def reached():
        p = read_progress(out)
        return p is not None and p.update >= update

    wait_for(reached, timeout, f"{out} to reach update {update}")


def test_stop_writes_the_checkpoint_of_the_update_it_stopped_at(tmp_path):
    cfg = tiny(total_steps=64 * 6)  # 6 updates of 64 steps, checkpoint_interval 10
    assert cfg.num_updates == 6 and cfg.checkpoint_interval > 6
    Trainer(cfg, tmp_path / "whole").run()
    trainer = Trainer(cfg, tmp_path / "stopped")
    result = trainer.run(stop=lambda: trainer.update >= 3)
    assert result["status"] == "stopped" and result["updates"] == 3
    assert load_checkpoint(tmp_path / "stopped" / "checkpoints" / "latest.pt")["update"] == 3
    assert len(messages(tmp_path / "stopped", "/update")) == 3
    assert Trainer(cfg, tmp_path / "stopped").run()["resumed_from"] == 3 * 64
    for topic in ("/episode/train", "/episode/mr", "/update"):
        assert messages(tmp_path / "stopped", topic) == messages(tmp_path / "whole", topic)


@pytest.mark.slow
def test_sigterm_stops_train_after_its_update_and_a_second_one_at_once(tmp_path):
    # A scheduler's preemption: with checkpoints every 1000 updates, only the graceful stop
    # can keep the updates trained so far.
    steps, every = 128 * 10, "checkpoint_interval=1000"
    subprocess.run(_train_cmd(tmp_path / "whole", steps, every), check=True, timeout=300)
    out = tmp_path / "preempted run"
    proc = subprocess.Popen(_train_cmd(out, steps, every), stdout=subprocess.PIPE, text=True)
    _wait_for_update(out, 2)
    proc.send_signal(signal.SIGTERM)
    stdout, _ = proc.communicate(timeout=120)
    assert proc.returncode == 128 + signal.SIGTERM, stdout
    reached = load_checkpoint(out / "checkpoints" / "latest.pt")["update"]
    assert 2 <= reached < 10 and len(messages(out, "/update")) == reached
    assert f"stopped by SIGTERM at step {reached * 128} (update {reached})" in stdout

    # Resumed, then SIGTERM twice: the second ends it at once, the checkpoint stays readable.
    proc = subprocess.Popen(_train_cmd(out, steps, every), stderr=subprocess.PIPE, text=True)
    _wait_for_update(out, reached + 1)
    proc.send_signal(signal.SIGTERM)
    for line in proc.stderr:
        if "stopping after the update in progress" in line:
            break
    proc.send_signal(signal.SIGTERM)
    proc.communicate(timeout=120)
    assert proc.returncode in (-signal.SIGTERM, 128 + signal.SIGTERM)  # or the update ended
    assert load_checkpoint(out / "checkpoints" / "latest.pt")["update"] >= reached

    subprocess.run(_train_cmd(out, steps, every), check=True, timeout=300)
    for topic in ("/episode/train", "/episode/mr", "/update"):
        assert messages(out, topic) == messages(tmp_path / "whole", topic), topic


@pytest.mark.slow
@pytest.mark.parametrize("kill_after_update", [3, 6])
def test_sigkill_then_resume_continues_without_gap_or_duplicate(tmp_path, kill_after_update):
    steps = 128 * 10
    subprocess.run(_train_cmd(tmp_path / "whole", steps), check=True, timeout=300)
    out = tmp_path / "killed run"
    proc = subprocess.Popen(_train_cmd(out, steps))
    _wait_for_update(out, kill_after_update)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert not (out / "checkpoints" / "final.pt").exists()
    partial = messages(out, "/update")
    assert kill_after_update <= len(partial) < 10
    done = subprocess.run(
        _train_cmd(out, steps), check=True, timeout=300, capture_output=True, text=True
    )
    assert "resumed from step" in done.stdout
    for topic in ("/episode/train", "/episode/mr", "/update"):
        assert messages(out, topic) == messages(tmp_path / "whole", topic), topic
    resumes = messages(out, "/run/resume")
    assert len(resumes) == 1 and resumes[0]["step"] % 256 == 0


def test_finished_run_without_checkpoints_is_not_retrained(tmp_path):
    # A fresh clone has a finished run's log and done.json, but no checkpoints (not in git).
    import shutil

    Trainer(tiny(), tmp_path).run()
    before = (tmp_path / "run.mcap").read_bytes()
    shutil.rmtree(tmp_path / "checkpoints")
    result = Trainer(tiny(), tmp_path).run()
    assert result["status"] == "already done" and result["global_step"] == 128
    assert (tmp_path / "run.mcap").read_bytes() == before


def test_channels_last_is_a_layout_only_and_resumes_exactly(tmp_path):
    assert "channels_last" not in tiny().to_dict()  # a study run's config.json is as it was
    cfg = tiny(map="10x10", total_steps=64 * 4, channels_last=True)
    trainer = Trainer(cfg, tmp_path / "whole")
    conv = trainer.model.policy_net.trunk.layers[0].weight
    assert conv.dim() == 4 and conv.is_contiguous(memory_format=torch.channels_last)
    assert not conv.is_contiguous()  # not the default layout: the option took effect
    trainer.run()
    # the same arithmetic summed in another order: the first update's metrics agree with the
    # default layout's to rounding (bit for bit is not asked: the order of the sums differs)
    Trainer(cfg.replace(channels_last=False), tmp_path / "nchw").run()
    first, nchw = (
        messages(tmp_path / "whole", "/update")[0],
        messages(tmp_path / "nchw", "/update")[0],
    )
    for key in ("policy_loss", "value_loss", "entropy", "approx_kl"):
        assert first[key] == pytest.approx(nchw[key], rel=1e-3, abs=1e-6), key
    # stopped after update 2 and resumed: exactly the uninterrupted run
    stopped = Trainer(cfg, tmp_path / "resumed")
    assert stopped.run(stop=lambda: stopped.update >= 2)["status"] == "stopped"
    assert Trainer(cfg, tmp_path / "resumed").run()["status"] == "done"
    for topic in ("/episode/train", "/episode/mr", "/update"):
        assert messages(tmp_path / "resumed", topic) == messages(tmp_path / "whole", topic)
    # its checkpoint resumes only under its own layout, as under its own thread count
    with pytest.raises(ValueError, match="channels_last"):
        Trainer(cfg.replace(channels_last=False), tmp_path / "resumed").load_state(
            load_checkpoint(tmp_path / "resumed" / "checkpoints" / "final.pt")
        )


def test_step_env_without_observe_leaves_the_normaliser_as_it_was(tmp_path):
    # Scripts that play a loaded policy (experiments/action_census.py) step with observe=False,
    # as `iamx eval` plays: the run's statistics stay its own however many games they play.
    trainer = Trainer(tiny(), tmp_path / "run")
    env = trainer.make_env(3, seed=0)
    obs, _ = env.reset()
    count, mean = trainer.normalizer.count, trainer.normalizer.mean.copy()
    for _ in range(5):
        actions = trainer.act(env, obs, mask_removed=False, deterministic=False)
        obs, _, done, info = trainer._step_env(env, actions, observe=False)
    assert trainer.normalizer.count == count and np.array_equal(trainer.normalizer.mean, mean)
    assert info["invalid"].shape == (3, 3) and done.shape == (3,)
    trainer._step_env(env, trainer.act(env, obs, mask_removed=False, deterministic=False))
    assert trainer.normalizer.count == count + 3  # the default: training's, every observation
