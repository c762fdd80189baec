"""sb3-contrib's MaskablePPO as an iamx learner (``algo = "sb3-maskable-ppo"``).

The reference row of every benchmark table: the field's standard masked PPO, trained on the same
games as iamx's variants and logged, checkpointed and evaluated the same way. What is iamx's and
what is sb3's:

- **iamx's**: the run folder, ``run.mcap`` with the same channels (/train/episode from every
  training game, /update per update, /mr/episode from the mask-removed evaluation), the
  checkpoints and resume, ``policy.pt``, the environment layer (`make_vec_env`: the same games,
  seeds, mask convention and autoreset) and iamx's observation normaliser, whose output is what
  the sb3 policy sees. `iamx eval --mask-removed` plays the policy's logits through iamx's
  sampling, masked or not, sampled or greedy, as for on-piam.
- **sb3's**: the policy (`MaskableActorCriticPolicy`, an MLP), the rollout (`collect_rollouts`,
  masks from the env's ``action_masks``), GAE and the update (`MaskablePPO.train`).

The grid's PPO settings map one to one where they mean the same: num_steps -> n_steps (per
game), minibatch_size -> batch_size, update_epochs -> n_epochs, gamma, gae_lambda, clip_coef ->
clip_range, clip_value -> clip_range_vf (clip_coef, or None), ent_coef, vf_coef, max_grad_norm,
norm_adv -> normalize_advantage, learning_rate with anneal_lr (linear to 0 over total_steps, as
iamx), mlp_hidden x mlp_layers -> net_arch for both networks (tanh, as iamx's MLP), Adam's eps
1e-8 (iamx's; sb3's default is 1e-5).

What differs (sb3's design, kept): one Adam over both networks and one gradient-norm clip over
all weights (iamx: one per network); observations are always flattened into the MLP (iamx
gives image observations a convolutional trunk, so arch and trunk do not apply); the rollout
continues across updates (reset_each_rollout is not read); the masked entropy and ratio are
sb3's over the joint action (iamx's ``ratio`` field is not read). A time limit ends an episode
as a termination, as in iamx (sb3 would bootstrap it): the games give no TimeLimit flag.

Needs ``pip install 'iamx[sb3]'`` (sb3-contrib, which brings stable-baselines3).
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from torch import nn

from iamx.envs.extras import require
from iamx.learn.config import TrainConfig
from iamx.learn.ppo import Trainer
from iamx.learn.reference import get_reference
from iamx.runlog import Channel, RunLogWriter

__all__ = ["MaskablePPOTrainer", "SB3Policy"]

# sb3's logger keys of `MaskablePPO.train` -> the /update fields (iamx.runlog.schemas); sb3 logs
# the entropy loss, -H, and its value clipping's statistics not at all
_STATS = {
    "train/policy_gradient_loss": "policy_loss",
    "train/value_loss": "value_loss",
    "train/entropy_loss": "entropy",
    "train/approx_kl": "approx_kl",
    "train/clip_fraction": "clip_frac",
    "train/explained_variance": "explained_variance",
}


class SB3Policy(nn.Module):
    """sb3's policy behind the two calls iamx's evaluation makes: ``logits`` (N, sum(nvec)) and
    ``value`` (N,), so that iamx plays it with its own sampling and masks."""

    shared = True  # one optimiser over every weight, as sb3 trains it

    def __init__(self, policy: nn.Module) -> None:
        super().__init__()
        self.policy = policy

    def logits(self, x: torch.Tensor) -> torch.Tensor:
        p = self.policy
        features = p.extract_features(x, p.pi_features_extractor)
        return p.action_net(p.mlp_extractor.forward_actor(features))

    def value(self, x: torch.Tensor) -> torch.Tensor:
        return self.policy.predict_values(x).reshape(-1)

    def parameter_groups(self) -> dict[str, list[nn.Parameter]]:
        return {"shared": list(self.parameters())}


@contextmanager
def _unchecked_distributions() -> Iterator[None]:
    """torch's distributions without their argument checks, restored after. sb3's masked
    distribution builds a `Categorical` per action component two to three times a step, and the
    checks (on by default, off under ``python -O``) cost about a third of a μRTS run's time;
    they only check, so every value and random draw is the same without them."""
    before = torch.distributions.Distribution._validate_args
    torch.distributions.Distribution.set_default_validate_args(False)
    try:
        yield
    finally:
        torch.distributions.Distribution.set_default_validate_args(before)


def _vec_env(trainer: MaskablePPOTrainer) -> Any:
    """iamx's training games as an sb3 VecEnv: each step is `Trainer._step_env` (the normaliser
    sees every observation), its ended episodes go to /train/episode, and sb3 sees the network
    input iamx's own policies see."""
    from stable_baselines3.common.vec_env.base_vec_env import VecEnv

    desc, n = trainer.desc, trainer.cfg.num_envs
    shape = trainer._net_shape
    if desc.discrete_action:
        action_space: gym.Space = gym.spaces.Discrete(int(desc.nvec[0]))
    else:
        action_space = gym.spaces.MultiDiscrete(np.asarray(desc.nvec, np.int64))

    class IamxVecEnv(VecEnv):
        def __init__(self) -> None:
            obs_space = gym.spaces.Box(-np.inf, np.inf, shape, np.float32)
            super().__init__(n, obs_space, action_space)
            self._actions: np.ndarray | None = None

        def reset(self) -> np.ndarray:
            obs, _ = trainer.env.reset()
            trainer._observe(obs)
            trainer.tracker.clear()
            trainer.next_obs = obs
            return trainer._net_input(obs).cpu().numpy()

        def step_async(self, actions: np.ndarray) -> None:
            self._actions = np.asarray(actions, np.int64).reshape(n, -1)

        def step_wait(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[dict]]:
            actions = torch.as_tensor(self._actions)
            obs, reward, done, info = trainer._step_env(trainer.env, actions)
            trainer.global_step += n
            for ep in trainer.tracker.add(reward, info["invalid"], done):
                trainer.log.write(
                    Channel.TRAIN_EPISODE,
                    {"step": trainer.global_step, "update": trainer.update + 1, **ep},
                )
                trainer.recent_returns.append(ep["r_episode"])
            trainer.next_obs = obs
            x = trainer._net_input(obs).cpu().numpy()
            return x, np.asarray(reward, np.float32), np.asarray(done, bool), [{}] * n

        def action_masks(self) -> np.ndarray:
            return np.asarray(trainer.env.action_masks(), bool)

        def env_method(self, name: str, *args: Any, indices: Any = None, **kw: Any) -> list:
            if name != "action_masks":
                raise AttributeError(f"iamx's games have no method {name!r} for sb3")
            return list(self.action_masks()[self._get_indices(indices)])

        def get_attr(self, name: str, indices: Any = None) -> list:
            count = len(self._get_indices(indices))
            if name == "action_masks":
                return [self.action_masks] * count
            if name == "render_mode":  # sb3 asks; iamx's training games do not render
                return [None] * count
            raise AttributeError(name)

        def set_attr(self, name: str, value: Any, indices: Any = None) -> None:
            raise AttributeError(f"iamx's games take no attribute {name!r} from sb3")

        def env_is_wrapped(self, wrapper_class: type, indices: Any = None) -> list[bool]:
            return [False] * len(self._get_indices(indices))

        def close(self) -> None:  # the trainer owns the games
            pass

    return IamxVecEnv()


