"""One PPO loop for every variant, with masking-removed evaluation.

The variant is data (`iamx.learn.variants.Variant`): which policy samples, which log-prob is
stored, which enters the ratio, which entropy is the bonus, the penalty. Nothing below branches
on a variant's name. Read top to bottom: setup, rollout, GAE, update, MR evaluation, logging and
checkpoints.

Shapes (N games, T = num_steps, B = N*T, K = 8 components, A = sum(nvec)):
observations reach the networks as float32 (N, 27, H, W) (normalised (H, W, 27), then an axis
move); masks (N, A) bool; actions (N, K) int64; stored log-probs (K, B).
"""

from __future__ import annotations

import json
import math
import os
import random
import sys
import time
from collections import deque
from collections.abc import Callable, Generator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from iamx.envs.description import EnvDescription, resolve_env
from iamx.envs.masked import make_vec_env
from iamx.envs.vector import MiningVecEnv, step_info
from iamx.learn.checkpoint import (
    FINAL,
    LATEST,
    load_checkpoint,
    rng_state,
    save_checkpoint,
)
from iamx.learn.checkpoint import set_rng_state as restore_rng_state
from iamx.learn.config import MACHINE_FIELDS, TrainConfig, config_changes
from iamx.learn.distributions import MaskForm, joint_valid_mass, valid_mass
from iamx.learn.gae import GAEResult, compute_gae
from iamx.learn.losses import policy_loss, value_loss
from iamx.learn.mlp import MLPActorCritic
from iamx.learn.networks import ActorCritic, PolicyNet, make_networks
from iamx.learn.normalizer import ObsNormalizer
from iamx.learn.optim import adam, load_adam_state
from iamx.learn.padded import (
    LOG_PAPER_SCALE,
    PaddedLayout,
    gumbel_sample,
    padded_log_probs,
    take,
)
from iamx.learn.variants import (
    PolicyKind,
    Variant,
    get_variant,
    networks_for,
    policy_terms,
    sample_actions,
)
from iamx.runlog import Channel, RunLogWriter
from iamx.runlog.progress import PROGRESS_FILE

#: Entropy coefficient for environments the study gives none for (CleanRL's PPO default).
DEFAULT_ENT_COEF = 0.01

#: Forward passes on fewer samples than this run single-threaded (see `Trainer._use_threads`).
SMALL_BATCH = 32

RUN_LOG = "run.mcap"
CHECKPOINTS = "checkpoints"
DONE = "done.json"  # written last: the run is finished
CONFIG = "config.json"  # the run's TrainConfig (a sweep writes it first; train writes it if not)
#: The final policy, committed with the log: the policy network and the observation normaliser
#: only (no value network, optimisers or game state), so that a clone can play every finished
#: run (`iamx eval`) while checkpoints stay out of git.
POLICY = "policy.pt"
POLICY_FORMAT = "iamx-policy-v1"


