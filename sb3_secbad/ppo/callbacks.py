"""Callbacks for the SeCBAD family.

:class:`TrajectoryDetectionCallback` measures, during training, the change detection of the
posterior that ``predict`` acts on (p(G_t | tau_1:t), from the agent's own transitions), which is the
one that matters at test time. The rollout statistics that ``SeCBADPPO`` logs under
``rollout_<source>_posterior/`` come from the training segment source, which with the default
``segment_source="context"`` reads the privileged context x_t and says nothing about what the agent
detects on its own.

:class:`CodebookCallback` gives the model its codebook of latents (not the paper's) when training
ends, so that the saved model's trajectory posterior scores exactly under its decoder without a
separate step.
"""

import dataclasses
import time
from typing import Any, Callable, Dict, List, Optional, Tuple

import gymnasium as gym
import numpy as np
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv, VecEnvWrapper

from sb3_secbad.env_checker import env_attribute
from sb3_secbad.episodes import EPISODE_SETS
from sb3_secbad.inference import EpisodeTrace, TraceBuilder, detection_summary
from sb3_secbad.ppo.codebook import NOISE_SCALES
from sb3_secbad.validation import check_positive_int

#: the TensorBoard group of the trajectory posterior's detection on held-out episodes
LOG_GROUP = "eval_trajectory_posterior"


def _previous_reward_wrapper(env: gym.Env) -> gym.Env:
    import envs  # the SeCBAD environments' wrapper; imported here so the library does not need envs

    return envs.PreviousRewardObservation(env)


def added_wrappers(env: gym.Env) -> Optional[List[Tuple[type, Dict[str, Any]]]]:
    """The wrappers that ``make_vec_env`` (rl-zoo3's ``env_wrapper``) put around an env's
    ``Monitor``, innermost first, each as its class and the keyword arguments it was built with
    (gymnasium's ``RecordConstructorArgs``; none for a wrapper that does not record them).

    :param env: one env of a ``DummyVecEnv``
    :return: the list, or ``None`` where the env has no ``Monitor`` (not built by ``make_vec_env``)
    """
    chain = []
    while isinstance(env, gym.Wrapper) and not isinstance(env, Monitor):
        kwargs = dict(getattr(env, "_saved_kwargs", {}))
        kwargs.pop("env", None)
        chain.append((type(env), kwargs))
        env = env.env
    return chain[::-1] if isinstance(env, Monitor) else None


def evaluation_env_factory(training_env: VecEnv) -> Callable[[], gym.Env]:
    """A builder of one evaluation env like the training env's first: its registered spec (id,
    keyword arguments and time limit) with the training env's observation wrappers where they can
    be read (a ``DummyVecEnv`` built by ``make_vec_env``, :func:`added_wrappers`), else with
    ``envs.PreviousRewardObservation``; raw observations.

    :param training_env: the model's training VecEnv (made by ``gymnasium.make``; a SeCBAD-family
        model refuses one that normalises observations, so raw ones are what it acts on)
    """
    spec = training_env.get_attr("spec", indices=[0])[0]
    if spec is None:
        raise ValueError("env_factory: the training env was not made by gymnasium.make (no spec); pass env_factory")
    # the registered env with its keyword arguments and time limit; the observation wrappers follow
    spec = dataclasses.replace(spec, additional_wrappers=())
    vec_env = training_env
    while isinstance(vec_env, VecEnvWrapper):  # VecNormalize (of the reward only) and the like
        vec_env = vec_env.venv
    chain = added_wrappers(vec_env.envs[0]) if isinstance(vec_env, DummyVecEnv) else None
    if not chain:
        return lambda: _previous_reward_wrapper(gym.make(spec))

    def build() -> gym.Env:
        env = gym.make(spec)
        for wrapper, kwargs in chain:
            try:
                env = wrapper(env, **kwargs)
            except TypeError as error:
                raise ValueError(
                    f"env_factory: cannot rebuild the training env's wrapper {wrapper.__name__} from the "
                    f"arguments it recorded ({kwargs}): {error}; pass env_factory, or record them with "
                    "gymnasium.utils.RecordConstructorArgs"
                ) from error
        return env

    return build


