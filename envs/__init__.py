"""Gymnasium environments with piecewise-stable hidden context; ``import envs`` registers them."""
