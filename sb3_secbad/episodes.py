"""The named sets of evaluation episodes: settings are chosen on ``validation``, claims reported on
``test``, episodes never used for a choice. Episode ``i`` of a set is reset with seed ``seed + i``."""

from typing import Dict, NamedTuple, Optional


class EpisodeSet(NamedTuple):
    """A set of seeded evaluation episodes."""

    #: the seed of the first episode
    seed: int
    #: how many episodes
    n_episodes: int


#: the project's episode sets
EPISODE_SETS: Dict[str, EpisodeSet] = {
    "validation": EpisodeSet(seed=100, n_episodes=20),
    "test": EpisodeSet(seed=10000, n_episodes=50),
    # what a model's codebook of latents is built from (sb3_secbad.ppo.codebook): neither set
    "codebook": EpisodeSet(seed=3000, n_episodes=20),
    # what TrajectoryDetectionCallback logs during training (sb3_secbad.ppo.callbacks): neither set
    "monitor": EpisodeSet(seed=5000, n_episodes=8),
}


def episode_set(name: str) -> EpisodeSet:
    """The episode set called ``name`` (a clear error naming the sets otherwise)."""
    if name not in EPISODE_SETS:
        raise ValueError(f"episodes: expected one of {sorted(EPISODE_SETS)}, got {name!r}")
    return EPISODE_SETS[name]


def episode_set_name(seed: int, n_episodes: int) -> Optional[str]:
    """The name of the set that these episodes are (``None``: none of the named sets)."""
    for name, episodes in EPISODE_SETS.items():
        if episodes == (seed, n_episodes):
            return name
    return None