class TrajectoryDetectionCallback(BaseCallback):
    """Every ``eval_freq`` training steps, run ``n_episodes`` held-out seeded episodes (one env each,
    stepped together, so the cost is one batched ``predict`` per step) and log the detection of
    the trajectory posterior of ``predict``: F1 within ``tolerance`` steps, mean delay, false
    alarms per 100 steps and the accuracy of G*_t, on effective changes (``*_effective``, the env's
    ``change_spec``) and on all changes, with the mean return and the seconds it took.

    The episodes are the same at every evaluation (seeds ``seed .. seed + n_episodes - 1``), so the
    curve shows the model changing, not the episodes. Usable in a zoo YAML::

        callback:
          - sb3_secbad.ppo.callbacks.TrajectoryDetectionCallback:
              eval_freq: 50000

    :param eval_freq: training steps (summed over envs) between evaluations
    :param n_episodes: held-out episodes per evaluation (default: the ``"monitor"`` episode set's)
    :param seed: seed of the first episode (default: the ``"monitor"`` set's, neither the validation
        nor the test episodes, so a curve read during training touches neither)
    :param tolerance: largest delay (steps) that still counts as a detection
    :param deterministic: act with the mode of the action distribution
    :param env_factory: builds one evaluation env (with the observation wrapper the model needs);
        default: :func:`evaluation_env_factory`
    :param verbose: SB3's verbosity (the values go to the SB3 logger, printed with its table)
    """

    def __init__(
        self,
        eval_freq: int = 50_000,
        n_episodes: int = EPISODE_SETS["monitor"].n_episodes,
        seed: int = EPISODE_SETS["monitor"].seed,
        tolerance: int = 5,
        deterministic: bool = True,
        env_factory: Optional[Callable[[], gym.Env]] = None,
        verbose: int = 0,
    ):
        super().__init__(verbose)
        self.eval_freq = check_positive_int("eval_freq", eval_freq)
        self.n_episodes = check_positive_int("n_episodes", n_episodes)
        self.seed, self.tolerance, self.deterministic = seed, tolerance, deterministic
        self.env_factory = env_factory
        self.eval_env: Optional[DummyVecEnv] = None
        self.change_spec: Optional[Dict[str, Any]] = None
        self._next_evaluation = self.eval_freq
        #: the summaries of every evaluation so far, with their ``timesteps``
        self.history: List[Dict[str, Any]] = []

    def _init_callback(self) -> None:
        factory = self.env_factory or evaluation_env_factory(self.training_env)
        self.eval_env = DummyVecEnv([factory] * self.n_episodes)
        self.change_spec = env_attribute(self.eval_env.envs[0], "change_spec")
        self._next_evaluation = self.num_timesteps + self.eval_freq

    def _on_step(self) -> bool:
        if self.num_timesteps >= self._next_evaluation:
            self._next_evaluation += self.eval_freq
            self.evaluate()
        return True

    def run_episodes(self) -> List[EpisodeTrace]:
        """One episode per evaluation env, from the fixed seeds: the trace of each."""
        env = self.eval_env
        env.seed(self.seed)
        obs = env.reset()
        infos = list(env.reset_infos)
        traces = [TraceBuilder() for _ in infos]
        running = np.ones(self.n_episodes, dtype=bool)
        state, starts = None, np.ones(self.n_episodes, dtype=bool)
        while running.any():
            actions, state = self.model.predict(obs, state=state, episode_start=starts, deterministic=self.deterministic)
            map_length = state.estimator.map_length().cpu().numpy()
            for index in np.flatnonzero(running):
                traces[index].add_step(infos[index], int(map_length[index]))
            obs, rewards, dones, infos = env.step(actions)
            for index in np.flatnonzero(running):
                traces[index].add_reward(rewards[index])
            running &= ~dones
            starts = dones
        return [trace.finish() for trace in traces]

    def evaluate(self) -> Dict[str, Any]:
        """Run the held-out episodes now and log their detection; returns the summary."""
        started = time.perf_counter()
        episodes = self.run_episodes()
        summary: Dict[str, Any] = detection_summary(episodes, self.tolerance, self.change_spec)
        summary["return"] = float(np.mean([episode.reward.sum() for episode in episodes]))
        summary["seconds"] = time.perf_counter() - started
        for key, value in summary.items():
            if value is not None:
                self.logger.record(f"{LOG_GROUP}/{key}", value)
        self.history.append({"timesteps": self.num_timesteps, **summary})
        return summary

    def _on_training_end(self) -> None:
        if self.eval_env is not None:
            self.eval_env.close()


