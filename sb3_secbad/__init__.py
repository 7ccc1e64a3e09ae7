"""sb3-secbad: SeCBAD (NeurIPS 2022) for Stable-Baselines3."""

from sb3_secbad.version import __version__

__all__ = ["__version__"]
