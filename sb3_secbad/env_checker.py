"""Check that an env gives SeCBAD what it reads: ``check_context_env``, in the style of SB3's ``check_env``.

What SeCBAD reads from an env (the contract, ``docs/custom_envs.md``):

- every segment source: observations that ``envs.PreviousRewardObservation`` can wrap (a ``Box``);
- ``segment_source="context"``: ``info["context"]`` at every reset and step (a finite float array of
  one shape), and a ``context_prior`` (``mean``, ``std``, ``noise_std``) on the env unless the
  algorithm is given one; ``"oracle"``: ``info["segment_start"]`` at every reset and step;
  ``"trajectory"``: nothing;
- ``hazard="env"``: the env's ``segment_spec`` (else a constant hazard 1/80, with a warning);
  ``hazard="empirical"``: ``env.process.sample_duration``; ``trajectory_hazard="effective"``:
  ``env.process.sample_duration``, ``env.process.sample_context`` and ``change_spec``;
- the detection metrics and the bound: the truth, ``info["segment_start"]``,
  ``info["segment_length"]`` (G_t, counting up from 1 at each segment start) and
  ``info["latent_context"]`` (the segment's context, constant within it), all three or none.

:func:`check_context_env` steps the env with random actions and returns one line per problem
(empty: none); :func:`check_context_env_or_raise` raises with them.
"""

import warnings
from typing import Any, Dict, List, Mapping, Optional

import gymnasium as gym
import numpy as np

from sb3_secbad.belief.segment_sources import get_segment_source
from sb3_secbad.inference.traces import TRUTH_KEYS

#: how far (in noise stds) the observable context may stray from the segment's context
NOISE_STDS = 6.0


def env_attribute(env: gym.Env, name: str) -> Any:
    """The attribute ``name`` of ``env`` or of any wrapper of it (gymnasium's ``get_wrapper_attr``:
    ``envs.PiecewiseContextWrapper`` declares the contract's attributes on itself), ``None`` where
    none has it."""
    try:
        return env.get_wrapper_attr(name)
    except AttributeError:
        return None


def _check_attributes(env: gym.Env, source_name: str, hazard: Any, trajectory_hazard: Any) -> List[str]:
    problems = []
    source = get_segment_source(source_name)
    if source.needs_context:
        prior = env_attribute(env, "context_prior")
        if not isinstance(prior, Mapping) or not {"mean", "std", "noise_std"} <= set(prior):
            problems.append(
                f"context_prior: segment_source={source_name!r} needs the env's context_prior with 'mean', 'std' and "
                f"'noise_std' (or the algorithm's context_prior argument), got {prior!r}"
            )
    process = env_attribute(env, "process")
    if hazard == "empirical" and not hasattr(process, "sample_duration"):
        problems.append("process: hazard='empirical' draws segment lengths from env.process.sample_duration, which is missing")
    if trajectory_hazard == "effective" and (
        not hasattr(process, "sample_duration")
        or not hasattr(process, "sample_context")
        or env_attribute(env, "change_spec") is None
    ):
        problems.append(
            "process: trajectory_hazard='effective' simulates env.process.sample_duration and sample_context "
            "with the env's change_spec, and one of them is missing"
        )
    return problems