@dataclass
class EpisodeTracker:
    """Per-game running episode statistics: return before any penalty, length, and the invalid
    actions: `a_invalid` (actions the env's mask marked invalid) and, where the env has its own
    counters (μRTS: null, busy, owner), each of those too."""

    num_envs: int
    names: tuple[str, ...] = ("a_null", "a_busy", "a_owner")
    """The env's own counters, the columns of its `info["invalid"]`; () for an env without."""
    ret: np.ndarray = field(init=False)
    length: np.ndarray = field(init=False)
    invalid: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        self.clear()

    @property
    def _columns(self) -> int:
        return max(1, len(self.names))

    def clear(self) -> None:
        self.ret = np.zeros(self.num_envs, np.float64)
        self.length = np.zeros(self.num_envs, np.int64)
        self.invalid = np.zeros((self.num_envs, self._columns), np.int64)

    def add(self, reward: np.ndarray, invalid: np.ndarray, done: np.ndarray) -> list[dict]:
        """Accumulate one step; return the finished episodes (and restart their games).
        `invalid` (N, columns): the env's counters, or (N, 1) invalid actions."""
        self.ret += reward
        self.length += 1
        self.invalid += invalid
        finished = []
        for e in np.flatnonzero(done):
            counts = [int(v) for v in self.invalid[e]]
            episode = {"r_episode": float(self.ret[e]), "length": int(self.length[e])}
            episode.update(zip(self.names, counts, strict=False))
            # μRTS: each invalid action is counted in exactly one of its three counters
            episode["a_invalid"] = sum(counts)
            finished.append(episode)
            self.ret[e], self.length[e], self.invalid[e] = 0.0, 0, 0
        return finished

    def state_dict(self) -> dict[str, Any]:
        return {
            "ret": self.ret.tolist(),
            "length": self.length.tolist(),
            "invalid": self.invalid.tolist(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.ret = np.asarray(state["ret"], np.float64)
        self.length = np.asarray(state["length"], np.int64)
        self.invalid = np.asarray(state["invalid"], np.int64).reshape(self.num_envs, self._columns)


#: What the rollout's sampler returns: actions (N, K) int64 and stored log-probs (K, N).
SampledStep = tuple[torch.Tensor, torch.Tensor]


class ActingSampler:
    """The rollout's sampler: `variants.sample_actions` for one variant and mask form with
    the batch-1 overhead cut (about half the calls, no bookkeeping of empty rows), the same
    arithmetic op for op and the same draws, so the same actions and stored log-probs bit for
    bit (tests/learn/test_rollout.py). The mask is applied in the flat layout, written into a
    padded buffer made once, and gathered once; the Gumbel noise is made in place; a rollout
    counts its empty rows from its stored masks afterwards (`empty_rows`). Forms other than
    the two a config may name fall back to `sample_actions`."""

    FORMS = (MaskForm.ACTION_PAPER, MaskForm.LOGIT)

    def __init__(self, variant: Variant, nvec: np.ndarray, form: str, device: torch.device):
        self.variant, self.nvec, self.form = variant, nvec, MaskForm(form)
        self.layout = PaddedLayout(nvec, device)
        self.behaviour = PolicyKind.MASKED if variant.sample_masked else PolicyKind.UNMASKED
        self.kinds = {self.behaviour, variant.stored_logprob}
        self._buffers: dict[tuple[Any, ...], torch.Tensor] = {}

    def __call__(self, logits: torch.Tensor, mask: torch.Tensor | None) -> SampledStep:
        """Actions (N, K) and stored log-probs (K, N); call in inference mode."""
        if self.form not in self.FORMS:
            sample = sample_actions(self.variant, logits, self.nvec, mask, form=self.form)
            return sample.actions, sample.logprob
        layout = self.layout
        fmin = torch.finfo(logits.dtype).min
        log_p = {}
        for kind in self.kinds:
            padded = self._padded(kind, logits)
            flat = padded[:, : layout.total]  # written in place: its pad column stays set
            if kind is PolicyKind.UNMASKED:
                flat.copy_(logits)
            elif self.form is MaskForm.ACTION_PAPER:  # padded_log_probs's x + (1 - m) log 1e-38
                torch.add(logits, torch.where(mask, 0.0, LOG_PAPER_SCALE), out=flat)
            else:  # LOGIT: invalid entries at the dtype's minimum
                flat.copy_(logits.masked_fill(~mask, fmin))
            x = padded.index_select(1, layout._flat_index).view(-1, *layout.index.shape)
            log_p[kind] = torch.log_softmax(x, dim=-1)
        behaviour = log_p[self.behaviour]
        # gumbel_sample's draws and arithmetic, in place; x + -g is x - g, bit for bit
        noise = torch.rand(behaviour.shape, device=behaviour.device, dtype=behaviour.dtype)
        noise.clamp_min_(torch.finfo(noise.dtype).tiny).log_().neg_().log_()
        actions = torch.argmax(behaviour - noise, dim=-1)
        return actions, take(log_p[self.variant.stored_logprob], actions)

    def _padded(self, kind: PolicyKind, logits: torch.Tensor) -> torch.Tensor:
        """The (N, total + 1) buffer a kind's logits are padded in, made once per shape with
        its pad column set (the dtype's minimum; -inf for LOGIT's masked kind): a step
        writes only the logits, and what it gathers from it is a new tensor."""
        key = (kind, logits.shape[0], logits.dtype, logits.device)
        padded = self._buffers.get(key)
        if padded is None:
            padded = torch.empty(
                (logits.shape[0], self.layout.total + 1), dtype=logits.dtype, device=logits.device
            )
            masked_logit = kind is not PolicyKind.UNMASKED and self.form is MaskForm.LOGIT
            padded[:, -1] = float("-inf") if masked_logit else torch.finfo(logits.dtype).min
            self._buffers[key] = padded
        return padded

    def empty_rows(self, masks: torch.Tensor) -> int:
        """States of a rollout's masks (..., sum(nvec)) with at least one all-False component
        row: what the rollout logs as empty_mask_rows."""
        rows = self.layout.gather(masks.reshape(-1, self.layout.total), False)
        return int((~rows.any(-1)).any(-1).sum())


class Trainer:
    """Trains one run into `out_dir` (run.mcap, checkpoints/), resuming if a checkpoint is there.

    `metadata` is recorded with the config in the log (command line, versions, git revision...).
    `progress` is called after every update with (global step, total steps, recent mean return).
    """

    def __init__(
        self,
        config: TrainConfig,
        out_dir: str | Path,
        *,
        metadata: dict[str, Any] | None = None,
        progress: Callable[[int, int, float | None, float], None] | None = None,
    ) -> None:
        self.variant: Variant
        self._start_run(config, out_dir, get_variant(config.algo), metadata, progress)
        cfg, desc = self.cfg, self.desc
        per_game = -(-cfg.mr_steps // cfg.mr_num_envs)
        if self.mr_enabled and desc.max_episode_steps and per_game < desc.max_episode_steps:
            # not an error (an env's episodes may end earlier), but on μRTS none would finish
            print(
                f"iamx: warning: MR evaluation plays {per_game} steps per game, fewer than the "
                f"{desc.max_episode_steps}-step episode limit of {desc.name}: episodes that "
                "run to the limit are never logged (raise mr_steps or lower mr_num_envs)",
                file=sys.stderr,
            )
        if cfg.ent_coef is not None:
            self.ent_coef = cfg.ent_coef
        elif desc.kind == "microrts":
            self.ent_coef = self.variant.ent_coef(desc.map_hw)  # the study's per-map value
        else:
            self.ent_coef = DEFAULT_ENT_COEF

        # -- networks and optimisers (separate Adam per network in the study) ----------------
        self.model = self._networks().to(self.device)
        if cfg.channels_last:  # a layout only, for the convolutions' sake (TrainConfig's doc)
            self.model = self.model.to(memory_format=torch.channels_last)
        groups = self.model.parameter_groups()
        self.optimizers = {
            name: adam(params, lr=cfg.learning_rate, eps=1e-8) for name, params in groups.items()
        }
        self.param_groups = groups
        self.normalizer = ObsNormalizer(desc.obs_shape) if cfg.norm_obs else None
        self.layout = PaddedLayout(self.nvec, self.device)
        self.sampler = ActingSampler(self.variant, self.nvec, cfg.mask_form, self.device)

        self._buffers: dict[str, torch.Tensor | None] | None = None  # see _rollout_buffers
        self._lean: Callable[[torch.Tensor], torch.Tensor] | None = None  # see policy_logits
        #: Compute each step's value while acting, as iamx did before 2026-12-23 (the committed
        #: runs): the same data and losses, values differing in their last bits. For tests.
        self.act_with_value = False

    def _start_run(
        self,
        config: TrainConfig,
        out_dir: str | Path,
        variant: Any,
        metadata: dict[str, Any] | None,
        progress: Callable[[int, int, float | None, float], None] | None,
    ) -> None:
        """What every learner family sets up first, in this order (the order fixes the RNG
        streams): the run's identity, threads and device, the seeds, the environment and its
        games, and the loop's state. `variant` is the row of the family's variant table."""
        self.cfg = cfg = config
        self.out_dir = Path(out_dir)
        self.metadata = metadata or {}
        self.progress = progress
        self._resumed_from: int | None = None  # the checkpoint's step once train() resumes one
        self.variant = variant
        if cfg.torch_threads > 0:
            torch.set_num_threads(cfg.torch_threads)
        # The paper mask form leaves invalid probabilities ~1e-38: subnormal floats, whose
        # arithmetic is ~100x slower on x86 CPUs and made the update's backward 1.6x slower.
        # Flushing them to zero changes no normal-range value (anything added to 1e-38 in float32
        # rounds away anyway).
        torch.set_flush_denormal(True)
        self.device = torch.device(cfg.device)
        if self.device.type == "cuda" and not torch.cuda.is_available():
            raise ValueError("device 'cuda' requested, but torch sees no CUDA device here")

        # -- seeding: all randomness is the behaviour's draws and the minibatch indices ----
        random.seed(cfg.seed)
        np.random.seed(cfg.seed)
        torch.manual_seed(cfg.seed)

        # -- the environment, resolved once: everything below reads this description --------
        self.desc: EnvDescription = self.describe(cfg.map)
        self.mr_enabled = cfg.mr_eval and self.variant.mr_eval
        # training games and the (separate) masking-removed evaluation's; distinct seeds for
        # envs with randomness of their own (μRTS has none)
        self.env = self.make_env(cfg.num_envs, seed=cfg.seed)
        self.mr_env = (
            self.make_env(cfg.mr_num_envs, seed=cfg.seed + 1_000_003) if self.mr_enabled else None
        )
        desc = self.desc
        self.nvec = np.asarray(desc.nvec, np.int64)
        self.hw = desc.map_hw
        self.global_step = 0
        self.update = 0
        self.tracker = EpisodeTracker(cfg.num_envs, desc.invalid_names)
        self.next_obs: np.ndarray | None = None
        self.recent_returns: deque[float] = deque(maxlen=10)

    def describe(self, source: str) -> EnvDescription:
        """`source` resolved with this run's env settings (kwargs, mask source, thresholds)."""
        cfg = self.cfg
        return resolve_env(
            source,
            kwargs=cfg.env_kwargs,
            mask_source=None if cfg.mask_source == "auto" else cfg.mask_source,
            solve_threshold=cfg.solve_threshold,
            first_threshold=cfg.first_threshold,
        )

    def make_env(
        self,
        num_envs: int,
        *,
        seed: int | None = None,
        desc: EnvDescription | None = None,
        **kwargs: Any,
    ) -> Any:
        """`num_envs` games of this run's environment (or of `desc`, one `describe` gave, to
        play the run's policy elsewhere), SAME_STEP autoreset."""
        desc = self.desc if desc is None else desc
        if desc.kind == "microrts":
            kwargs.setdefault("mask_mode", self.cfg.mask_mode)
        return make_vec_env(
            desc, num_envs, seed=seed, vectorization=self.cfg.vectorization, **kwargs
        )

    def _networks(self) -> ActorCritic:
        """μRTS: the study's networks; other images: the same convolutional family on their
        channels; flat observations: an MLP."""
        cfg, desc = self.cfg, self.desc
        if desc.kind == "microrts":
            return networks_for(self.variant, desc.map_hw, cfg.arch, cfg.trunk)
        if desc.obs_kind == "image":
            h, w, c = desc.obs_shape
            arch = self.variant.paper_arch if cfg.arch in ("paper", "shared") else cfg.arch
            return make_networks(
                (h, w),
                arch,
                shared=cfg.arch == "shared",
                trunk=cfg.trunk,
                in_channels=c,
                nvec=desc.nvec,
            )
        if cfg.trunk is not None:
            raise ValueError(
                f"trunk {cfg.trunk!r} is a convolutional trunk, for image observations; "
                f"{desc.name} has flat ones (an MLP: mlp_hidden, mlp_layers)"
            )
        return MLPActorCritic(
            desc.obs_shape[0],
            desc.nvec,
            hidden=(cfg.mlp_hidden,) * cfg.mlp_layers,
            shared=cfg.arch == "shared",
        )

    @property
    def env_record(self) -> dict[str, Any]:
        """The resolved environment as plain data, logged with the config (the report reads
        its name and thresholds)."""
        d = self.desc
        return {
            "name": d.name,
            "kind": d.kind,
            "source": d.source,
            "nvec": list(d.nvec),
            "obs_kind": d.obs_kind,
            "obs_shape": list(d.obs_shape),
            "mask_source": d.mask_source,
            "invalid_names": list(d.invalid_names),
            "solve_threshold": d.solve_threshold,
            "first_threshold": d.first_threshold,
            "max_episode_steps": d.max_episode_steps,
        }

    # ---- observation handling -------------------------------------------------------------
    @property
    def _net_shape(self) -> tuple[int, ...]:
        """One observation as the networks take it: (C, H, W) images, (D,) flat."""
        shape = self.desc.obs_shape
        return (shape[-1], *shape[:-1]) if self.desc.obs_kind == "image" else shape

    evaluation_observes = True
    """Whether the MR evaluation during training updates the normaliser: the study's PPO does, so
    its runs do; a value-based run does not (`DQNTrainer`)."""

    def _observe(self, raw: np.ndarray) -> None:
        """Every observation the games return updates the normaliser first (as in the study)."""
        if self.normalizer is not None:
            self.normalizer.update(raw)

    def _net_input(self, raw: np.ndarray) -> torch.Tensor:
        image = self.desc.obs_kind == "image"
        if image and self.normalizer is not None and np.ndim(raw) == 4:
            # normalised straight into the networks' layout, in one compiled pass
            x = self.normalizer.normalize_channels_first(raw)
            return torch.as_tensor(x, device=self.device)
        x = self.normalizer.normalize(raw) if self.normalizer is not None else raw
        if image:  # (N, H, W, C) -> (N, C, H, W): an axis move
            x = np.ascontiguousarray(np.moveaxis(x, -1, 1))
        return torch.as_tensor(x, dtype=torch.float32, device=self.device)

    def _step_env(
        self, env: MiningVecEnv, actions: torch.Tensor, *, observe: bool = True
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """One step of every game; its observations update the normaliser unless `observe` is
        False (`iamx eval` and the scripts that play a loaded policy keep its statistics: many
        games would otherwise move them)."""
        obs, reward, terminated, truncated, info = env.step(actions.cpu().numpy())
        done = terminated | truncated  # the study treats the time limit as terminal
        # gymnasium's SAME_STEP layout keeps an ended game's step info in final_info
        info = {**info, "invalid": step_info(info, "invalid")}
        if not observe:
            return obs, reward, done, info
        if done.any():
            last = obs.copy()
            last[done] = np.stack(info["final_obs"][done])
            self._observe(last)  # the terminal observation...
            self._observe(obs[done])  # ...then the reset one
        else:
            self._observe(obs)
        return obs, reward, done, info

    # ---- the loop ---------------------------------------------------------------------------
    def run(
        self, max_updates: int | None = None, *, stop: Callable[[], bool] | None = None
    ) -> dict[str, Any]:
        """Train to `total_steps` (or continue a checkpointed run); returns a short summary.

        `max_updates` stops after that many updates of this call, and `stop` (asked after each
        update) as soon as it returns True: either way the checkpoint is written at the update
        reached, so that stopping loses nothing; the run is not finished ("stopped")."""
        return drive(self.run_steps(max_updates, stop=stop), self.policy_logits)

    def run_steps(
        self, max_updates: int | None = None, *, stop: Callable[[], bool] | None = None
    ) -> Generator[torch.Tensor, torch.Tensor, dict[str, Any]]:
        """`run` as a generator that leaves the rollout's policy forward to its caller: it
        yields each rollout step's network input (N, *net shape) and is sent the policy's logits
        (N, sum(nvec)) for it; it returns `run`'s summary. `run` answers with this run's own
        network; a lockstep group (iamx/runner/lockstep.py) answers several runs with one
        batched forward. Everything else (sampling, games, update, logs, checkpoints) happens
        inside, as when the run trains alone."""
        cfg = self.cfg
        ckpt_dir = self.out_dir / CHECKPOINTS
        self.out_dir.mkdir(parents=True, exist_ok=True)
        log_config = {"config": cfg.to_dict(), "env": self.env_record, **self.metadata}
        self._resumed_from = None
        extended_from = None
        if (self.out_dir / DONE).exists():
            done_info = json.loads((self.out_dir / DONE).read_text())
            extended_from = self._check_finished_run(int(done_info["global_step"]))
            if extended_from is None:
                if not (self.out_dir / POLICY).exists() and (ckpt_dir / FINAL).exists():
                    # finished by an iamx that kept no policy file: make it from the checkpoint
                    self.load_state(load_checkpoint(ckpt_dir / FINAL))
                    self._save_policy()
                return {
                    "status": "already done",
                    "global_step": int(done_info["global_step"]),
                    "updates": int(done_info["updates"]),
                    "policy": (self.out_dir / POLICY).exists(),
                }
        if not (self.out_dir / CONFIG).exists():
            _write_json_atomic(self.out_dir / CONFIG, cfg.to_dict())
        if (ckpt_dir / LATEST).exists():
            self.load_state(load_checkpoint(ckpt_dir / LATEST), extending=extended_from is not None)
            self._resumed_from = self.global_step
            log = RunLogWriter.resume(
                self.out_dir / RUN_LOG, step=self.global_step, update=self.update, config=log_config
            )
            if extended_from is not None:
                (self.out_dir / DONE).unlink()
                _write_json_atomic(self.out_dir / CONFIG, cfg.to_dict())
        else:
            log = RunLogWriter(self.out_dir / RUN_LOG, config=log_config, overwrite=True)
        last = cfg.num_updates if max_updates is None else self.update + max_updates
        saved = (ckpt_dir / LATEST).exists()  # does the checkpoint hold self.update's state?
        with log:
            while self.update < min(last, cfg.num_updates):
                yield from self._update_steps(log)
                saved = self.update >= cfg.num_updates or self.update % cfg.checkpoint_interval == 0
                if saved:
                    save_checkpoint(ckpt_dir / LATEST, self.state_dict())
                if stop is not None and stop():
                    break
            if self.update < cfg.num_updates:
                if not saved:
                    save_checkpoint(ckpt_dir / LATEST, self.state_dict())
                return {
                    "status": "stopped",
                    "global_step": self.global_step,
                    "updates": self.update,
                    "resumed_from": self._resumed_from,
                }
            save_checkpoint(ckpt_dir / FINAL, self.state_dict())
        self._save_policy()
        _write_json_atomic(
            self.out_dir / DONE, {"global_step": self.global_step, "updates": self.update}
        )
        return {
            "status": "done",
            "global_step": self.global_step,
            "updates": self.update,
            "resumed_from": self._resumed_from,
            "extended_from": extended_from,
        }

    def _check_finished_run(self, done_step: int) -> int | None:
        """A finished run asked to train again: None if its config is this one (nothing to do),
        its last step if only a larger `total_steps` differs (the run is extended from its
        final checkpoint), else a ValueError naming the differing fields, as a sweep refuses."""
        saved = self._saved_config()
        if saved is None:
            return None  # a run from before config.json was kept: trust done.json
        diff = config_changes(saved, self.cfg, ignore=MACHINE_FIELDS)
        if not diff:
            return None
        old_total = saved.get("total_steps")
        if set(diff) == {"total_steps"} and isinstance(old_total, int):
            if self.cfg.num_updates * self.cfg.batch_size <= done_step:
                return None  # already trained at least as far as asked
            if not (self.out_dir / CHECKPOINTS / LATEST).exists():
                raise ValueError(
                    f"{self.out_dir}: a finished run of {old_total:,} steps; extending it to "
                    f"{self.cfg.total_steps:,} needs its checkpoint ({CHECKPOINTS}/{LATEST}), "
                    "which is not on this machine (checkpoints stay out of git). Use another --out."
                )
            return done_step
        shown = ", ".join(f"{k}: {a!r} -> {b!r}" for k, (a, b) in diff.items())
        raise ValueError(
            f"{self.out_dir}: a finished run trained with another config ({shown}); nothing was "
            "changed. Use another --out (only a larger total_steps can extend a finished run)."
        )

    def _saved_config(self) -> dict[str, Any] | None:
        try:
            saved = json.loads((self.out_dir / CONFIG).read_text())
        except FileNotFoundError:
            return None
        except ValueError:
            raise ValueError(f"{self.out_dir / CONFIG}: not a JSON object") from None
        if not isinstance(saved, dict):
            raise ValueError(f"{self.out_dir / CONFIG}: not a JSON object")
        return saved

    def policy_state(self) -> dict[str, Any]:
        """The final policy as data: config, step, the policy network's weights (every weight
        for a shared trunk) and the normaliser."""
        model = {k: v for k, v in self.model.state_dict().items() if k not in self._value_keys()}
        return {
            "format": POLICY_FORMAT,
            "config": self.cfg.to_dict(),
            "global_step": self.global_step,
            "update": self.update,
            "model": model,
            "normalizer": self.normalizer.state_dict() if self.normalizer else None,
        }

    def _value_keys(self) -> set[str]:
        """Names of the value network's own weights (none for a shared trunk)."""
        value = {id(p) for p in self.param_groups.get("value", [])}
        return {name for name, p in self.model.named_parameters() if id(p) in value}

    def _save_policy(self) -> None:
        save_checkpoint(self.out_dir / POLICY, self.policy_state())

    def _one_update(self, log: RunLogWriter) -> None:
        """One update (rollout, GAE, PPO epochs, MR evaluation, its log record), acting with
        this run's own network."""
        drive(self._ppo_update_steps(log), self.policy_logits)

    def _update_steps(self, log: RunLogWriter) -> Generator[torch.Tensor, torch.Tensor, None]:
        """One update as `run_steps` drives it. A learner that replaces the whole update
        (overriding `_one_update`, as the value-based one does) acts on its own: nothing is
        yielded for it."""
        if type(self)._one_update is not Trainer._one_update:
            self._one_update(log)
            return
        yield from self._ppo_update_steps(log)

    def policy_logits(self, x: torch.Tensor) -> torch.Tensor:
        """The policy's logits for a rollout step's network input, as the rollout acts: no
        autograd bookkeeping at all (inference mode), the value network not run, and the
        study's networks called layer by layer (`lean_logits`)."""
        if self._lean is None:
            self._lean = lean_logits(self.model)
        with torch.inference_mode():
            return self._lean(x)

    def _rollout_buffers(self) -> dict[str, torch.Tensor | None]:
        """The rollout's buffers, allocated once per run (every rollout writes every row, so
        nothing needs clearing): ~22 MB of observations per 10x10 `paper` rollout."""
        if self._buffers is None:
            cfg, dev = self.cfg, self.device
            T, N, K = cfg.num_steps, cfg.num_envs, len(self.nvec)
            self._buffers = {
                "obs": torch.empty((T, N, *self._net_shape), dtype=torch.float32, device=dev),
                "act": torch.empty((T, N, K), dtype=torch.int64, device=dev),
                "logp": torch.empty((T, K, N), dtype=torch.float32, device=dev),
                "mask": (
                    torch.empty((T, N, int(self.nvec.sum())), dtype=torch.bool, device=dev)
                    if self.variant.uses_mask
                    else None
                ),
                "val": torch.empty((T, N), dtype=torch.float32, device=dev),
                "rew": torch.empty((T, N), dtype=torch.float32, device=dev),
                "done": torch.empty((T, N), dtype=torch.float32, device=dev),
            }
        return self._buffers

    def _rollout_values(self, obs_buf: torch.Tensor, last_x: torch.Tensor) -> torch.Tensor:
        """V of every rollout observation and of the one after the cut, (T*N + N,), in
        minibatch-sized forwards after the rollout: GAE needs them only then, and one batched
        pass costs a fraction of T forwards of one game. The same values as the per-step
        forwards up to float rounding (the convolutions sum in another order at another batch
        size)."""
        flat = torch.cat([obs_buf.reshape(-1, *obs_buf.shape[2:]), last_x])
        if self.cfg.channels_last and flat.dim() == 4:
            flat = flat.contiguous(memory_format=torch.channels_last)
        chunk = max(self.cfg.minibatch_size, 1)
        self._use_threads(chunk)
        with torch.no_grad():  # not inference mode: the update's value loss reads them
            return torch.cat(
                [self.model.value(flat[i : i + chunk]) for i in range(0, len(flat), chunk)]
            )

    def _ppo_update_steps(self, log: RunLogWriter) -> Generator[torch.Tensor, torch.Tensor, None]:
        cfg, variant = self.cfg, self.variant
        N, T = cfg.num_envs, cfg.num_steps
        t_start = time.perf_counter()

        # ---- rollout ------------------------------------------------------------------------
        self._use_threads(N)
        if cfg.reset_each_rollout or self.next_obs is None:
            # The study resets at every rollout: the previous rollout's unfinished tail is not
            # an episode and is dropped from the logs.
            self.next_obs, _ = self.env.reset()
            self._observe(self.next_obs)
            self.tracker.clear()
        bufs = self._rollout_buffers()
        obs_buf, act_buf, logp_buf, mask_buf = bufs["obs"], bufs["act"], bufs["logp"], bufs["mask"]
        val_buf, rew_buf, done_buf = bufs["val"], bufs["rew"], bufs["done"]
        # A shared trunk gives the value for the price of its head: it keeps it while acting.
        # Separate networks act with the policy alone; the values come after the rollout.
        act_value = self.act_with_value or self.model.shared
        penalty = variant.penalty
        for t in range(T):
            x = self._net_input(self.next_obs)
            masks = (
                torch.as_tensor(self.env.action_masks(), device=self.device)
                if variant.uses_mask
                else None
            )  # penalty/none never look at a mask
            if act_value:
                with torch.no_grad():
                    logits, value = self.model(x)
                val_buf[t] = value
            else:
                logits = yield x
            with torch.inference_mode():
                actions, logprob = self.sampler(logits, masks)
                obs_buf[t], act_buf[t], logp_buf[t] = x, actions, logprob
                if mask_buf is not None:
                    mask_buf[t] = masks
            obs, reward, done, info = self._step_env(self.env, actions)
            self.global_step += N
            invalid = info["invalid"]
            # The penalty shapes the training reward only; episode returns are logged before it.
            train_reward = reward - penalty * invalid.sum(axis=1) if penalty else reward
            rew_buf[t] = torch.as_tensor(train_reward, device=self.device)
            done_buf[t] = torch.as_tensor(done, device=self.device)
            for ep in self.tracker.add(reward, invalid, done):
                log.write(
                    Channel.TRAIN_EPISODE,
                    {"step": self.global_step, "update": self.update + 1, **ep},
                )
                self.recent_returns.append(ep["r_episode"])
            self.next_obs = obs
        last_x = self._net_input(self.next_obs)
        if act_value:
            with torch.no_grad():
                last_value = self.model.value(last_x)
        else:
            values = self._rollout_values(obs_buf, last_x)
            val_buf.copy_(values[: T * N].view(T, N))
            last_value = values[T * N :]
        empty_rows = self.sampler.empty_rows(mask_buf) if mask_buf is not None else 0
        rollout_s = time.perf_counter() - t_start

        # ---- GAE (bootstrap only at the rollout cut) ---------------------------------------
        gae = compute_gae(rew_buf, val_buf, done_buf, last_value, cfg.gamma, cfg.gae_lambda)

        # ---- PPO update -----------------------------------------------------------------------
        t_update = time.perf_counter()
        self._use_threads(cfg.minibatch_size)
        self.update += 1
        # lr = lr0 * max(0, 1 - t/T), t = steps so far including this rollout: the last update
        # overshoots T and runs at lr 0 (the study's schedule).
        lr = cfg.learning_rate * max(0.0, 1.0 - self.global_step / cfg.total_steps)
        if not cfg.anneal_lr:
            lr = cfg.learning_rate
        for opt in self.optimizers.values():
            for group in opt.param_groups:
                group["lr"] = lr
        stats = self._ppo_epochs(obs_buf, act_buf, logp_buf, mask_buf, val_buf, gae)
        update_s = time.perf_counter() - t_update

        # ---- masking-removed evaluation ------------------------------------------------------
        mr_s = 0.0
        if self.mr_enabled and self.update % cfg.mr_interval == 0:
            t_mr = time.perf_counter()
            self._use_threads(self.mr_env.num_envs)
            for ep in self.evaluate(self.mr_env, cfg.mr_steps, mask_removed=True):
                log.write(
                    Channel.MR_EPISODE, {"step": self.global_step, "update": self.update, **ep}
                )
            mr_s = time.perf_counter() - t_mr

        total_s = time.perf_counter() - t_start
        log.write(
            Channel.UPDATE,
            {
                "step": self.global_step,
                "update": self.update,
                **stats,
                "lr": lr,
                "sps": N * T / total_s,
                "rollout_s": rollout_s,
                "update_s": update_s,
                "mr_s": mr_s,
                "empty_mask_rows": empty_rows,
                "ent_coef": self.ent_coef,
            },
        )
        recent = float(np.mean(self.recent_returns)) if self.recent_returns else None
        self._write_progress(recent, N * T / total_s)
        if self.progress is not None:
            self.progress(
                self.global_step, cfg.num_updates * cfg.batch_size, recent, N * T / total_s
            )

    def _use_threads(self, batch: int) -> None:
        """torch threads for a phase whose forward passes see `batch` samples: one below
        SMALL_BATCH, where a second thread costs more in synchronisation than it saves
        (10x10, paper, 2 threads: rollout 1.95 s with both, 1.56 s with one), else all."""
        if self.cfg.torch_threads > 1:
            torch.set_num_threads(1 if batch < SMALL_BATCH else self.cfg.torch_threads)

    def _write_progress(self, recent: float | None, sps: float) -> None:
        """`progress.json` beside the log, replaced atomically after each update, so a sweep
        can show every run's progress without reading its log."""
        progress = {
            "step": self.global_step,
            "update": self.update,
            "total_steps": self.cfg.num_updates * self.cfg.batch_size,
            "recent_return": recent,
            "sps": sps,
            "resumed_from": self._resumed_from,
        }
        tmp = self.out_dir / f"{PROGRESS_FILE}.tmp"
        tmp.write_text(json.dumps(progress))
        os.replace(tmp, self.out_dir / PROGRESS_FILE)

    def _ppo_epochs(
        self,
        obs_buf: torch.Tensor,
        act_buf: torch.Tensor,
        logp_buf: torch.Tensor,
        mask_buf: torch.Tensor | None,
        val_buf: torch.Tensor,
        gae: GAEResult,
    ) -> dict[str, float]:
        cfg, variant = self.cfg, self.variant
        B, mb = cfg.batch_size, cfg.minibatch_size
        b_obs = obs_buf.reshape(B, *obs_buf.shape[2:])
        if cfg.channels_last and b_obs.dim() == 4:  # minibatches index it and keep its layout
            b_obs = b_obs.contiguous(memory_format=torch.channels_last)
        K = len(self.nvec)
        b_act = act_buf.reshape(B, K)
        b_logp = logp_buf.permute(1, 0, 2).reshape(K, B)  # (T, K, N) -> (K, T*N), t-major
        b_mask = mask_buf.reshape(B, -1) if mask_buf is not None else None
        b_val = val_buf.reshape(B)
        b_ret = gae.returns.reshape(B)
        b_adv = gae.advantages.reshape(B)
        if cfg.norm_adv:  # over the whole batch, Bessel-corrected std
            b_adv = (b_adv - b_adv.mean()) / (b_adv.std() + 1e-10)
        shared = "shared" in self.optimizers
        stats: dict[str, float] = {}
        if b_mask is not None:  # before any step: the policy that collected the rollout
            stats.update(self._valid_mass(b_obs, b_mask, mb))
        clipfracs: list[float] = []
        for _epoch in range(cfg.update_epochs):
            perm = torch.as_tensor(np.random.permutation(B), device=self.device)
            for start in range(0, B, mb):
                idx = perm[start : start + mb]
                logits, new_value = self.model(b_obs[idx])
                terms = policy_terms(
                    variant,
                    logits,
                    self.nvec,
                    b_act[idx],
                    b_logp[:, idx],
                    b_mask[idx] if b_mask is not None else None,
                    form=cfg.mask_form,
                    ratio_mode=cfg.ratio,
                    check=False,
                )
                pl = policy_loss(terms, b_adv[idx], cfg.clip_coef, self.ent_coef)
                vl = value_loss(
                    new_value, b_val[idx], b_ret[idx], cfg.clip_coef if cfg.clip_value else None
                )
                if shared:
                    self._step("shared", pl.loss + cfg.vf_coef * vl)
                else:
                    # policy step, then the value network's own step on the same minibatch
                    self._step("policy", pl.loss)
                    self._step("value", vl)
                clipfracs.append(pl.clipfrac.item())
        with torch.no_grad():
            explained = 1 - float(torch.var(b_ret - b_val) / (torch.var(b_ret) + 1e-12))
        return {
            "policy_loss": pl.pg_loss.item(),
            "value_loss": vl.item(),
            "entropy": pl.entropy.item(),
            "approx_kl": pl.approx_kl.item(),
            "clip_frac": float(np.mean(clipfracs)),
            "explained_variance": explained,
            **stats,
        }

    def _valid_mass(
        self, b_obs: torch.Tensor, b_mask: torch.Tensor, chunk: int
    ) -> dict[str, float]:
        """How much of the rollout policy's *unmasked* distribution lies on valid actions
        (`distributions.valid_mass`, Theorem 1's I(s)), over the batch:

        - ``valid_mass``: the mean of I_k(s) over the non-empty component rows;
        - ``valid_mass_joint``: the mean over states of the product of their non-empty rows'
          I_k(s): the probability that an unmasked action is valid in every component, which
          is what MR evaluation plays (an action is invalid if any component is);
        - ``valid_mass_c{k}`` (MultiDiscrete only): the mean of component k's I_k(s).

        A mean over components can hide the one that fails: co-iam on 10x10 logs a mean of
        0.84 and a joint of 0.32. (All are over the rollout's states; MR plays the states its
        unmasked actions reach, where co-iam's unit choice was invalid in 200 of 200 steps.)
        Forward passes only: no RNG is drawn, so training is unchanged by it."""
        sizes = list(self.nvec)
        sums, rows = torch.zeros(len(sizes), dtype=torch.float64), torch.zeros(len(sizes))
        joint, states = 0.0, 0
        with torch.no_grad():
            for start in range(0, b_obs.shape[0], chunk):
                mask = b_mask[start : start + chunk]
                mass = valid_mass(self.model.logits(b_obs[start : start + chunk]), sizes, mask)
                nonempty = torch.stack([m.any(-1) for m in torch.split(mask, sizes, -1)])
                sums += torch.where(nonempty, mass, 0).sum(-1).double().cpu()
                rows += nonempty.sum(-1).cpu()
                counted = nonempty.any(0)  # a state with every row empty has nothing to say
                joint += float(joint_valid_mass(mass, nonempty)[counted].sum())
                states += int(counted.sum())
        if not states:
            return {}
        out = {
            "valid_mass": float(sums.sum() / rows.sum()),
            "valid_mass_joint": joint / states,
        }
        if len(sizes) > 1:
            out |= {
                f"valid_mass_c{k}": float(sums[k] / rows[k]) for k in range(len(sizes)) if rows[k]
            }
        return out

    def _step(self, group: str, loss: torch.Tensor) -> None:
        opt = self.optimizers[group]
        opt.zero_grad(set_to_none=True)
        loss.backward()
        nn.utils.clip_grad_norm_(self.param_groups[group], self.cfg.max_grad_norm)
        opt.step()

    # ---- evaluation ----------------------------------------------------------------------------
    def evaluate(
        self, env: MiningVecEnv, steps: int, *, mask_removed: bool, deterministic: bool = False
    ) -> list[dict[str, Any]]:
        """Play `steps` environment steps (split over env's games) from a fresh reset, without
        learning; return the completed episodes. With `mask_removed` the unmasked policy π
        samples; otherwise the variant's behaviour policy. Observations update the shared
        normaliser if `evaluation_observes` (PPO's runs, as in the study)."""
        obs, _ = env.reset()
        observe = self.evaluation_observes
        if observe:
            self._observe(obs)
        tracker = EpisodeTracker(env.num_envs, self.desc.invalid_names)
        episodes: list[dict[str, Any]] = []
        for _ in range(math.ceil(steps / env.num_envs)):
            actions = self.act(env, obs, mask_removed=mask_removed, deterministic=deterministic)
            obs, reward, done, info = self._step_env(env, actions, observe=observe)
            episodes += tracker.add(reward, info["invalid"], done)
        return episodes

    def act(
        self, env: MiningVecEnv, obs: np.ndarray, *, mask_removed: bool, deterministic: bool
    ) -> torch.Tensor:
        """Actions (N, 8) of the trained policy without learning: the unmasked π if
        `mask_removed` (or the variant never samples masked), else the masked π^ϖ."""
        log_p = self.log_probs(env, obs, mask_removed=mask_removed)
        with torch.no_grad():
            return log_p.argmax(dim=-1) if deterministic else gumbel_sample(log_p)

    def log_probs(self, env: MiningVecEnv, obs: np.ndarray, *, mask_removed: bool) -> torch.Tensor:
        """Per-component log-probabilities (N, 8, max dim) of the policy `act` plays from."""
        use_mask = self.variant.sample_masked and not mask_removed
        with torch.no_grad():
            logits = self.model.logits(self._net_input(obs))
            masks = torch.as_tensor(env.action_masks(), device=self.device) if use_mask else None
            return padded_log_probs(self.layout, logits, masks, self.cfg.mask_form)[0]

    # ---- checkpoints ---------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        return {
            "format": "iamx-checkpoint-v1",
            "config": self.cfg.to_dict(),
            "global_step": self.global_step,
            "update": self.update,
            "model": self.model.state_dict(),
            "optimizers": {k: o.state_dict() for k, o in self.optimizers.items()},
            "normalizer": self.normalizer.state_dict() if self.normalizer else None,
            "rng": rng_state(),
            # gymnasium envs cannot save their games: {} (a resumed run resets them)
            "env": {k: torch.from_numpy(v) for k, v in self.env.get_state().items()},
            "tracker": self.tracker.state_dict(),
            "next_obs": None if self.next_obs is None else torch.from_numpy(self.next_obs),
            "recent_returns": list(self.recent_returns),
        }

    def load_state(self, state: dict[str, Any], *, extending: bool = False) -> None:
        """Continue from a checkpoint made with this config (or, `extending`, with this config
        but a smaller total_steps: the LR schedule is then this config's from here on)."""
        if state.get("format") != "iamx-checkpoint-v1":
            raise ValueError("not an iamx checkpoint (format field missing or unknown)")
        saved = TrainConfig.from_dict(state["config"])
        if extending:
            saved = saved.replace(total_steps=self.cfg.total_steps)
        if saved != self.cfg:
            diff = {
                k: (v, getattr(self.cfg, k))
                for k, v in saved.to_dict().items()
                if getattr(self.cfg, k) != v
            }
            raise ValueError(
                f"the checkpoint in {self.out_dir} was made with another config; differing "
                f"fields (checkpoint, now): {diff}. Use another --out, or delete the run."
            )
        self.global_step = int(state["global_step"])
        self.update = int(state["update"])
        self.model.load_state_dict(state["model"])
        for k, o in self.optimizers.items():
            load_adam_state(o, state["optimizers"][k])
        if self.normalizer is not None:
            self.normalizer.load_state_dict(state["normalizer"])
        self.tracker.load_state_dict(state["tracker"])
        self.next_obs = None if state["next_obs"] is None else state["next_obs"].numpy()
        if state["env"]:
            self.env.set_state({k: v.numpy() for k, v in state["env"].items()})
        else:  # the games were not saved: the next rollout resets them, dropping open episodes
            self.next_obs = None
            self.tracker.clear()
        self.recent_returns = deque(state["recent_returns"], maxlen=10)
        restore_rng_state(state["rng"])


def lean_logits(model: nn.Module) -> Callable[[torch.Tensor], torch.Tensor]:
    """`model.logits` as the rollout calls it at one game: for the study's networks (a
    `PolicyNet`) each layer's own torch function on the layer's own weights, read at every call
    (so every optimiser step and load is seen), the same ops on the same tensors as the
    modules' forward and so the same logits bit for bit, without `nn.Module.__call__`'s
    per-layer overhead or the trunk's input check (the rollout's input has the right shape by
    construction). At one game, in CPU time (2026-12-23, one thread): 0.155 ms a forward
    against 0.237 ms through the modules on 10x10, 0.371 against 0.476 ms on 24x24 (medians of
    5 x 2048 forwards). Other networks: `model.logits`."""
    net = getattr(model, "policy_net", None)
    if not isinstance(net, PolicyNet):
        return model.logits
    layers: list[Callable[[torch.Tensor], torch.Tensor]] = []
    for m in (*net.trunk.layers, None, *net.head):  # None: the trunk's flatten
        if m is None:
            layers.append(lambda x: x.reshape(x.shape[0], -1))
        elif isinstance(m, nn.Conv2d):
            layers.append(lambda x, m=m: m._conv_forward(x, m.weight, m.bias))
        elif isinstance(m, nn.Linear):
            layers.append(lambda x, m=m: nn.functional.linear(x, m.weight, m.bias))
        elif isinstance(m, nn.ReLU):
            layers.append(nn.functional.relu)
        elif isinstance(m, nn.MaxPool2d):
            layers.append(m.forward)  # one call; pooling by 1 is an Identity, skipped
        elif not isinstance(m, nn.Identity):
            return model.logits  # a layer this does not know: the modules themselves

    def logits(x: torch.Tensor) -> torch.Tensor:
        for layer in layers:
            x = layer(x)
        return x

    return logits


def drive(
    steps: Generator[torch.Tensor, torch.Tensor, Any],
    policy: Callable[[torch.Tensor], torch.Tensor],
) -> Any:
    """Run a generator of `Trainer.run_steps`'s kind to its end, answering each network input
    it yields with `policy`'s logits; return what it returns."""
    try:
        x = next(steps)
        while True:
            x = steps.send(policy(x))
    except StopIteration as end:
        return end.value


def _write_json_atomic(path: Path, data: dict[str, Any]) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data))
    os.replace(tmp, path)
