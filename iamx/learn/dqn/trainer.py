"""One value-based loop for every variant of `iamx.learn.dqn.variants`: Double DQN with action
branching, dueling heads, n-step returns, Huber loss, ε-greedy, a target network and a replay
buffer.

A run is what a PPO run is: a config in, a run folder out (run.mcap with the same channels,
config.json, checkpoints/, policy.pt, done.json). The folder, the loop over iterations with its
checkpoints, resume and final policy, the env plumbing and the masking-removed evaluation are
the PPO `Trainer`'s, inherited; this class supplies what a value-based iteration does, its
networks and its state. An iteration is ``num_envs * num_steps`` environment steps (the unit of
/update messages, checkpoints and MR evaluations, as a PPO update's rollout); inside it a
gradient step runs every ``dqn_train_freq`` environment steps once ``dqn_learning_starts``
steps are in the buffer, and the target network follows every ``dqn_target_update`` steps.

Per step: ε-greedy on the online network's Q-values (masked for masked variants), the games
step, the transition goes to the replay buffer (`iamx.learn.dqn.replay`). Per gradient step:
a minibatch with its n-step returns, the BDQ target (`targets.bdq_target`, masked or not as the
variant says), the Huber TD loss plus the floor term for dqn-mask-floor, one Adam step with the
gradient norm clipped at ``max_grad_norm``. The learning rate is constant (PPO's annealing is
a PPO field).

With μRTS's ``mask_mode = "full"`` a masked variant masks source first (`targets`, "Masks per
chosen source"): the behaviour, the greedy choice and the masked target pick a source over the
valid ones, then every other component over that source's own legal actions, which the replay
buffer keeps per source; the floor term and the validity network read the mask of the source
taken.
"""

from __future__ import annotations

import copy
import time
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from iamx.learn.checkpoint import rng_state
from iamx.learn.checkpoint import set_rng_state as restore_rng_state
from iamx.learn.config import TrainConfig
from iamx.learn.dqn.qnet import BranchingQNet, make_qnet
from iamx.learn.dqn.replay import REPLAY_DIR, ReplayBuffer
from iamx.learn.dqn.targets import (
    Condition,
    bdq_target,
    behaviour_entropy,
    conditioned_valid,
    effective_valid,
    epsilon_greedy,
    floor_loss,
    greedy_actions,
    padded_valid,
    q_values,
    td_loss,
    validity_loss,
)
from iamx.learn.dqn.variants import DQNVariant, get_dqn_variant
from iamx.learn.normalizer import ObsNormalizer
from iamx.learn.optim import adam, load_adam_state
from iamx.learn.padded import PaddedLayout
from iamx.learn.ppo import DONE, POLICY_FORMAT, Trainer
from iamx.runlog import Channel, RunLogWriter

__all__ = ["CHECKPOINT_FORMAT", "DQNTrainer", "replay_for"]

#: PPO's checkpoint container: the config inside says which family's state it holds.
CHECKPOINT_FORMAT = "iamx-checkpoint-v1"


def replay_for(
    cfg: TrainConfig, desc: Any, obs_dtype: np.dtype | type, folder: str | Path
) -> ReplayBuffer:
    """The replay buffer a run of `cfg` on the env `desc` (an `EnvDescription`) keeps in
    `folder`, nothing created yet: the grid reader sizes it with this before any run starts.
    A ValueError if `cfg` masks per chosen source (mask_mode "full") on an env that has no
    masks per source (only μRTS's games do)."""
    nvec = np.asarray(desc.nvec, np.int64)
    uses_mask = get_dqn_variant(cfg.algo).uses_mask
    by_source = uses_mask and cfg.mask_mode == "full"
    if by_source and desc.kind != "microrts":
        raise ValueError(
            f"mask_mode 'full': masks per chosen source unit are μRTS's, and {desc.source} has "
            "none; valid there: 'paper' (the env's own mask, as read)"
        )
    return ReplayBuffer(
        folder,
        capacity=cfg.dqn_buffer_size,
        # every transition added between two checkpoints (see replay.py, "Exact resume"),
        # and never more than the run adds
        slack=min(cfg.checkpoint_interval, cfg.num_updates) * cfg.batch_size,
        num_envs=cfg.num_envs,
        obs_shape=desc.obs_shape,
        obs_dtype=obs_dtype,
        mask_width=int(nvec.sum()) if uses_mask else 0,
        num_components=len(nvec),
        unit_rows=(int(nvec[0]), int(nvec[1:].sum())) if by_source else (0, 0),
    )


