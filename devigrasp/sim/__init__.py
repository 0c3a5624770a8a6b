"""The simulated world: terrain, table, target object, the B1 + Z1 and its cameras."""


from .scene import World, WorldConfig, EpisodeLayout  # noqa: F401
from .terrain import TERRAINS, Terrain, TerrainConfig, TerrainError, terrain_config  # noqa: F401