class RolloutBeliefCallback(BaseCallback):
    """The owner of the rollout layers' run-time state (``SeCBADPPO`` adds it to every ``learn``):
    at the start of training it hands them the run's logger (their per-step means), at the start of
    each rollout it fixes their schedules (the guidance probability, the bonus weight) at the
    progress then, and at the end of each rollout it logs what the rollout's belief did: the
    detection statistics of the training segment source's posterior over the episodes finished
    since the last rollout (``rollout_<source>_posterior/``, read from the rollout wrapper's
    recorder; privileged for the ``context`` and ``oracle`` sources, unlike
    :class:`TrajectoryDetectionCallback`'s) and the weight of the exploration bonus
    (``belief/exploration_weight``, where there is one).

    :param tolerance: largest delay (steps) that still counts as a detection
    """

    def __init__(self, tolerance: int = 5, verbose: int = 0):
        super().__init__(verbose)
        self.tolerance = check_positive_int("tolerance", tolerance)
        self.change_spec: Optional[Dict[str, Any]] = None

    def _init_callback(self) -> None:
        self.change_spec = self.model._env_attribute("change_spec")
        for layer in self.model._rollout_layers():  # their per-step means (record_mean) go to this run's logger
            layer.logger = self.logger

    def _on_rollout_start(self) -> None:
        # SB3 updates its own progress only after the rollout
        progress_remaining = 1.0 - float(self.model.num_timesteps) / float(self.model._total_timesteps)
        for layer in self.model._rollout_layers():
            if hasattr(layer, "start_rollout"):  # the layers with a schedule (guidance, bonus)
                layer.start_rollout(progress_remaining)

    def _on_step(self) -> bool:
        return True

    def _on_rollout_end(self) -> None:
        layers = self.model._rollout_layers()  # the model's get_env() hides them
        belief = next((layer for layer in layers if hasattr(layer, "recorder")), None)
        if belief is None:
            return
        traces = belief.recorder.pop_traces()
        if traces:
            summary = detection_summary(traces, self.tolerance, self.change_spec)
            group = f"rollout_{self.model.source.name}_posterior"
            for key, value in summary.items():
                if not key.startswith("n_"):  # pooled counts, not per-step means
                    self.logger.record(f"{group}/{key}", float("nan") if value is None else value)
        weight = getattr(layers[0], "exploration_weight", 0.0)  # the bonus layer (outermost), where there is one
        if weight > 0:  # the mean bonus itself is recorded per step by that layer
            self.logger.record("belief/exploration_weight", weight)


class CodebookCallback(BaseCallback):
    """When training ends, give the model a codebook of ``size`` latents from its own settled beliefs
    (:meth:`~sb3_secbad.ppo.SeCBADPPO.fit_codebook` on the ``"codebook"`` episode set by default,
    never the validation or test episodes), so that the model rl-zoo3 then saves scores each
    candidate segment exactly under its decoder (``evaluate.py --codebook SIZE`` does the same
    after training). Usable in a zoo YAML::

        callback:
          - sb3_secbad.ppo.callbacks.CodebookCallback:
              size: 1024

    A training stopped early (Ctrl-C) saves its model without one: SB3 ends ``learn`` without the
    end-of-training event; ``evaluate.py --codebook`` gives it one then.

    :param size: latents in the codebook
    :param seed: first episode's seed (default: the ``"codebook"`` episode set's)
    :param n_episodes: episodes to collect from (default: the set's)
    :param min_length: the G*_t a step needs to count as settled
    :param env_factory: builds the one evaluation env; default: :func:`evaluation_env_factory`
    :param fit_noise_scale: also set the model's ``noise_scale`` to the one of the highest evidence
        of the same episodes under the codebook (the grid
        :data:`~sb3_secbad.ppo.codebook.NOISE_SCALES`; ``fit_codebook(noise_scales=...)``)
    :param verbose: SB3's verbosity (the size, the noise scale and the seconds go to the SB3 logger
        under ``codebook/``)
    """

    def __init__(
        self,
        size: int = 1024,
        seed: Optional[int] = None,
        n_episodes: Optional[int] = None,
        min_length: int = 20,
        env_factory: Optional[Callable[[], gym.Env]] = None,
        fit_noise_scale: bool = False,
        verbose: int = 0,
    ):
        super().__init__(verbose)
        self.fit_noise_scale = bool(fit_noise_scale)
        self.size = check_positive_int("size", size)
        self.n_episodes = check_positive_int("n_episodes", n_episodes, allow_none=True)
        self.min_length = check_positive_int("min_length", min_length)
        self.seed, self.env_factory = seed, env_factory
        self._factory: Optional[Callable[[], gym.Env]] = None

    def _init_callback(self) -> None:
        if not hasattr(self.model, "fit_codebook"):
            raise ValueError(f"CodebookCallback: a SeCBAD-family model has a codebook, got {type(self.model).__name__}")
        # resolved for this model's training env now, not after the whole training
        self._factory = self.env_factory or evaluation_env_factory(self.training_env)

    def _on_step(self) -> bool:
        return True

    def _on_training_end(self) -> None:
        started = time.perf_counter()
        env = DummyVecEnv([self._factory])
        try:
            noise_scales = NOISE_SCALES if self.fit_noise_scale else None
            codebook = self.model.fit_codebook(env, self.size, self.seed, self.n_episodes, self.min_length, noise_scales)
        finally:
            env.close()
        self.logger.record("codebook/size", len(codebook))
        self.logger.record("codebook/noise_scale", self.model.noise_scale)
        self.logger.record("codebook/seconds", time.perf_counter() - started)
        self.logger.dump(self.num_timesteps)