class MaskablePPOTrainer(Trainer):
    """Trains one ``sb3-maskable-ppo`` run into `out_dir` (`Trainer`'s arguments; module
    docstring for what is sb3's)."""

    def __init__(
        self,
        config: TrainConfig,
        out_dir: str | Path,
        *,
        metadata: dict[str, Any] | None = None,
        progress: Callable[[int, int, float | None, float], None] | None = None,
    ) -> None:
        self._sb3 = require("sb3_contrib", "sb3", config.algo)
        # Trainer's setup (seeding, env, normaliser, loop state) is on-piam's, whose sampling
        # and evaluation this row shares; the variant row and the networks are then its own.
        super().__init__(
            config.replace(algo="on-piam"), out_dir, metadata=metadata, progress=progress
        )
        self.cfg = config
        self.variant = get_reference(config.algo)
        self.param_groups = self.model.parameter_groups()
        self.optimizers = {"sb3": self.sb3.policy.optimizer}
        self.log: RunLogWriter | None = None

    def _networks(self) -> SB3Policy:
        """sb3's MaskablePPO on iamx's games, with the grid's settings (module docstring)."""
        from stable_baselines3.common.callbacks import BaseCallback
        from stable_baselines3.common.logger import Logger

        cfg = self.cfg
        lr0 = cfg.learning_rate
        schedule: Any = (lambda remaining: lr0 * remaining) if cfg.anneal_lr else lr0
        self.sb3_env = _vec_env(self)
        self.sb3 = self._sb3.MaskablePPO(
            "MlpPolicy",
            self.sb3_env,
            learning_rate=schedule,
            n_steps=cfg.num_steps,
            batch_size=cfg.minibatch_size,
            n_epochs=cfg.update_epochs,
            gamma=cfg.gamma,
            gae_lambda=cfg.gae_lambda,
            clip_range=cfg.clip_coef,
            clip_range_vf=cfg.clip_coef if cfg.clip_value else None,
            normalize_advantage=cfg.norm_adv,
            ent_coef=self.ent_coef,
            vf_coef=cfg.vf_coef,
            max_grad_norm=cfg.max_grad_norm,
            policy_kwargs={
                "net_arch": {
                    "pi": [cfg.mlp_hidden] * cfg.mlp_layers,
                    "vf": [cfg.mlp_hidden] * cfg.mlp_layers,
                },
                "activation_fn": nn.Tanh,
                "optimizer_kwargs": {"eps": 1e-8},
            },
            seed=cfg.seed,
            device=cfg.device,
            verbose=0,
        )
        # values read after each update, none printed; Logger itself, since sb3's configure()
        # makes an empty SB3-<time> folder under the temp dir for every run
        self.sb3.set_logger(Logger(folder=None, output_formats=[]))
        # what sb3's learn() would set up: its episode statistics (iamx logs its own)
        self.sb3.ep_info_buffer, self.sb3.ep_success_buffer = deque(maxlen=100), deque(maxlen=100)

        class Quiet(BaseCallback):
            def _on_step(self) -> bool:
                return True

        self._callback = Quiet()
        self._callback.init_callback(self.sb3)
        return SB3Policy(self.sb3.policy)

    def _one_update(self, log: RunLogWriter) -> None:
        """One sb3 rollout of num_steps per game and one `MaskablePPO.train`, then iamx's MR
        evaluation and /update record."""
        cfg, sb3, n = self.cfg, self.sb3, self.cfg.num_envs
        t_start = time.perf_counter()
        self.log = log
        if self.next_obs is None:  # first update, or a resume (the games were not saved)
            sb3._last_obs = self.sb3_env.reset()
            sb3._last_episode_starts = np.ones(n, bool)
        sb3.num_timesteps = self.global_step
        with _unchecked_distributions():
            sb3.collect_rollouts(self.sb3_env, self._callback, sb3.rollout_buffer, cfg.num_steps)
        rollout_s = time.perf_counter() - t_start
        t_update = time.perf_counter()
        self.update += 1
        # iamx's schedule: lr0 * (1 - t/T), t counting this rollout's steps
        sb3._current_progress_remaining = max(0.0, 1.0 - self.global_step / cfg.total_steps)
        with _unchecked_distributions():
            sb3.train()
        lr = float(sb3.policy.optimizer.param_groups[0]["lr"])
        values = dict(sb3.logger.name_to_value)
        sb3.logger.dump()  # clears them
        stats = {ours: float(values[theirs]) for theirs, ours in _STATS.items()}
        stats["entropy"] = -stats["entropy"]
        update_s = time.perf_counter() - t_update
        self._finish_update(log, stats, lr, t_start, rollout_s, update_s)

    def state_dict(self) -> dict[str, Any]:
        """`Trainer.state_dict` and sb3's rollout state where the games are saved (μRTS): the
        last observation as sb3 saw it, normalised when it arrived (the MR evaluation moves the
        normaliser on before the checkpoint), and which games had just started an episode."""
        state = super().state_dict()
        if state["env"]:  # only saved games go on where they were; others restart with sb3
            state["sb3"] = {
                "last_obs": torch.from_numpy(np.asarray(self.sb3._last_obs)),
                "episode_starts": torch.from_numpy(np.asarray(self.sb3._last_episode_starts)),
            }
        return state

    def load_state(self, state: dict[str, Any], *, extending: bool = False) -> None:
        super().load_state(state, extending=extending)
        if self.next_obs is None:  # the games start again: sb3 starts from their reset
            return
        if "sb3" not in state:
            raise ValueError(
                f"the checkpoint in {self.out_dir} holds the games but not sb3's last "
                "observation (an earlier iamx wrote it), so it cannot resume exactly; delete "
                "the run folder to start afresh"
            )
        self.sb3._last_obs = state["sb3"]["last_obs"].numpy()
        self.sb3._last_episode_starts = state["sb3"]["episode_starts"].numpy()

    def _finish_update(
        self,
        log: RunLogWriter,
        stats: dict[str, float],
        lr: float,
        t_start: float,
        rollout_s: float,
        update_s: float,
    ) -> None:
        """The MR evaluation every mr_interval updates, the /update record and the progress."""
        cfg = self.cfg
        mr_s = 0.0
        if self.mr_enabled and self.update % cfg.mr_interval == 0:
            t_mr = time.perf_counter()
            for ep in self.evaluate(self.mr_env, cfg.mr_steps, mask_removed=True):
                log.write(
                    Channel.MR_EPISODE, {"step": self.global_step, "update": self.update, **ep}
                )
            mr_s = time.perf_counter() - t_mr
        sps = cfg.batch_size / (time.perf_counter() - t_start)
        record = {"step": self.global_step, "update": self.update, **stats, "lr": lr, "sps": sps}
        record |= {"rollout_s": rollout_s, "update_s": update_s, "mr_s": mr_s}
        log.write(Channel.UPDATE, {**record, "ent_coef": self.ent_coef})
        recent = float(np.mean(self.recent_returns)) if self.recent_returns else None
        self._write_progress(recent, sps)
        if self.progress is not None:
            self.progress(self.global_step, cfg.num_updates * cfg.batch_size, recent, sps)
