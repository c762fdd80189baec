"""Two-player PettingZoo classic games as single-agent gymnasium envs against a fixed opponent.

The learner takes the first seat; after each of its moves the opponent (uniformly random over
its legal moves) answers, and the learner's reward is what PettingZoo gives its seat for both
moves: +1 for a win, -1 for a loss, 0 otherwise. The observation is PettingZoo's own Dict of
``"observation"`` and ``"action_mask"``, so iamx reads the mask by its "obs" convention.

What an invalid action does is PettingZoo's rule, untouched: its classic games end at once with
-1 for the player that made an illegal move. That is what makes these games a test of masking
where invalid actions matter: an unmasked policy that picks a full column loses the game.

Needs ``pip install 'iamx[zoo]'`` (pettingzoo and pygame-ce, which PettingZoo's classic games
import). `import iamx` registers ``iamx/ConnectFourVsRandom-v0`` (see registration.py).
"""

from __future__ import annotations

import importlib
from typing import Any

import gymnasium as gym
import numpy as np

LEARNER = "player_0"


def _make_classic(game: str) -> Any:
    """A classic game's AEC env by its module name (``connect_four_v3``).

    PettingZoo 1.28 makes its games from a registry (``classic/connect_four-v3``) and warns that
    importing ``pettingzoo.classic.connect_four_v3`` is deprecated and will be removed; both give
    the same env (one entry point). Releases before the registry have only the module.
    """
    try:
        import pettingzoo
    except ImportError as e:
        raise ImportError(
            f"{game}: PettingZoo's classic games are needed (pip install 'iamx[zoo]'): {e}"
        ) from None
    if not hasattr(pettingzoo, "make"):
        try:
            return importlib.import_module(f"pettingzoo.classic.{game}").env()
        except ImportError as e:
            raise ImportError(f"{game}: not a PettingZoo classic game here: {e}") from None
    name, _, version = game.rpartition("_v")
    env_id = f"classic/{name}-v{version}"
    try:
        return pettingzoo.make("aec", env_id)
    except Exception as e:  # the registry's own errors (unknown name, failed import)
        raise ImportError(
            f"{game}: PettingZoo cannot make {env_id!r} (pip install 'iamx[zoo]'): {e}"
        ) from None


class VsRandomOpponent(gym.Env):
    """A PettingZoo AEC classic game (e.g. ``connect_four_v3``) seen from its first seat."""

    metadata = {"render_modes": []}

    def __init__(self, game: str = "connect_four_v3") -> None:
        self.game = _make_classic(game)
        self.observation_space = self.game.observation_space(LEARNER)
        self.action_space = self.game.action_space(LEARNER)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        super().reset(seed=seed)
        self.game.reset(seed=None if seed is None else int(seed))
        return self.game.observe(LEARNER), {}

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        reward = self._play(int(action))
        if not self._over() and self.game.agent_selection != LEARNER:
            mask = self.game.observe(self.game.agent_selection)["action_mask"]
            reply = int(self.np_random.choice(np.flatnonzero(mask)))
            reward += self._play(reply)
        return self.game.observe(LEARNER), reward, self._over(), False, {}

    def _play(self, action: int) -> float:
        self.game.step(action)
        return float(self.game.rewards[LEARNER])

    def _over(self) -> bool:
        return bool(self.game.terminations[LEARNER] or self.game.truncations[LEARNER])
