"""The game: μRTS rules (engine), maps, the batched and single mining environments."""

from iamx.envs.maps import STUDY_MAPS, GameMap, MapError, load_map, parse_map
from iamx.envs.registration import env_id, register_envs
from iamx.envs.single import MiningEnv
from iamx.envs.vector import MaskMode, MiningVecEnv, empty_source_mask

register_envs()

__all__ = [
    "STUDY_MAPS",
    "GameMap",
    "MapError",
    "MaskMode",
    "MiningEnv",
    "MiningVecEnv",
    "empty_source_mask",
    "env_id",
    "load_map",
    "parse_map",
    "register_envs",
]