class DQNTrainer(Trainer):
    """Trains one value-based run into `out_dir`, resuming if a checkpoint is there (the
    arguments are `Trainer`'s)."""

    variant: DQNVariant  # type: ignore[assignment]
    # Not the study's protocol, so not its quirk: the MR evaluation leaves the normaliser alone,
    # and a run's training never depends on how it plays without its mask (what keeps
    # dqn-mask-elim's Q-values dqn-mask's on a normalised env such as μRTS).
    evaluation_observes = False

    def __init__(
        self,
        config: TrainConfig,
        out_dir: str | Path,
        *,
        metadata: dict[str, Any] | None = None,
        progress: Callable[[int, int, float | None, float], None] | None = None,
    ) -> None:
        # Not Trainer.__init__: its networks, optimisers and entropy are PPO's; the run's
        # setup before them (seeds, env, games, loop state) is the same.
        self._start_run(config, out_dir, get_dqn_variant(config.algo), metadata, progress)
        cfg, desc = self.cfg, self.desc
        self.model: BranchingQNet = self._qnet().to(self.device)
        self.target = copy.deepcopy(self.model)
        self.target.validity = None  # no target reads the mask's network: not kept, not copied
        self.target.requires_grad_(False)
        if cfg.channels_last:
            self.model = self.model.to(memory_format=torch.channels_last)
            self.target = self.target.to(memory_format=torch.channels_last)
        self.param_groups = {"q": self.model.q_parameters()}
        self.optimizers = {"q": adam(self.param_groups["q"], lr=cfg.learning_rate)}
        if self.model.validity is not None:
            # its own optimiser, out of the Q group's gradient clipping, so that the Q-values
            # train exactly as without it
            self.param_groups["validity"] = list(self.model.validity.parameters())
            self.optimizers["validity"] = adam(self.param_groups["validity"], lr=cfg.learning_rate)
        self.normalizer = ObsNormalizer(desc.obs_shape) if cfg.norm_obs else None
        self.layout = PaddedLayout(self.nvec, self.device)

        self.grad_steps = 0
        self.replay = replay_for(
            cfg, desc, self.env.single_observation_space.dtype, self.out_dir / REPLAY_DIR
        )
        #: masks per chosen source (mask_mode "full"; replay_for refused it off μRTS)
        self.by_source = self.replay.unit_shape[0] > 0
        if not (self.out_dir / DONE).exists():
            # refused while the run is being set up, before anything is written
            self.replay.check_fits()

    def _qnet(self) -> BranchingQNet:
        cfg, desc = self.cfg, self.desc
        return make_qnet(
            desc.obs_kind,
            desc.obs_shape,
            desc.nvec,
            dueling=cfg.dqn_dueling,
            arch=cfg.arch,
            trunk=cfg.trunk,
            mlp_hidden=cfg.mlp_hidden,
            mlp_layers=cfg.mlp_layers,
            validity=self.variant.learns_mask,
        )

    # ---- the schedule -----------------------------------------------------------------------
    def epsilon(self, step: int) -> float:
        """ε after `step` training steps: linear from dqn_eps_start to dqn_eps_end over the
        first dqn_eps_fraction of total_steps, then dqn_eps_end."""
        cfg = self.cfg
        span = cfg.dqn_eps_fraction * cfg.total_steps
        if span <= 0:
            return cfg.dqn_eps_end
        frac = max(0.0, 1.0 - step / span)
        return cfg.dqn_eps_end + (cfg.dqn_eps_start - cfg.dqn_eps_end) * frac

    # ---- the loop (Trainer.run drives it) -----------------------------------------------------
    def run(
        self, max_updates: int | None = None, *, stop: Callable[[], bool] | None = None
    ) -> dict[str, Any]:
        try:
            result = super().run(max_updates, stop=stop)
        finally:
            self.replay.flush()
        if result["status"] in ("done", "already done"):
            # the final policy is all a finished run needs; the buffer is the run's largest file
            self.replay.delete()
        return result

    def _q(
        self, net: nn.Module, x: torch.Tensor, valid: torch.Tensor | None, *, for_target: bool
    ) -> torch.Tensor:
        """Padded Q-values; the dueling mean over valid actions only where values are used
        (targets, the TD loss): it shifts a whole component, so no argmax depends on it."""
        adv, value = net(x)
        mean_over = self.cfg.dqn_dueling_mean if for_target else "all"
        return q_values(
            self.layout, adv, value, valid, mean_over=mean_over, agg=self.cfg.dqn_dueling_agg
        )

    def _one_update(self, log: RunLogWriter) -> None:
        cfg, variant = self.cfg, self.variant
        N, T = cfg.num_envs, cfg.num_steps
        t_start = time.perf_counter()
        if not self.replay.is_open:  # a fresh run (a resumed one reopened its files)
            self.replay.create()
        if self.next_obs is None:
            self.next_obs, _ = self.env.reset()
            self._observe(self.next_obs)
            self.tracker.clear()
        learn: dict[str, list[float]] = {"td_loss": [], "floor_loss": [], "q_mean": []}
        if variant.learns_mask:
            learn.update(validity_loss=[], validity_error=[])
        timers = {"update_s": 0.0, "sample_s": 0.0, "target_s": 0.0}
        entropy: float | None = None
        penalty = variant.penalty
        for _ in range(T):
            eps = self.epsilon(self.global_step)
            self._use_threads(N)
            masks, rows = self._read_masks(self.env) if variant.uses_mask else (None, None)
            valid = condition = None
            if variant.behaviour_masked:
                valid, condition = self._valid(masks, rows)
            with torch.no_grad():
                q = self._q(self.model, self._net_input(self.next_obs), None, for_target=False)
            actions = epsilon_greedy(self.layout, q, valid, eps, condition=condition)
            obs, reward, done, info = self._step_env(self.env, actions)
            invalid = info["invalid"]
            # the penalty shapes the training reward only; episode returns are logged before it
            train_reward = reward - penalty * invalid.sum(axis=1) if penalty else reward
            self.replay.add(
                self.next_obs, masks, actions.cpu().numpy(), train_reward, done, unit_rows=rows
            )
            before, self.global_step = self.global_step, self.global_step + N
            for ep in self.tracker.add(reward, invalid, done):
                log.write(
                    Channel.TRAIN_EPISODE,
                    {"step": self.global_step, "update": self.update + 1, **ep},
                )
                self.recent_returns.append(ep["r_episode"])
            self.next_obs = obs
            if self.global_step >= cfg.dqn_learning_starts and self.replay.can_sample(
                cfg.dqn_n_step
            ):
                due = self.global_step // cfg.dqn_train_freq - before // cfg.dqn_train_freq
                for _ in range(due * cfg.dqn_gradient_steps):
                    t0 = time.perf_counter()
                    # the diagnostics (entropy, greedy_invalid) once per iteration, on its
                    # first minibatch: computed at every step they cost a tenth of the update
                    stats = self._gradient_step(timers, diagnose=entropy is None)
                    timers["update_s"] += time.perf_counter() - t0
                    entropy = stats.pop("entropy", entropy)
                    for k, v in stats.items():
                        learn.setdefault(k, []).append(v)
            if self.global_step // cfg.dqn_target_update > before // cfg.dqn_target_update:
                self._update_target()
        loop_s = time.perf_counter() - t_start
        self.update += 1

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
        means = {k: float(np.mean(v)) if v else 0.0 for k, v in learn.items()}
        eps = self.epsilon(self.global_step)
        log.write(
            Channel.UPDATE,
            {
                "step": self.global_step,
                "update": self.update,
                # the /update fields every run has; a value-based learner has no policy
                # loss, KL or clipping of its own (0), and its value loss is the TD loss
                "policy_loss": 0.0,
                "value_loss": means["td_loss"],
                "entropy": entropy or 0.0,
                "approx_kl": 0.0,
                "clip_frac": 0.0,
                "lr": cfg.learning_rate,
                "sps": N * T / total_s,
                "rollout_s": loop_s - timers["update_s"],
                "update_s": timers["update_s"],
                "mr_s": mr_s,
                "sample_s": timers["sample_s"],
                "target_s": timers["target_s"],
                "epsilon": eps,
                "grad_steps": float(self.grad_steps),
                "replay_size": float(self.replay.size),
                **means,
            },
        )
        recent = float(np.mean(self.recent_returns)) if self.recent_returns else None
        self._write_progress(recent, N * T / total_s)
        if self.progress is not None:
            self.progress(
                self.global_step, cfg.num_updates * cfg.batch_size, recent, N * T / total_s
            )

    def _gradient_step(self, timers: dict[str, float], *, diagnose: bool) -> dict[str, float]:
        cfg, variant, layout = self.cfg, self.variant, self.layout
        self._use_threads(cfg.dqn_batch_size)
        t0 = time.perf_counter()
        b = self.replay.sample(cfg.dqn_batch_size, cfg.dqn_n_step, cfg.gamma)
        dev = self.device
        obs, next_obs = self._net_input(b["obs"]), self._net_input(b["next_obs"])
        valid = next_valid = None
        condition_next: Condition | None = None
        if b["mask"] is not None:
            mask = torch.as_tensor(b["mask"], device=dev)
            next_mask = torch.as_tensor(b["next_mask"], device=dev)
            next_valid = padded_valid(layout, next_mask)
            if not self.by_source:
                valid = padded_valid(layout, mask)
            else:
                # the loss reads the mask of the source taken; the target, that of the source
                # the online network picks in s'
                valid = self._stored_valid(mask, b["slot"], b["action"][:, 0])

                def condition_next(source: torch.Tensor) -> torch.Tensor:
                    return self._stored_valid(next_mask, b["next_slot"], source.cpu().numpy())

        actions = torch.as_tensor(b["action"], device=dev)
        t1 = time.perf_counter()
        returns = torch.as_tensor(b["returns"], device=dev)
        y = self.td_target(
            next_obs,
            next_valid,
            returns,
            torch.as_tensor(b["discount"], device=dev),
            condition_next,
        )
        t2 = time.perf_counter()
        timers["sample_s"] += t1 - t0
        timers["target_s"] += t2 - t1
        q = self._q(self.model, obs, valid, for_target=True)
        loss = td = td_loss(q, actions, y)
        fl = torch.zeros(())
        if variant.floor:
            fl = floor_loss(q, valid, layout.real, cfg.dqn_margin)
            loss = loss + cfg.dqn_floor_coef * fl
        vl = ve = None
        if variant.learns_mask:
            # a network of its own: this loss reaches nothing of the Q-network's
            vl, ve = validity_loss(layout, self.model.validity_logits(obs), valid)
            loss = loss + vl
        for opt in self.optimizers.values():
            opt.zero_grad(set_to_none=True)
        loss.backward()
        nn.utils.clip_grad_norm_(self.param_groups["q"], cfg.max_grad_norm)
        for opt in self.optimizers.values():
            opt.step()
        self.grad_steps += 1
        with torch.no_grad():
            stats = {
                "td_loss": td.item(),
                "floor_loss": fl.item(),
                "q_mean": q.gather(-1, actions.unsqueeze(-1)).mean().item(),
            }
            if vl is not None and ve is not None:
                stats["validity_loss"] = vl.item()
                stats["validity_error"] = ve.item()
            if valid is not None and diagnose:
                # how often the mask-removed argmax breaks the mask: what greedy MR evaluation
                # plays (dqn-mask-elim: over its predicted valid actions)
                chosen = greedy_actions(layout, q, self._mr_valid(obs))
                judged = valid
                if self.by_source:  # the mask of the source it chose
                    judged = self._stored_valid(mask, b["slot"], chosen[:, 0].cpu().numpy())
                allowed = effective_valid(layout, judged, q.shape[0])
                ok = allowed.gather(-1, chosen.unsqueeze(-1)).squeeze(-1).all(dim=-1)
                stats["greedy_invalid"] = 1.0 - ok.float().mean().item()
            if diagnose:
                eps = self.epsilon(self.global_step)
                stats["entropy"] = behaviour_entropy(layout, valid, eps).item()
        return stats

    def td_target(
        self,
        next_obs: torch.Tensor,
        next_valid: torch.Tensor | None,
        returns: torch.Tensor,
        discount: torch.Tensor,
        condition_next: Condition | None = None,
    ) -> torch.Tensor:
        """(B,) targets: the online network picks each component's next action (over the
        valid ones of s' if the variant's target is masked, source first with
        `condition_next`), the target network values it."""
        with torch.no_grad():
            q_next = self._q(self.model, next_obs, next_valid, for_target=True)
            q_next_target = self._q(self.target, next_obs, next_valid, for_target=True)
        if not self.variant.target_masked:
            return bdq_target(self.layout, returns, discount, q_next, q_next_target, None)
        return bdq_target(
            self.layout, returns, discount, q_next, q_next_target, next_valid, condition_next
        )

    # ---- masks --------------------------------------------------------------------------------
    def _read_masks(self, env: Any) -> tuple[np.ndarray, np.ndarray | None]:
        """The env's flat masks (N, sum(nvec)) and, masking per source, every source's own
        legal actions (N, nvec[0], sum(nvec[1:])); else None."""
        if self.by_source:
            return env.masks_and_unit_rows()
        return env.action_masks(), None

    def _valid(
        self, masks: np.ndarray, rows: np.ndarray | None
    ) -> tuple[torch.Tensor, Condition | None]:
        """Padded valid actions of the env's current states and, masking per source, the
        `Condition` that narrows them to a chosen source's."""
        dev = self.device
        flat = torch.as_tensor(masks, device=dev)
        valid = padded_valid(self.layout, flat)
        if rows is None:
            return valid, None
        per_source = torch.as_tensor(rows, device=dev)
        games = torch.arange(len(flat), device=dev)

        def condition(source: torch.Tensor) -> torch.Tensor:
            return conditioned_valid(self.layout, flat, per_source[games, source])

        return valid, condition

    def _stored_valid(self, mask: torch.Tensor, slots: np.ndarray, sources: Any) -> torch.Tensor:
        """Padded valid actions of stored states (their flat masks `mask`, slots `slots`)
        narrowed to the given sources' own legal actions."""
        rows = self.replay.unit_rows(slots, np.asarray(sources))
        return conditioned_valid(self.layout, mask, torch.as_tensor(rows, device=self.device))

    def _update_target(self) -> None:
        """Hard copy (dqn_tau 1) or Polyak averaging θ' <- τθ + (1 - τ)θ'."""
        tau = self.cfg.dqn_tau
        with torch.no_grad():
            for p_t, p in zip(self.target.parameters(), self.model.q_parameters(), strict=True):
                if tau >= 1.0:
                    p_t.copy_(p)
                else:
                    p_t.lerp_(p, tau)

    # ---- the compute floor (`iamx bench train`) ----------------------------------------------
    def compute_floor(self, repeats: int = 1) -> float:
        """Seconds of one iteration's bare passes, the least any implementation of this update
        computes: per gradient step (``num_envs * num_steps / dqn_train_freq *
        dqn_gradient_steps`` of them), the online and target networks forward on a minibatch
        of random next observations without gradient (Double DQN's target needs both), then
        the online network forward, backward on a trivial loss, clipped and stepped. No
        replay buffer, no masks, no Huber loss, no gathering."""
        cfg = self.cfg
        self._use_threads(cfg.dqn_batch_size)
        shape = (cfg.dqn_batch_size, *self._net_shape)
        obs = torch.randn(shape, device=self.device)
        next_obs = torch.randn(shape, device=self.device)
        if cfg.channels_last and obs.dim() == 4:
            obs = obs.contiguous(memory_format=torch.channels_last)
            next_obs = next_obs.contiguous(memory_format=torch.channels_last)
        opt, params = self.optimizers["q"], self.param_groups["q"]
        steps = cfg.batch_size // cfg.dqn_train_freq * cfg.dqn_gradient_steps
        best = float("inf")
        for _ in range(repeats):
            start = time.perf_counter()
            for _ in range(steps):
                with torch.no_grad():
                    self.model(next_obs)
                    self.target(next_obs)
                adv, value = self.model(obs)
                loss = adv.square().mean() + (value.square().mean() if value is not None else 0)
                opt.zero_grad(set_to_none=True)
                loss.backward()
                nn.utils.clip_grad_norm_(params, cfg.max_grad_norm)
                opt.step()
            best = min(best, time.perf_counter() - start)
        return best

    # ---- playing a trained policy -----------------------------------------------------------
    def act(
        self, env: Any, obs: np.ndarray, *, mask_removed: bool, deterministic: bool
    ) -> torch.Tensor:
        """Actions (N, K) of the trained Q-function without learning: greedy (`deterministic`)
        = the argmax of Q, sampled = ε-greedy at the final ε (dqn_eps_end); over valid actions
        if the variant's greedy choice is masked and the mask is not removed, else over all."""
        masked = self.variant.greedy_masked and not mask_removed
        valid = condition = None
        if masked:
            valid, condition = self._valid(*self._read_masks(env))
        with torch.no_grad():
            x = self._net_input(obs)
            q = self._q(self.model, x, None, for_target=False)
            if mask_removed:
                valid = self._mr_valid(x)
            if deterministic:
                return greedy_actions(self.layout, q, valid, condition)
            return epsilon_greedy(self.layout, q, valid, self.cfg.dqn_eps_end, condition=condition)

    def _mr_valid(self, x: torch.Tensor) -> torch.Tensor | None:
        """What a mask-removed choice ranges over, padded: the actions dqn-mask-elim's validity
        head predicts valid (logit > 0), or None (all actions) for every other variant."""
        if not self.variant.learns_mask:
            return None
        return padded_valid(self.layout, self.model.validity_logits(x) > 0)

    # ---- checkpoints and the policy file ------------------------------------------------------
    def _value_keys(self) -> set[str]:
        return set()  # the Q-network is the policy: policy.pt holds all of it

    def state_dict(self) -> dict[str, Any]:
        self.replay.flush()
        return {
            "format": CHECKPOINT_FORMAT,
            "config": self.cfg.to_dict(),
            "global_step": self.global_step,
            "update": self.update,
            "grad_steps": self.grad_steps,
            "model": self.model.state_dict(),
            "target": self.target.state_dict(),
            "optimizers": {k: o.state_dict() for k, o in self.optimizers.items()},
            "normalizer": self.normalizer.state_dict() if self.normalizer else None,
            "rng": rng_state(),
            "env": {k: torch.from_numpy(v) for k, v in self.env.get_state().items()},
            "tracker": self.tracker.state_dict(),
            "next_obs": None if self.next_obs is None else torch.from_numpy(self.next_obs),
            "recent_returns": list(self.recent_returns),
            "replay": self.replay.state_dict(),
        }

    def load_state(self, state: dict[str, Any], *, extending: bool = False) -> None:
        """Continue from a checkpoint of this run: its networks, optimiser, RNG and games, and
        its replay files cut back to the checkpoint's fill."""
        if state.get("format") != CHECKPOINT_FORMAT:
            raise ValueError("not an iamx checkpoint (format field missing or unknown)")
        if "replay" not in state:
            raise ValueError(f"{self.out_dir}: a checkpoint of a PPO run, not a value-based one")
        self._check_same_config(state["config"], extending)
        replay = state["replay"]
        if extending and not (self.out_dir / REPLAY_DIR).exists():
            raise ValueError(
                f"{self.out_dir}: a finished value-based run keeps no replay buffer, so it "
                "cannot be extended exactly; train the longer run into another --out"
            )
        if replay["slots"] != self.replay.slots:
            raise ValueError(
                f"{self.out_dir}: its replay files hold {replay['slots']} slots, this config "
                f"{self.replay.slots}; use another --out"
            )
        self.replay.reopen(int(replay["added"]))
        self.global_step = int(state["global_step"])
        self.update = int(state["update"])
        self.grad_steps = int(state["grad_steps"])
        self.model.load_state_dict(state["model"])
        self.target.load_state_dict(state["target"])
        for k, o in self.optimizers.items():
            load_adam_state(o, state["optimizers"][k])
        if self.normalizer is not None:
            self.normalizer.load_state_dict(state["normalizer"])
        self.tracker.load_state_dict(state["tracker"])
        self.next_obs = None if state["next_obs"] is None else state["next_obs"].numpy()
        if state["env"]:
            self.env.set_state({k: v.numpy() for k, v in state["env"].items()})
        else:  # a gymnasium env's games were not saved: they restart, so their last stored
            # transitions end there (no stored state follows them)
            self.next_obs = None
            self.tracker.clear()
            self.replay.end_episodes()
        self.recent_returns = deque(state["recent_returns"], maxlen=10)
        restore_rng_state(state["rng"])

    def _check_same_config(self, saved_dict: dict[str, Any], extending: bool) -> None:
        saved = TrainConfig.from_dict(saved_dict)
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

    def policy_state(self) -> dict[str, Any]:
        """policy.pt: the online Q-network and the normaliser (no target, optimiser, buffer)."""
        return {
            "format": POLICY_FORMAT,
            "config": self.cfg.to_dict(),
            "global_step": self.global_step,
            "update": self.update,
            "model": self.model.state_dict(),
            "normalizer": self.normalizer.state_dict() if self.normalizer else None,
        }