class _InfoChecks:
    """The per-step checks of the info contract, one line per kind of problem (its first step)."""

    def __init__(self, source_name: str, noise_std: Optional[np.ndarray]):
        self.source = get_segment_source(source_name)
        self.noise_std = noise_std
        self.problems: Dict[str, str] = {}
        self.context_shape = None
        self.truth: Optional[bool] = None
        self.length = 0
        self.latent: Optional[np.ndarray] = None

    def report(self, key: str, message: str) -> None:
        self.problems.setdefault(key, message)

    def __call__(self, info: Mapping[str, Any], step: int, reset: bool) -> None:
        where = "the reset" if reset else f"step {step}"
        if self.source.needs_context:
            self._context(info, where)
        if self.source.name == "oracle" and "segment_start" not in info:
            self.report(
                "oracle", f"info['segment_start']: missing at {where} (segment_source='oracle' reads it at every step)"
            )
        present = [key for key in TRUTH_KEYS if key in info]
        has_truth = len(present) == len(TRUTH_KEYS)
        if present and not has_truth:
            missing = [key for key in TRUTH_KEYS if key not in info]
            self.report("partial", f"info: has {present} but not {missing} at {where} (the truth is all three or none)")
            return
        if self.truth is None:
            self.truth = has_truth
        elif self.truth != has_truth:
            self.report(
                "truth", f"info: the truth keys {list(TRUTH_KEYS)} appear at some steps only (first change at {where})"
            )
            return
        if has_truth:
            self._truth(info, where, reset)

    def _context(self, info: Mapping[str, Any], where: str) -> None:
        if "context" not in info:
            self.report("context", f"info['context']: missing at {where} (segment_source='context' reads it at every step)")
            return
        try:
            context = np.asarray(info["context"], dtype=np.float64).reshape(-1)
        except (TypeError, ValueError):
            self.report("context_type", f"info['context']: expected a float array, got {info['context']!r} at {where}")
            return
        if not np.isfinite(context).all():
            self.report("context_finite", f"info['context']: expected finite values, got {context.tolist()} at {where}")
        if self.context_shape is None:
            self.context_shape = context.shape
        elif context.shape != self.context_shape:
            self.report(
                "context_shape", f"info['context']: its shape changed from {self.context_shape} to {context.shape} at {where}"
            )

    def _truth(self, info: Mapping[str, Any], where: str, reset: bool) -> None:
        start, length = info["segment_start"], info["segment_length"]
        if not isinstance(start, (bool, np.bool_)):
            self.report("start_type", f"info['segment_start']: expected a bool, got {start!r} at {where}")
            return
        if isinstance(length, bool) or not isinstance(length, (int, np.integer)):
            self.report("length_type", f"info['segment_length']: expected an int, got {length!r} at {where}")
            self.length = 1 if start or reset else self.length + 1  # the count goes on: one line per problem
            return
        if reset and not start:
            self.report(
                "reset_start", f"info['segment_start']: expected True at the reset (step 1 of a segment), got {start!r}"
            )
        start = bool(start) or reset  # a reset starts a segment whatever the env says (reported above)
        expected = 1 if start else self.length + 1
        if length != expected:
            self.report(
                "length",
                f"info['segment_length']: expected it to count up from 1 at each segment start, got {length} at {where} "
                f"where {expected} was due",
            )
        self.length = int(length)
        latent = np.asarray(info["latent_context"], dtype=np.float64).reshape(-1)
        if (
            not start
            and self.latent is not None
            and (latent.shape != self.latent.shape or not np.allclose(latent, self.latent))
        ):
            self.report("latent", f"info['latent_context']: changed within a segment at {where} (it is the segment's context)")
        self.latent = latent
        if "context" in info and self.noise_std is not None:
            context = np.asarray(info["context"], dtype=np.float64).reshape(-1)
            if context.shape == latent.shape and self.noise_std.size in (1, latent.size):
                allowed = NOISE_STDS * self.noise_std + 1e-5
                if (np.abs(context - latent) > allowed).any():
                    self.report(
                        "noise",
                        f"info['context']: {context.tolist()} is more than {NOISE_STDS:g} noise stds "
                        f"({self.noise_std.tolist()}) from the segment's context {latent.tolist()} at {where}",
                    )


def check_context_env(
    env: gym.Env,
    segment_source: str = "trajectory",
    hazard: Any = "env",
    trajectory_hazard: Any = "constant",
    n_steps: int = 500,
    seed: int = 0,
    warn: bool = True,
) -> List[str]:
    """Step ``env`` with random actions and report what SeCBAD cannot read from it (the module
    docstring), one line per problem (each kind once, at its first step).

    :param env: a gymnasium env (not yet wrapped in ``envs.PreviousRewardObservation``)
    :param segment_source: the training source the env must serve (``"context"``, ``"oracle"``,
        ``"trajectory"``)
    :param hazard: the algorithm's ``hazard`` setting
    :param trajectory_hazard: the algorithm's ``trajectory_hazard`` setting
    :param n_steps: steps to run, over as many episodes as they take
    :param seed: seed of the first reset and of the random actions
    :param warn: also warn where a setting falls back (``hazard="env"`` without ``segment_spec``, no
        truth for the detection metrics)
    :return: the problems (empty: none)
    """
    get_segment_source(segment_source, allowed=("context", "oracle", "trajectory"))
    problems = []
    if not isinstance(env.observation_space, gym.spaces.Box):
        problems.append(
            f"observation_space: expected a Box (envs.PreviousRewardObservation adds the previous reward), "
            f"got {env.observation_space!r}"
        )
    problems += _check_attributes(env, segment_source, hazard, trajectory_hazard)
    prior = env_attribute(env, "context_prior")
    noise = None
    if isinstance(prior, Mapping) and "noise_std" in prior:
        noise = np.asarray(prior["noise_std"], dtype=np.float64).reshape(-1)
    checks = _InfoChecks(segment_source, noise)
    env.action_space.seed(seed)
    _, info = env.reset(seed=seed)
    checks(info, 1, reset=True)
    step = 1
    for _ in range(n_steps):
        _, _, terminated, truncated, info = env.step(env.action_space.sample())
        step += 1
        checks(info, step, reset=False)
        if terminated or truncated:
            _, info = env.reset()
            step = 1
            checks(info, step, reset=True)
    problems += list(checks.problems.values())
    if warn:
        if hazard == "env" and env_attribute(env, "segment_spec") is None:
            warnings.warn("hazard='env': the env has no segment_spec; the prior is a constant hazard 1/80", stacklevel=2)
        if checks.truth is False:
            warnings.warn(
                f"info: the env writes none of {list(TRUTH_KEYS)}; it trains, and has no detection metrics", stacklevel=2
            )
    return problems


def check_context_env_or_raise(env: gym.Env, **kwargs: Any) -> None:
    """:func:`check_context_env`, raising a ``ValueError`` with every problem (one per line)."""
    problems = check_context_env(env, **kwargs)
    if problems:
        raise ValueError("the env does not give SeCBAD what it reads:\n" + "\n".join(f"- {line}" for line in problems))
