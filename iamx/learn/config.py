"""Training configuration: plain data, one frozen dataclass, and the named presets.

`paper` is the study's protocol exactly, quirks included; change it only by adding a
preset or an option. Every field has a docstring; `TrainConfig.from_dict` rejects unknown keys
with the list of valid ones and a close match.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
from dataclasses import dataclass
from typing import Any


class ConfigError(ValueError):
    """A configuration key or value that is not accepted; the message says what would be."""


@dataclass(frozen=True)
class TrainConfig:
    """One training run: algorithm, map, seed and the PPO protocol."""

    algo: str = "on-piam"
    """Variant: on-piam, off-piam, co-iam, penalty-R (any R >= 0, e.g. penalty-0.01), none; or a
    value-based one (iamx.learn.dqn): dqn-mask, dqn-mask-select, dqn-mask-floor, dqn-mask-elim,
    dqn-penalty-R, dqn-none."""
    map: str = "4x4"
    """The environment (`--map` or `--env`): a study map name (4x4, 10x10, 16x16, 24x24), the
    path of a μRTS XML map, a registered gymnasium id ("Taxi-v4") or "module:EnvId" (the module
    is imported first, so that it registers its env). Resolved once at the start of a run into
    an `iamx.envs.description.EnvDescription`."""
    seed: int = 1
    """Seeds python `random`, numpy and torch (the game itself is deterministic)."""
    total_steps: int = 1_000_000
    """T: training environment steps. Updates run while t < T, so the last one overshoots."""
    preset: str = "paper"
    """The preset these values came from (recorded; the values themselves are what count)."""

    # -- rollout ---------------------------------------------------------------------------------
    num_envs: int = 1
    """Games stepped together in a rollout (the study: 1)."""
    num_steps: int = 2048
    """Steps per game per rollout; the batch is num_envs * num_steps."""
    reset_each_rollout: bool = True
    """Reset the games at the start of every rollout (the study: yes; its 48-step tail of each
    rollout is then not an episode and is dropped from the logs)."""
    mask_mode: str = "paper"
    """Environment mask: paper (the study's), exact or full (docs/game.md, Masks)."""
    mask_form: str = "action-paper"
    """How a mask is applied: action-paper (probabilities x 1e-38, renormalised: the study) or
    logit (invalid logits to the dtype's minimum)."""

    # -- PPO -------------------------------------------------------------------------------------
    update_epochs: int = 10
    num_minibatches: int = 8
    gamma: float = 0.99
    gae_lambda: float = 0.97
    clip_coef: float = 0.2
    """Policy ratio clip and value clip."""
    learning_rate: float = 3e-4
    anneal_lr: bool = True
    """lr = learning_rate * max(0, 1 - t/T), t = training steps before the update."""
    max_grad_norm: float = 0.5
    """Gradient-norm clip, per network."""
    norm_adv: bool = True
    """Normalise advantages over the whole batch (Bessel-corrected std, eps 1e-10)."""
    ent_coef: float | None = None
    """Entropy bonus; None takes the variant's per-map value of the study."""
    vf_coef: float = 0.5
    """Only for a shared network, where both losses share one optimiser step."""
    ratio: str = "component"
    """component: ratio and entropy per action component, averaged (the study); joint: ratio of
    the joint probability and summed entropy."""
    norm_obs: bool = True
    """Running observation normalisation, shared by training and MR evaluation (the study)."""

    # -- networks --------------------------------------------------------------------------------
    arch: str = "paper"
    """paper: the study's networks per map, with the 16x16 quirk (penalty/none variants get another
    trunk);
    paper-masked / paper-penalty: one of the two study trunks for every variant; shared: one
    trunk with policy and value heads (one optimiser)."""
    trunk: str | None = None
    """A named convolutional trunk (`iamx.learn.networks.TRUNKS`) for every variant on every map,
    in place of the one `arch` picks by map size: to probe the network, e.g. 16x16 with the 24x24
    trunk (`conv3-pool2-conv2-pool2`). Absent: `arch` picks (the study). Image observations
    only; `arch` still says separate or shared."""

    # -- masking-removed evaluation --------------------------------------------------------------
    mr_eval: bool = True
    """After updates, play the unmasked policy (masked variants only)."""
    mr_interval: int = 1
    """Updates between MR evaluations."""
    mr_steps: int = 2048
    """Environment steps per MR evaluation, from a fresh reset."""
    mr_num_envs: int = 8
    """Games the MR evaluation plays at once, each ceil(mr_steps / mr_num_envs) steps from a
    fresh reset. The study played its 2048 steps as one game (10 episodes and a 48-step tail);
    8 games of 256 steps are the same 2048 steps from the same policy, ~6x faster, giving 8
    episodes (and 8 dropped 56-step tails) per evaluation. `--set mr_num_envs=1` is the
    study's literal schedule. Episodes last 200 steps, so mr_steps below 200 * mr_num_envs
    completes no MR episode at all."""

    # -- environments beyond μRTS (defaults leave a study run's config exactly as it was) -----
    env_kwargs: dict = dataclasses.field(default_factory=dict)
    """Keyword arguments for `gymnasium.make` of a gymnasium env (μRTS: for `MiningVecEnv`)."""
    mask_source: str = "auto"
    """Where a gymnasium env's mask comes from: auto (detected at the first reset), method
    (`env.action_masks()`), info (`info["action_mask"]`) or obs (a Dict observation's
    "action_mask" key). μRTS: its own."""
    solve_threshold: float | None = None
    """Episode return that solves the env (t_solve); None: the env spec's reward_threshold
    (μRTS: 40, the study's)."""
    first_threshold: float | None = None
    """t_first is the first episode with a return above this; None: μRTS 0 (the study's),
    no default elsewhere."""
    vectorization: str = "auto"
    """gymnasium envs: auto (the env's vector_entry_point if it has one, else sync), sync,
    async or vector_entry_point."""
    mlp_hidden: int = 64
    """Width of the MLP used for flat observations (CleanRL's 2 x 64 tanh)."""
    mlp_layers: int = 2
    """Hidden layers of that MLP."""
    clip_value: bool = True
    """Clip the value loss with clip_coef (the study, as CleanRL). It lets a value move by at
    most clip_coef per update, which suits μRTS's returns of 0-40 but leaves the baseline of an
    env with returns in the hundreds (Taxi: -200 to +20) untrained for hundreds of updates."""

    # -- value-based runs (algo dqn-*: iamx.learn.dqn; PPO runs leave these at their defaults) --
    dqn_buffer_size: int = 100_000
    """Replay capacity in transitions (memory-mapped files in the run folder, deleted when the
    run finishes). A run refuses to start if they would not fit this machine's memory."""
    dqn_learning_starts: int = 5_000
    """Environment steps before the first gradient step."""
    dqn_train_freq: int = 4
    """Environment steps (all games together) between gradient steps."""
    dqn_gradient_steps: int = 1
    """Gradient steps each time one is due."""
    dqn_batch_size: int = 64
    """Transitions per gradient step."""
    dqn_target_update: int = 1_000
    """Environment steps between target-network updates."""
    dqn_tau: float = 1.0
    """Target update: 1 copies the online network (a hard update); below 1, Polyak averaging
    target <- tau * online + (1 - tau) * target at each target update."""
    dqn_eps_start: float = 1.0
    """ε of ε-greedy at the start; it falls linearly to dqn_eps_end."""
    dqn_eps_end: float = 0.05
    """ε from dqn_eps_fraction * total_steps on; also the ε of a sampled evaluation."""
    dqn_eps_fraction: float = 0.1
    """Share of total_steps over which ε falls."""
    dqn_n_step: int = 1
    """Steps of the return before bootstrapping (1: one-step Double DQN)."""
    dqn_dueling: bool = True
    """Dueling heads: Q = V + A - mean(A) per component; False: the heads are Q."""
    dqn_dueling_mean: str = "all"
    """Where the dueling mean is taken: all of a component's actions (Wang et al. 2016, BDQ), or
    its valid ones (masked variants only). It shifts a whole component, so it changes the
    target's values, never a greedy choice."""
    dqn_dueling_agg: str = "mean"
    """How the dueling heads centre the advantages over that set: their mean (Wang et al.
    2016's preferred form, BDQ's) or their max (then the best action's Q is V). Like
    dqn_dueling_mean it shifts a whole component: values change, greedy choices do not."""
    dqn_margin: float = 1.0
    """dqn-mask-floor: how far below its state's best valid Q-value every invalid one is pushed."""
    dqn_floor_coef: float = 1.0
    """dqn-mask-floor: weight of the floor term beside the TD loss."""

    # -- bookkeeping -----------------------------------------------------------------------------
    checkpoint_interval: int = 10
    """Updates between checkpoints (a final one is always written)."""
    device: str = "cpu"
    """cpu or cuda."""
    torch_threads: int = 0
    """torch intra-op threads; 0 leaves torch's default."""
    channels_last: bool = False
    """Convolutional networks hold their weights, and the update its observation batch, in
    torch's channels-last memory layout. The same arithmetic summed in another order, so the
    protocol is untouched: on one core here, `paper` trained 1.36x as many steps/s on 24x24 and
    1.29x on 16x16's pooled penalty trunk, 1.04x with 16x16's unpooled masked trunk and 0.91x
    on 4x4 (`iamx bench train --layout nchw channels-last`, benchmarks/train.md). Like
    torch_threads it changes the last bits of the sums, so a run keeps the layout it
    checkpointed with. No effect on MLPs (flat observations)."""

    @property
    def batch_size(self) -> int:
        return self.num_envs * self.num_steps

    @property
    def minibatch_size(self) -> int:
        return self.batch_size // self.num_minibatches

    @property
    def num_updates(self) -> int:
        """Updates run while t < T: ceil(T / batch)."""
        return -(-self.total_steps // self.batch_size)

    def to_dict(self) -> dict[str, Any]:
        """Plain data. The environment fields added after the study's runs are left out while
        they hold their defaults, so that a study run's config.json stays exactly as
        committed (and `from_dict` restores the defaults)."""
        data = dataclasses.asdict(self)
        for name in ADDED_FIELDS:
            if data[name] == _DEFAULTS[name]:
                del data[name]
        return data

    @classmethod
    def field_names(cls) -> list[str]:
        return [f.name for f in dataclasses.fields(cls)]

    @classmethod
    def from_dict(cls, data: dict[str, Any], *, where: str = "config") -> TrainConfig:
        """Build a config from plain data; unknown keys and wrong types fail with a message."""
        valid = cls.field_names()
        for key in data:
            if key not in valid:
                close = difflib.get_close_matches(key, valid, n=1)
                hint = f" (did you mean {close[0]!r}?)" if close else ""
                raise ConfigError(
                    f"{where}: unknown key {key!r}{hint}; valid keys: {', '.join(valid)}"
                )
        types = {f.name: f.type for f in dataclasses.fields(cls)}
        for key, value in data.items():
            _check_type(where, key, value, types[key])
        cfg = cls(**data)
        cfg.validate(where)
        return cfg

    def replace(self, **changes: Any) -> TrainConfig:
        return TrainConfig.from_dict({**self.to_dict(), **changes})

    def validate(self, where: str = "config") -> None:
        """Value checks that do not need the game or torch."""
        positive = (
            "total_steps",
            "num_envs",
            "num_steps",
            "update_epochs",
            "num_minibatches",
            "mr_interval",
            "mr_steps",
            "mr_num_envs",
            "checkpoint_interval",
        )
        for name in positive:
            if getattr(self, name) < 1:
                raise ConfigError(f"{where}: {name} must be >= 1, got {getattr(self, name)}")
        if family_of(self.algo) == "ppo" and self.batch_size % self.num_minibatches:
            raise ConfigError(
                f"{where}: num_envs * num_steps = {self.batch_size} is not divisible by "
                f"num_minibatches = {self.num_minibatches}"
            )
        from iamx.learn.networks import TRUNKS  # torch, as get_variant below

        choices = {
            "mask_mode": ("paper", "exact", "full"),
            "mask_form": ("action-paper", "logit"),
            "ratio": ("component", "joint"),
            "arch": ("paper", "paper-masked", "paper-penalty", "shared"),
            "device": ("cpu", "cuda"),
            "mask_source": ("auto", "method", "info", "obs"),
            "vectorization": ("auto", "sync", "async", "vector_entry_point"),
            "trunk": tuple(TRUNKS),
        }
        for name, allowed in choices.items():
            value = getattr(self, name)
            if value is None or value in allowed:  # None: the field's default (trunk: by arch)
                continue
            if name == "device" and str(value).startswith("cuda:"):
                continue
            close = difflib.get_close_matches(str(value), allowed, n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise ConfigError(
                f"{where}: {name} must be one of {', '.join(allowed)}, got {value!r}{hint}"
            )
        # Every number is range-checked: nan and inf fail every comparison below.
        ranges: dict[str, tuple[Any, str]] = {
            "seed": (lambda v: 0 <= v < 2**32, "an integer in [0, 2**32)"),
            "torch_threads": (lambda v: v >= 0, ">= 0 (0: torch's default)"),
            "gamma": (lambda v: 0 <= v <= 1, "a number in [0, 1]"),
            "gae_lambda": (lambda v: 0 <= v <= 1, "a number in [0, 1]"),
            "learning_rate": (lambda v: 0 < v < math.inf, "a finite number > 0"),
            "clip_coef": (lambda v: 0 < v < math.inf, "a finite number > 0"),
            "max_grad_norm": (lambda v: 0 < v < math.inf, "a finite number > 0"),
            "vf_coef": (lambda v: 0 <= v < math.inf, "a finite number >= 0"),
            "solve_threshold": (lambda v: v is None or math.isfinite(v), "a finite number"),
            "first_threshold": (lambda v: v is None or math.isfinite(v), "a finite number"),
            "mlp_hidden": (lambda v: v >= 1, ">= 1"),
            "mlp_layers": (lambda v: v >= 1, ">= 1"),
            "ent_coef": (
                lambda v: v is None or 0 <= v < math.inf,
                "a finite number >= 0, or absent for the study's per-map value",
            ),
        }
        for name, (ok, expected) in ranges.items():
            value = getattr(self, name)
            if not ok(value):
                raise ConfigError(f"{where}: {name} must be {expected}, got {value!r}")
        from iamx.learn.algorithms import get_algorithm  # the variant tables list the names

        variant = get_algorithm(self.algo)  # raises with the valid names and the closest one
        self._validate_family(where, variant)
        if self.mask_mode == "full" and family_of(self.algo) == "ppo":
            raise ConfigError(
                f"{where}: mask_mode 'full' masks every component for the chosen source unit, "
                f"which the value-based learner does (source first) and {self.algo}'s sampler, "
                "drawing all components at once, does not; valid: 'paper' or 'exact'"
            )

    def _validate_family(self, where: str, variant: Any) -> None:
        """A field of the other learner family, changed from its default, is refused: it
        would silently do nothing. Then the value-based fields' own checks."""
        family = family_of(self.algo)
        for name in FAMILY_FIELDS["dqn" if family == "ppo" else "ppo"]:
            value = getattr(self, name)
            if value != _DEFAULTS[name]:
                own = "value-based (DQN)" if family == "ppo" else "PPO"
                kind = "PPO" if family == "ppo" else "value-based (DQN)"
                raise ConfigError(
                    f"{where}: {name} = {value!r} is a {own} setting, and {self.algo} is a "
                    f"{kind} run; remove it (a grid mixing both applies each field to the runs "
                    "of its family)"
                )
        if family == "ppo":
            return
        if self.arch == "shared":
            raise ConfigError(
                f"{where}: arch 'shared' is PPO's (policy and value heads on one trunk); a "
                "value-based run takes paper, paper-masked or paper-penalty"
            )
        for name in (
            "dqn_buffer_size",
            "dqn_train_freq",
            "dqn_gradient_steps",
            "dqn_batch_size",
            "dqn_target_update",
            "dqn_n_step",
        ):
            if getattr(self, name) < 1:
                raise ConfigError(f"{where}: {name} must be >= 1, got {getattr(self, name)}")
        checks: dict[str, tuple[Any, str]] = {
            "dqn_learning_starts": (lambda v: v >= 0, ">= 0"),
            "dqn_tau": (lambda v: 0 < v <= 1, "a number in (0, 1]"),
            "dqn_eps_start": (lambda v: 0 <= v <= 1, "a number in [0, 1]"),
            "dqn_eps_end": (lambda v: 0 <= v <= 1, "a number in [0, 1]"),
            "dqn_eps_fraction": (lambda v: 0 <= v <= 1, "a number in [0, 1]"),
            "dqn_margin": (lambda v: 0 <= v < math.inf, "a finite number >= 0"),
            "dqn_floor_coef": (lambda v: 0 <= v < math.inf, "a finite number >= 0"),
        }
        for name, (ok, expected) in checks.items():
            if not ok(getattr(self, name)):
                raise ConfigError(
                    f"{where}: {name} must be {expected}, got {getattr(self, name)!r}"
                )
        if self.dqn_dueling_mean not in ("all", "valid"):
            raise ConfigError(
                f"{where}: dqn_dueling_mean must be one of all, valid, got "
                f"{self.dqn_dueling_mean!r}"
            )
        if self.dqn_dueling_agg not in ("mean", "max"):
            raise ConfigError(
                f"{where}: dqn_dueling_agg must be one of mean, max, got {self.dqn_dueling_agg!r}"
            )
        if self.dqn_dueling_mean == "valid" and not variant.uses_mask:
            raise ConfigError(
                f"{where}: dqn_dueling_mean 'valid' needs the mask, which {self.algo} never reads; "
                "use 'all' or a masked variant (dqn-mask, dqn-mask-select, dqn-mask-floor, "
                "dqn-mask-elim)"
            )
        if self.batch_size > self.dqn_buffer_size:
            raise ConfigError(
                f"{where}: dqn_buffer_size {self.dqn_buffer_size} is smaller than one iteration "
                f"(num_envs * num_steps = {self.batch_size}); valid: >= {self.batch_size}"
            )


def family_of(algo: str) -> str:
    """ "dqn" for a value-based algorithm name (dqn-...), else "ppo"."""
    from iamx.learn.algorithms import family_of as lookup

    return lookup(algo)


def _check_type(where: str, key: str, value: Any, annotation: str) -> None:
    ok = {
        "int": lambda v: isinstance(v, int) and not isinstance(v, bool),
        "float": lambda v: isinstance(v, int | float) and not isinstance(v, bool),
        "bool": lambda v: isinstance(v, bool),
        "str": lambda v: isinstance(v, str),
        "str | None": lambda v: v is None or isinstance(v, str),
        "float | None": lambda v: (
            v is None or (isinstance(v, int | float) and not isinstance(v, bool))
        ),
        "dict": lambda v: isinstance(v, dict),
    }[annotation]
    if not ok(value):
        raise ConfigError(f"{where}: {key} must be {annotation}, got {value!r}")


# ---- presets ----------------------------------------------------------------------------------
PRESETS: dict[str, dict[str, Any]] = {
    # The study's protocol, exactly: these are the dataclass defaults.
    "paper": {},
    # Not the study's protocol: results are compared with paper's (results/fast-*), never mixed.
    # The same 2048-step batch from 16 games, and the study's two networks doing 4 epochs
    # instead of 10. Minibatches stay at 256: with 4 of 512, off-piam on 4x4 was still at a
    # return of 3.6 after 150k steps (paper: 40). A shared trunk (arch "shared") halves the
    # update again but failed penalty-0.1 on 4x4 (seed 1 learnt to do nothing: return 0) and
    # cost co-iam its MR return (12 vs paper's 30); with separate networks both match paper.
    "fast": {
        "num_envs": 16,
        "num_steps": 128,
        "reset_each_rollout": False,
        "update_epochs": 4,
        "num_minibatches": 8,
        # MR evaluation as in paper (8 games x 256 steps): each game must reach 200 steps to
        # finish an episode at all.
    },
}
# Not the study's protocol: settings measured on gymnasium's Taxi-v4, exactly those of
# experiments/taxi.toml (a test keeps the two equal; results/taxi holds its 20 runs):
# - no observation normalisation: the observation is a one-hot of 500 states, which normalising
#   blows up to ~20 for states seldom seen;
# - an unclipped value loss: clipped, a value moves at most 0.2 per update, and Taxi's returns
#   span -200 to +20;
# - ent_coef 0.1 for every variant: at 0.01 off-piam's update lowers the hidden pick-up and
#   drop-off also where they are valid, and it never delivers (results/taxi-ent0.01);
# - 600k steps: off-piam seed 1 reaches a 100-episode mean of 8 at 273k, co-iam's slowest solving
#   seed at 295k.
PRESETS["taxi"] = {
    **PRESETS["fast"],
    "total_steps": 600_000,
    "norm_obs": False,
    "clip_value": False,
    "ent_coef": 0.1,
    "mr_interval": 4,
}

#: The preset ``iamx train`` takes for an env when neither ``--preset`` nor ``--config`` names
#: one: settings measured on that env. Every other env (the study's maps included) trains at
#: ``paper``. A grid always trains at the preset it names (default ``paper``).
ENV_PRESETS: dict[str, str] = {"Taxi-v4": "taxi"}


def default_preset(env: str) -> str:
    """The preset ``iamx train`` uses for `env` (a ``TrainConfig.map``) when none is named."""
    return ENV_PRESETS.get(env, "paper")


def preset_config(preset: str = "paper", **overrides: Any) -> TrainConfig:
    """The preset's config with field overrides (validated like any other config)."""
    if preset not in PRESETS:
        close = difflib.get_close_matches(preset, PRESETS, n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise ConfigError(f"unknown preset {preset!r}{hint}; valid presets: {', '.join(PRESETS)}")
    # a preset serves both families: each of its fields applies where it means something
    values = fields_for(str(overrides.get("algo", TrainConfig.algo)), PRESETS[preset])
    return TrainConfig.from_dict({**values, "preset": preset, **overrides})


#: How a run computes, not what: a sweep chooses these per machine (--threads, --channels-last)
#: unless its grid sets them, and a run keeps the values it checkpointed with.
MACHINE_FIELDS = ("torch_threads", "channels_last")

#: Fields added after the study's runs, mostly of the environment axis (see `TrainConfig.to_dict`).
ADDED_FIELDS = (
    "env_kwargs",
    "mask_source",
    "solve_threshold",
    "first_threshold",
    "vectorization",
    "mlp_hidden",
    "mlp_layers",
    "clip_value",
    "trunk",
    "channels_last",
    *(f.name for f in dataclasses.fields(TrainConfig) if f.name.startswith("dqn_")),
)
_DEFAULTS = dataclasses.asdict(TrainConfig())

#: The fields only one learner family reads. A run refuses a changed field of the other family
#: (`TrainConfig.validate`); a preset, and a grid's [train] table, apply each field to the
#: runs of the family that has it (`fields_for`), so that one grid can mix PPO and DQN.
FAMILY_FIELDS: dict[str, tuple[str, ...]] = {
    "ppo": (
        "reset_each_rollout",
        "mask_form",
        "update_epochs",
        "num_minibatches",
        "gae_lambda",
        "clip_coef",
        "anneal_lr",
        "norm_adv",
        "ent_coef",
        "vf_coef",
        "ratio",
        "clip_value",
    ),
    "dqn": tuple(f.name for f in dataclasses.fields(TrainConfig) if f.name.startswith("dqn_")),
}


def fields_for(algo: str, data: dict[str, Any]) -> dict[str, Any]:
    """The entries of `data` (config fields) that `algo`'s learner family reads: the other
    family's fields are left out."""
    other = FAMILY_FIELDS["dqn" if family_of(algo) == "ppo" else "ppo"]
    return {k: v for k, v in data.items() if k not in other}


def config_changes(
    old: dict[str, Any], new: TrainConfig, *, ignore: tuple[str, ...] = ()
) -> dict[str, tuple[Any, Any]]:
    """Fields whose value differs between a saved config (config.json, a checkpoint's) and
    `new`, as {field: (old, new)}, skipping `ignore`. A TrainConfig field absent from the saved
    config holds its default there (a field added to iamx after the run was written, or one
    that `to_dict` leaves out at its default, is no change); a key that is no longer a field
    reads ``<absent>``."""
    new_d = dataclasses.asdict(new)  # every field, whether or not to_dict writes it
    out = {}
    for key in dict.fromkeys([*old, *new_d]):
        if key in ignore:
            continue
        before = old.get(key, _DEFAULTS.get(key, "<absent>"))
        after = new_d.get(key, "<absent>")
        if before != after:
            out[key] = (before, after)
    return out


# Fields describing *which* run this is, rather than how it trains.
RUN_FIELDS = ("algo", "map", "seed")
