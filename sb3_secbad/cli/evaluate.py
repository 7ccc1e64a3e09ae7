"""Evaluate saved agents on seeded episodes: returns, segment detection, a case-study plot, a video.

    python evaluate.py --model secbad_ppo:logs/secbad_ppo/SeCBAD-CheetahDir-v0_1/SeCBAD-CheetahDir-v0.zip \\
                       --model ppo:logs/ppo/SeCBAD-CheetahDir-v0_1/SeCBAD-CheetahDir-v0.zip \\
                       --env SeCBAD-CheetahDir-v0 --n-episodes 10 --json results.json --plot case.png
    python evaluate.py -f logs --algo secbad_ppo --env SeCBAD-CheetahDir-v0 --exp-id 1 --load-best
    python evaluate.py --model gcc --model secbad_ppo:logs/secbad_ppo/SeCBAD-RTC-v0_1/SeCBAD-RTC-v0.zip \\
                       --env SeCBAD-RTC-v0 --n-episodes 20

Every model runs the same seeded episodes (episode ``i`` is reset with ``seed + i``). The table has
the return (mean, std) and, for SeCBAD-family models, segment detection of the trajectory posterior
the model acts on (p(G_t | tau_1:t), G*_t its most probable length) against the true segments: F1
(tolerance ``--tolerance`` steps) on effective changes ("F1 eff": changes larger than the env's
``change_spec`` threshold, which the data can reveal; a redrawn equal context is not one) and on all
changes ("F1 all"), then on effective changes the mean delay, false alarms per 100 steps and the
accuracy of G*_t, each from the counts pooled over the episodes. The JSON has every metric both ways
(``*_effective`` and raw). Each model's env is built as rl-zoo3's enjoy builds it
(``create_test_env``): with the wrappers and frozen VecNormalize statistics its run saved beside it
(a file outside rl-zoo3's layout gets the env wrapper of its ``zoo_configs/`` entry).
``--detection-bound`` adds a row ``NAME: bound`` per model: the detection, on the same episodes, of
the exact Bayesian filter over ``(G_t, c)`` that knows the env's reward function and segment-length
distribution (:mod:`envs.likelihood`; ``envs.REWARD_LIKELIHOOD_IDS`` declare it). It is
privileged, a ceiling on what the rewards reveal, not an agent. ``--hold-margin M`` adds rows
``NAME: held`` (and ``NAME: bound, held``): the detection of a G*_t read from the same posterior that
holds the current segment's start until another is more probable by ``M`` nats
(:func:`sb3_secbad.inference.held_map_length`; the policy acts on the plain MAP unless the model
holds its own reading online, ``--load-kwargs hold_margin:M``). On
SeCBAD-RTC-v0 the table adds the QoE (receive rate, one-way delay, loss, link utilisation:
per-episode means of the steps, then means over episodes), and ``gcc`` (``--model gcc`` or
``--algo gcc``, no file) runs Google Congestion Control on the same seeds; ``zero`` (``--model
zero``) sends zero actions, the do-nothing reference of a continuous-control task.
"""

import argparse
import json
import pathlib
import sys
from typing import Any, Dict, List, Optional, Tuple, Union

import numpy as np
import torch
from rl_zoo3.utils import EnvironmentName, StoreDict, create_test_env, get_model_path, get_saved_hyperparams
from stable_baselines3.common.vec_env import VecEnv

import envs
from envs.rtc.gcc import GCCPolicy
from sb3_secbad import ALGOS
from sb3_secbad.env_checker import env_attribute
from sb3_secbad.episodes import EPISODE_SETS, episode_set_name
from sb3_secbad.inference import (
    EpisodeTrace,
    Hazard,
    TraceBuilder,
    categorical_length_posterior,
    detection_summary,
    effective_hazard,
    hazard_from_spec,
    held_map_length,
)
from sb3_secbad.ppo import SeCBADPolicy
from sb3_secbad.ppo.codebook import NOISE_SCALES
from sb3_secbad.provenance import code_commit
from sb3_secbad.zoo import zoo_entries

#: heuristics that evaluate without a model file
HEURISTICS = ("gcc", "zero")


class ZeroActionPolicy:
    """The reference that sends a zero action at every step (``--model zero``): what a task gives
    an agent that does nothing, on continuous action spaces whose box holds 0.

    :param env: the VecEnv it acts in
    """

    def __init__(self, env) -> None:
        space = env.action_space
        if not hasattr(space, "low") or not np.all((space.low <= 0) & (space.high >= 0)):
            raise SystemExit(f"--model zero: expected a Box action space holding 0, got {space}")
        self.shape = space.shape

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        """Zeros, one action per env of ``observation``'s batch."""
        return np.zeros((len(observation), *self.shape), dtype=np.float32), None


RTC_ENV = "SeCBAD-RTC-v0"
#: lengths of the recorded trajectory posterior p(G_t = 1..POSTERIOR_WIDTH | tau_1:t) (the episodes' 200 steps)
POSTERIOR_WIDTH = 200
#: QoE columns of the RTC table: info key, result key, scale to the printed unit
QOE = (
    ("receive_rate", "receive_kbps", 1e-3),
    ("delay", "delay_ms", 1e3),
    ("loss_rate", "loss_pct", 100.0),
    ("utilization", "utilization_pct", 100.0),
)


def find_zoo_model(
    folder: str, algo: str, env_id: str, exp_id: int, load_best: bool, load_checkpoint: Optional[int]
) -> pathlib.Path:
    """The model file of an rl-zoo3 log folder ``folder/algo/env_id_exp_id`` (``exp_id`` 0: the
    latest), found by rl-zoo3's ``get_model_path`` (one-line errors)."""
    try:
        _, path, _ = get_model_path(exp_id, folder, algo, EnvironmentName(env_id), load_best, load_checkpoint)
    except (AssertionError, ValueError) as error:
        raise SystemExit(f"-f/--algo/--env: {error}") from None
    return pathlib.Path(path)


def saved_hyperparams(algo: str, env_id: str, path: Optional[pathlib.Path]) -> Tuple[Dict[str, Any], Optional[str]]:
    """The wrappers and normalisation a model was trained with, and the folder of its statistics.

    A model in rl-zoo3's layout has them beside it (``<run>/<env_id>/config.yml`` and
    ``vecnormalize.pkl``, read by rl-zoo3's ``get_saved_hyperparams``); for any other file the env
    wrapper comes from the algorithm's entry in ``zoo_configs/`` and no statistics are applied.
    """
    if path is not None:
        hyperparams, stats_path = get_saved_hyperparams(str(path.parent / env_id), test_mode=True)
        if stats_path is not None and hyperparams:
            return hyperparams, stats_path
    entry = zoo_entries(algo).get(env_id, {})
    hyperparams = {key: entry[key] for key in ("env_wrapper", "vec_env_wrapper", "frame_stack") if key in entry}
    if entry.get("normalize") and path is not None:
        print(f"note: no VecNormalize statistics beside {path}; its observations are not normalised", file=sys.stderr)
    return {**hyperparams, "normalize": False}, None


def make_eval_env(
    env_id: str,
    hyperparams: Dict[str, Any],
    stats_path: Optional[str],
    env_kwargs: Optional[Dict[str, Any]] = None,
    render: bool = False,
) -> VecEnv:
    """One env (a one-env VecEnv) as the model was trained on it, by rl-zoo3's ``create_test_env``: its wrappers, its
    saved VecNormalize statistics (frozen, rewards not normalised), ``env_kwargs`` on top (e.g.
    shorter segments or more noise than in training)."""
    env_kwargs = {**(env_kwargs or {}), **({"render_mode": "rgb_array"} if render else {})}
    return create_test_env(
        env_id, n_envs=1, stats_path=stats_path, should_render=False, hyperparams=dict(hyperparams), env_kwargs=env_kwargs
    )


def run_episode(
    model,
    env: VecEnv,
    seed: int,
    deterministic: bool,
    frames: Optional[list] = None,
    bound_grid: Optional[np.ndarray] = None,
    bound_likelihood: str = "exact",
) -> EpisodeTrace:
    """One seeded episode of a one-env VecEnv: its :class:`~sb3_secbad.inference.EpisodeTrace`
    (the rewards are the env's own; ``create_test_env`` never normalises them), with the extras
    ``posterior``, ``belief`` (a SeCBAD-family model's), ``behaviour`` (the env's
    ``context_behaviour``), ``qoe`` (RTC) and, with ``bound_grid``, ``bound_log_likelihood``.

    :param bound_grid: ``(K, d)`` latent contexts: also record ``bound_log_likelihood``, ``(T, K)``,
        the env's reward likelihood of each step's observation (:mod:`envs.likelihood`; row 0, the
        reset, carries none), aligned with ``map_length``
    :param bound_likelihood: the reward density ``bound_log_likelihood`` records
        (:func:`bound_log_likelihood`)
    """
    base = env.unwrapped.envs[0].unwrapped
    bound_std = parse_bound_likelihood(bound_likelihood)
    env.seed(seed)
    obs = env.reset()
    info = env.unwrapped.reset_infos[0]
    state, start = None, True
    trace = TraceBuilder(extras=("posterior", "belief", "behaviour", "qoe"))
    if bound_grid is not None:
        trace.add_extra("bound_log_likelihood", np.zeros(len(bound_grid)))
    learned = isinstance(getattr(model, "policy", None), SeCBADPolicy)
    done = False
    while not done:
        action, state = model.predict(obs, state=state, episode_start=np.array([start]), deterministic=deterministic)
        if learned:
            extras = {"belief": state.estimator.belief("map")[0][0].cpu().numpy()}
            if not state.estimator.source.predicts_sessions:  # there G*_t is not the filter's posterior's
                extras["posterior"] = state.estimator.dense_posterior(POSTERIOR_WIDTH)[0]
            trace.add_step(info, int(state.estimator.map_length()[0]), **extras)
        else:
            trace.add_step(info)
        if frames is not None:
            frames.append(env.get_images()[0])
        obs, rewards, dones, infos = env.step(action)
        info = infos[0]
        trace.add_reward(rewards[0])
        if bound_grid is not None and not dones[0]:  # the terminal step's reward follows the last G*_t
            trace.add_extra("bound_log_likelihood", bound_log_likelihood(base, rewards[0], info, bound_grid, bound_std))
        report = getattr(base, "context_behaviour", None)  # what the agent does that the context is about
        trace.add_extra("behaviour", float("nan") if report is None else report(info))
        if "receive_rate" in info:
            trace.add_extra("qoe", [info[key] for key, _, _ in QOE])
        start, done = False, bool(dones[0])
    return trace.finish()


def evaluate_model(
    model,
    algo: str,
    env: VecEnv,
    n_episodes: int,
    seed: int,
    deterministic: bool,
    tolerance: int,
    bound: bool = False,
    hold_margin: Optional[float] = None,
    bound_prior: str = "env",
):
    """Returns (and QoE, detection) of ``n_episodes`` seeded episodes (episode ``i``: seed ``seed + i``).

    :param env: the one-env VecEnv of :func:`make_eval_env`
    :param bound: also the detection of the exact reward-likelihood filter on the same episodes
        (:func:`add_bound_map_length`), under ``result["bound"]``
    :param bound_prior: the bound's segment-length prior (:func:`bound_hazard`)
    :param hold_margin: also the detection of the held G*_t with this margin (nats), under
        ``result["held"]`` (and ``result["bound"]["held"]``)
    """
    if algo == "gcc":
        model = GCCPolicy(env)
    elif algo == "zero":
        model = ZeroActionPolicy(env)
    grid, log_prior = check_bound_env(env) if bound else (None, None)
    prior = bound_hazard(env, bound_prior) if bound else None
    episodes = []
    for index in range(n_episodes):
        episodes.append(run_episode(model, env, seed + index, deterministic, bound_grid=grid))
        if bound:
            add_bound_map_length(episodes[-1], log_prior, prior)
    returns = np.array([e.reward.sum() for e in episodes])
    result: Dict[str, Any] = {
        "return_mean": float(returns.mean()),
        "return_std": float(returns.std()),
        "returns": returns.tolist(),
    }
    if episodes[0].extras["qoe"].size:
        per_episode = np.array([e.extras["qoe"].mean(axis=0) for e in episodes])
        for column, (_, key, scale) in enumerate(QOE):
            result[key] = float(per_episode[:, column].mean() * scale)
    change_spec = env_attribute(env.unwrapped.envs[0], "change_spec")
    # detection needs the truth of the SeCBAD info contract (an env without it gets returns only)
    learned = isinstance(getattr(model, "policy", None), SeCBADPolicy) and all(e.has_truth for e in episodes)
    if learned:
        # no episode had a detection: the mean delay is undefined (None, JSON null)
        result.update(detection_of(episodes, tolerance, change_spec))
    if bound:
        result["bound"] = detection_of(episodes, tolerance, change_spec, "bound_map_length")
    if hold_margin is not None:
        for episode in episodes:
            add_held_map_length(episode, hold_margin)
        if learned and all("held_map_length" in episode.extras for episode in episodes):  # a posterior was recorded
            result["held"] = {"margin": hold_margin, **detection_of(episodes, tolerance, change_spec, "held_map_length")}
        if bound:
            held_bound = detection_of(episodes, tolerance, change_spec, "held_bound_map_length")
            result["bound"]["held"] = {"margin": hold_margin, **held_bound}
    return result, episodes


def check_bound_env(env: VecEnv) -> Tuple[np.ndarray, np.ndarray]:
    """The context grid and log prior of an env that declares the reward-likelihood contract of
    :mod:`envs.likelihood` (a one-line error for one that does not)."""
    base = env.unwrapped.envs[0].unwrapped
    if not getattr(base, "declares_reward_likelihood", False):
        name = base.spec.id if base.spec is not None else type(base).__name__
        raise SystemExit(
            f"--detection-bound: {name} declares no reward likelihood; envs with one: {list(envs.REWARD_LIKELIHOOD_IDS)}"
        )
    if getattr(base, "traces", None):
        raise SystemExit("--detection-bound: a replayed RTC trace has no context process to bound; use sampled contexts")
    return base.context_grid()


def parse_bound_likelihood(text: str) -> Union[None, str, float]:
    """The bound's reward density from its name: ``"exact"`` (the env's, :mod:`envs.likelihood`;
    returned as ``None``), ``"gaussian"`` (a normal density of the exact conditional mean and std;
    ``"moment"``) or ``"gaussian:STD"`` (of the exact mean and the constant ``STD``; the float).
    The Gaussian readings are diagnostics of how precise a Gaussian reward model must be."""
    if text == "exact":
        return None
    if text == "gaussian":
        return "moment"
    name, _, value = str(text).partition(":")
    try:
        std = float(value) if name == "gaussian" else float("nan")
    except ValueError:
        std = float("nan")
    if not (np.isfinite(std) and std > 0):
        raise SystemExit(f"--bound-likelihood: expected 'exact', 'gaussian' or 'gaussian:STD' with STD > 0, got {text!r}")
    return std


def bound_log_likelihood(base, reward: float, info: Dict[str, Any], grid: np.ndarray, std: Union[None, str, float]):
    """``(K,)`` the bound's log density of a step's reward on the context grid: the env's exact one
    (``std=None``) or its Gaussian reading (``gaussian_reward_log_likelihood``) of the conditional
    std (``"moment"``) or of a constant std (see :func:`parse_bound_likelihood`)."""
    if std is None:
        return base.reward_log_likelihood(reward, info, grid)
    if not hasattr(base, "gaussian_reward_log_likelihood"):
        raise SystemExit(f"--bound-likelihood: {type(base).__name__} has no Gaussian reading; use 'exact'")
    return base.gaussian_reward_log_likelihood(reward, info, grid, None if std == "moment" else std)


#: the segment-length priors of the bound: the env's drawn segments, or its effective ones
BOUND_HAZARDS = ("env", "effective")


def bound_hazard(env: VecEnv, kind: str = "env") -> Hazard:
    """The bound's segment-length prior: ``"env"``, the exact hazard of the segments the env draws
    (its ``segment_spec``: the exact model of G_t); ``"effective"``, the Monte-Carlo hazard of its
    *effective* segments (a segment that redraws its predecessor's context within ``change_spec``
    merges into it: CheetahDir redraws its direction half of the time), the prior of the segments
    the rewards can reveal and the detection metrics score."""
    base = env.unwrapped.envs[0].unwrapped
    if kind not in BOUND_HAZARDS:
        raise SystemExit(f"--bound-hazard: expected one of {list(BOUND_HAZARDS)}, got {kind!r}")
    if kind == "env":
        return hazard_from_spec(base.segment_spec)
    process, change_spec = base.process, base.change_spec
    return effective_hazard(process.sample_duration, process.sample_context, change_spec["threshold"], change_spec["period"])


def add_bound_map_length(episode: EpisodeTrace, log_prior: np.ndarray, hazard: Hazard) -> None:
    """Run the exact filter over ``(G_t, c)`` on the env's context grid over the rewards of an episode
    recorded by :func:`run_episode` with ``bound_grid``: its G*_t becomes the extra
    ``bound_map_length`` (the ``(T, K)`` likelihood is dropped). What an observer that knows the reward function and the
    segment-length distribution detects; privileged: it reads the env's reward function and ``info``
    quantities (velocities, received rate) that the agent sees only through its observation.

    :param log_prior: ``(K,)`` log prior of the env's context grid (:func:`check_bound_env`)
    :param hazard: the segment-length prior (:func:`bound_hazard`)
    """
    posterior = categorical_length_posterior(episode.extras.pop("bound_log_likelihood"), hazard, log_prior)
    episode.extras["bound_posterior"] = posterior
    episode.extras["bound_map_length"] = posterior.argmax(axis=1) + 1


def detection_of(episodes: List[EpisodeTrace], tolerance: int, change_spec, estimate: str = "map_length") -> Dict[str, Any]:
    """Detection metrics of the episodes' G*_t: ``map_length``, the model's trajectory posterior,
    or the extra named ``estimate`` (``bound_map_length``: the bound of :func:`add_bound_map_length`;
    the ``held_*`` of :func:`add_held_map_length`)."""
    if estimate != "map_length":
        episodes = [e.with_map_length(e.extras[estimate]) for e in episodes]
    return detection_summary(episodes, tolerance, change_spec)


def add_held_map_length(episode: EpisodeTrace, margin: float) -> None:
    """The held G*_t (:func:`sb3_secbad.inference.held_map_length`) of the episode's trajectory
    posterior (extra ``held_map_length``) and of its bound's (``held_bound_map_length``), where recorded."""
    extras = episode.extras
    if len(extras["posterior"]):
        extras["held_map_length"] = held_map_length(extras["posterior"], margin)
    if "bound_posterior" in extras:
        extras["held_bound_map_length"] = held_map_length(extras["bound_posterior"], margin)


BOUND_NOTE = (
    "bound: the exact Bayesian filter over (G_t, c) that knows the reward function and the segment-length "
    "distribution, on the same episodes; privileged (it reads the env's reward function and info quantities "
    "such as the torso velocity or the received rate): what the rewards reveal, not an agent"
)


def table_rows(results: Dict[str, Dict[str, Any]]) -> Dict[str, Dict[str, Any]]:
    """The printed rows: each model, its held G*_t (``NAME: held``), then its detection bound
    (``NAME: bound``, ``NAME: bound, held``; no return of their own) where measured."""
    rows = {}
    for name, result in results.items():
        rows[name] = result
        if "held" in result:
            rows[f"{name}: held"] = result["held"]
        if "bound" in result:
            rows[f"{name}: bound"] = result["bound"]
            if "held" in result["bound"]:
                rows[f"{name}: bound, held"] = result["bound"]["held"]
    return rows


def case_study_plot(path: str, traces: Dict[str, EpisodeTrace]) -> None:
    """The paper's case-study figure for one episode: context vs behaviour, belief, G*_t; on RTC a
    fourth row with the one-way delay each agent caused (the paper's latency row)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    first = next(iter(traces.values()))
    with_delay = first.extras["qoe"].size > 0
    figure, axes = plt.subplots(4 if with_delay else 3, 1, figsize=(10, 10.5 if with_delay else 8), sharex=True)
    axes[0].plot(first.latent_context[:, 0], color="k", lw=2, label="true context")
    delay_column = [key for key, _, _ in QOE].index("delay")
    for index, (name, trace) in enumerate(traces.items()):
        color = f"C{index}"  # one colour per model in every row
        axes[0].plot(trace.extras["behaviour"], lw=1, color=color, label=f"{name}: behaviour")
        if trace.extras["belief"].size:
            # every latent dimension in the model's colour, one legend entry per model
            for dim in range(trace.extras["belief"].shape[1]):
                label = f"{name}: belief means ({trace.extras['belief'].shape[1]} dims)" if dim == 0 else None
                axes[1].plot(trace.extras["belief"][:, dim], lw=1, color=color, alpha=0.7, label=label)
            axes[2].plot(trace.map_length, "--", lw=1, color=color, label=f"{name}: $G^*_t$")
        if with_delay:
            axes[3].plot(trace.extras["qoe"][:, delay_column] * 1e3, lw=1, color=color, label=name)
    axes[2].plot(first.true_length, color="k", lw=1, label="true $G_t$")
    axes[0].set_ylabel("context / behaviour")
    axes[1].set_ylabel("belief mean")
    axes[2].set_ylabel("segment length")
    if with_delay:
        axes[3].set_ylabel("one-way delay (ms)")
        axes[3].set_yscale("log")
    axes[-1].set_xlabel("step t")
    for axis in axes:
        if axis.get_legend_handles_labels()[0]:
            axis.legend(fontsize=7, loc="upper left")
    figure.tight_layout()
    figure.savefig(path, dpi=120)


def write_video(path: str, model, env_id: str, run, seed: int, deterministic: bool, env_kwargs=None) -> None:
    if env_id == RTC_ENV:
        raise SystemExit(f"--video: {RTC_ENV} has nothing to render; use --plot for its case-study figure")
    try:
        env = make_eval_env(env_id, *run, env_kwargs=env_kwargs, render=True)
        frames: list = []
        run_episode(model, env, seed, deterministic, frames)
    except Exception as error:  # MuJoCo raises different errors per missing GL backend
        raise SystemExit(
            f"--video: rendering failed ({type(error).__name__}: {error}). MuJoCo needs an offscreen GL "
            "backend: set MUJOCO_GL=egl (GPU) or MUJOCO_GL=osmesa (install libosmesa6)."
        ) from error
    import imageio

    imageio.mimsave(path, frames, fps=env.metadata.get("render_fps", 20))


def load_model(algo: str, path: pathlib.Path, env: VecEnv, load_kwargs: Optional[Dict[str, Any]] = None):
    """Load a saved model and check that it was trained on the spaces of ``env`` (the env of
    :func:`make_eval_env`; one-line errors).

    :param load_kwargs: attributes of the algorithm replaced at load (SB3's ``load(**kwargs)``), e.g.
        ``likelihood_temperature`` of a SeCBAD-family model; with them the model is loaded with
        ``env`` (a setting such as ``trajectory_hazard="effective"`` is derived from the env)
    """
    if not path.exists():
        raise SystemExit(f"model file not found: {path}")
    try:
        model = ALGOS[algo].load(path, device="cpu", **({"env": env, **load_kwargs} if load_kwargs else {}))
    except Exception as error:  # a corrupt zip raises zipfile, pickle or torch errors
        raise SystemExit(f"cannot load {path} as {algo}: {type(error).__name__}: {error}") from None
    if model.observation_space != env.observation_space or model.action_space != env.action_space:
        env_id = env.unwrapped.envs[0].spec.id
        raise SystemExit(
            f"{path} was trained on other spaces than {env_id} with the {algo} wrapper: "
            f"model {model.observation_space} / {model.action_space}, env {env.observation_space} / {env.action_space}"
        )
    return model


def check_codebook_arguments(codebook: int, fit_noise_scale: bool) -> None:
    """One-line errors for ``--codebook K`` and ``--fit-noise-scale`` (here and in the benchmarks)."""
    if codebook < 0:
        raise SystemExit(f"--codebook: expected a number of latents >= 0 (0: none), got {codebook}")
    if fit_noise_scale and not codebook:
        raise SystemExit("--fit-noise-scale: the scale is fitted with the codebook; give --codebook K too")


def fit_codebook(model, env: VecEnv, size: int, fit_noise_scale: bool = False) -> Dict[str, Any]:
    """Give a SeCBAD-family model a codebook of ``size`` latents from its own episodes
    (:meth:`~sb3_secbad.ppo.SeCBADPPO.fit_codebook`, on the ``"codebook"`` episode set), with a
    one-line error for a model that has no belief; with ``fit_noise_scale``, also the noise scale
    of the highest evidence on those episodes (the grid :data:`~sb3_secbad.ppo.codebook.NOISE_SCALES`).

    :return: what a results JSON records of the fit: the noise scale and its evidence per scale
        where fitted, else nothing
    """
    if not hasattr(model, "fit_codebook"):
        raise SystemExit(f"--codebook: a SeCBAD-family model has a codebook, got {type(model).__name__}")
    model.fit_codebook(env, size, noise_scales=NOISE_SCALES if fit_noise_scale else None)
    if not fit_noise_scale:
        return {}
    evidence = ", ".join(f"{scale:.3g}: {value:.1f}" for scale, value in model.noise_scale_evidence.items())
    print(f"noise scale {model.noise_scale:.3g} (log evidence per scale: {evidence})")
    return {"noise_scale": model.noise_scale, "noise_scale_evidence": model.noise_scale_evidence}


def load_with_env(algo: str, env_id: str, path: pathlib.Path, load_kwargs: Optional[Dict[str, Any]] = None):
    """A saved model and the one-env VecEnv it was trained on (:func:`saved_hyperparams`,
    :func:`make_eval_env`, :func:`load_model`): what a benchmark of one saved model starts from.

    :return: ``(model, env)``
    """
    env = make_eval_env(env_id, *saved_hyperparams(algo, env_id, path))
    return load_model(algo, path, env, load_kwargs), env


def split_label(item: str) -> Tuple[Optional[str], str]:
    """``LABEL=ALGO:PATH`` as ``(LABEL, "ALGO:PATH")``; ``(None, item)`` without a label (a label
    holds no ``/`` or ``:``, so a path with ``=`` in it is not taken for one)."""
    label, separator, rest = item.partition("=")
    if separator and label and not set(label) & set("/:"):
        return label, rest
    return None, item


def parse_models(args) -> List[Tuple[str, pathlib.Path]]:
    """The ``(algo, path)`` of every model to evaluate (path ``None`` for a heuristic); labels of
    ``--model LABEL=ALGO:PATH`` are collected in ``args.labels``, one per model (``None``: none)."""
    models, args.labels = [], []
    for labelled in args.model or []:
        label, item = split_label(labelled)
        args.labels.append(label)
        if item in HEURISTICS:
            models.append((item, None))
            continue
        if ":" not in item:
            raise SystemExit(f"--model: expected ALGO:PATH with ALGO in {sorted(ALGOS)}, got {item!r}")
        algo, path = item.split(":", 1)
        models.append((algo, pathlib.Path(path)))
    if args.algo in HEURISTICS and not args.folder:
        models.append((args.algo, None))
        args.labels.append(None)
    elif args.folder:
        if not args.algo:
            raise SystemExit("-f/--folder needs --algo")
        models.append(
            (args.algo, find_zoo_model(args.folder, args.algo, args.env, args.exp_id, args.load_best, args.load_checkpoint))
        )
        args.labels.append(None)
    if not models:
        raise SystemExit("give --model ALGO:PATH (repeatable) or -f FOLDER --algo ALGO --env ENV")
    for algo, path in models:
        if algo == "gcc" and args.env != RTC_ENV:
            raise SystemExit(f"--model/--algo {algo}: GCC controls the bitrate of {RTC_ENV}, not {args.env}")
        if algo not in ALGOS and algo not in HEURISTICS:
            raise SystemExit(f"--model/--algo: expected one of {sorted(ALGOS) + list(HEURISTICS)}, got {algo!r}")
    return models


def model_names(models: List[Tuple[str, Optional[pathlib.Path]]]) -> List[str]:
    """A distinct table name per model: the algorithm, then as much of the path as it takes
    (``algo:stem``, ``algo:folder/stem``, ``algo:path``), ``#i`` for a model given twice."""

    def levels(algo: str, path: Optional[pathlib.Path]) -> List[str]:
        if path is None:
            return [algo] * 4
        return [algo, f"{algo}:{path.stem}", f"{algo}:{path.parent.name}/{path.stem}", f"{algo}:{path}"]

    candidates = [levels(algo, path) for algo, path in models]
    for level in range(4):
        names = [options[level] for options in candidates]
        if len(set(names)) == len(names):
            return names
    return [f"{name} #{index + 1}" for index, name in enumerate(names)]


def main(argv: Optional[List[str]] = None) -> Dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument(
        "--model", action="append", help="[LABEL=]ALGO:PATH of a saved model (repeat to compare; LABEL names its table row)"
    )
    parser.add_argument("-f", "--folder", help="rl-zoo3 log folder")
    parser.add_argument("--algo", help="algorithm of the zoo run")
    parser.add_argument("--env", required=True, help="environment id")
    parser.add_argument("--exp-id", type=int, default=0, help="zoo run id (0: the latest)")
    parser.add_argument("--load-best", action="store_true", help="the zoo run's best_model.zip")
    parser.add_argument("--load-checkpoint", type=int, help="the zoo run's checkpoint at this many steps")
    parser.add_argument(
        "--env-kwargs",
        type=str,
        nargs="+",
        action=StoreDict,
        default={},
        help='keyword arguments of the env, as rl-zoo3\'s (e.g. segment_params:"dict(mean=40, std=10, min_length=10)")',
    )
    parser.add_argument(
        "--load-kwargs",
        type=str,
        nargs="+",
        action=StoreDict,
        default={},
        help="algorithm attributes replaced when each model is loaded, e.g. likelihood_temperature:0.5",
    )
    parser.add_argument("--n-episodes", type=int, help="episodes to run (default 10)")
    parser.add_argument("--seed", type=int, help="seed of the first episode (default 0)")
    parser.add_argument(
        "--episodes",
        choices=sorted(EPISODE_SETS),
        help="a named episode set instead of --seed/--n-episodes: validation (seeds 100-119, where settings are "
        "chosen), test (seeds 10000-10049, for reports) or codebook (seeds 3000-3019, what --codebook builds from)",
    )
    parser.add_argument("--deterministic", action="store_true", help="the mode of each action distribution")
    parser.add_argument("--tolerance", type=int, default=5, help="detection tolerance (steps)")
    parser.add_argument(
        "--detection-bound",
        action="store_true",
        help="a row per model with the detection of the exact filter that knows the reward function, on the "
        "model's episodes (privileged: a ceiling, not an agent)",
    )
    parser.add_argument(
        "--bound-hazard",
        default="env",
        choices=BOUND_HAZARDS,
        help="the bound's segment-length prior: the env's drawn segments (exact for G_t) or its effective ones "
        "(Monte Carlo; where a segment can redraw its predecessor's context, the prior of what the rewards reveal)",
    )
    parser.add_argument(
        "--hold-margin",
        type=float,
        help="also rows with a G*_t that holds the current start until another is more probable by this many nats",
    )
    parser.add_argument(
        "--codebook",
        type=int,
        default=0,
        help="SeCBAD-family models: score the trajectory posterior's candidates exactly under the decoder on a "
        "codebook of this many latents, the model's own settled beliefs on the codebook episodes (seeds "
        "3000-3019; sb3_secbad.ppo.codebook); 0: Eq. 6 as trained",
    )
    parser.add_argument(
        "--fit-noise-scale",
        action="store_true",
        help="with --codebook: also set the trajectory posterior's noise_scale (a factor on the decoders' std) to "
        "the one of highest evidence on the codebook episodes (sb3_secbad.ppo.codebook.fit_noise_scale)",
    )
    parser.add_argument(
        "--num-threads",
        type=int,
        default=1,
        help="torch threads (default 1: the small networks gain nothing from more, and lose much beside other work; "
        "-1: torch's default)",
    )
    parser.add_argument("--json", help="write the results as JSON here")
    parser.add_argument("--markdown", help="write the table as Markdown here (for a results page)")
    parser.add_argument("--plot", help="write the case-study figure of the first episode here (PNG)")
    parser.add_argument("--video", help="write a video of the first episode of the first model here (MP4/GIF)")
    args = parser.parse_args(argv)
    if args.episodes is not None:
        if args.seed is not None or args.n_episodes is not None:
            raise SystemExit(f"--episodes {args.episodes}: gives the seeds and the count; drop --seed and --n-episodes")
        args.seed, args.n_episodes = EPISODE_SETS[args.episodes]
    args.seed = 0 if args.seed is None else args.seed
    args.n_episodes = 10 if args.n_episodes is None else args.n_episodes
    if args.num_threads > 0:
        torch.set_num_threads(args.num_threads)
    for option in ("json", "markdown", "plot", "video"):
        target = getattr(args, option)
        if target and not pathlib.Path(target).resolve().parent.is_dir():
            raise SystemExit(f"--{option}: folder of {target} does not exist")
    check_codebook_arguments(args.codebook, args.fit_noise_scale)
    if args.hold_margin is not None and not args.hold_margin >= 0:
        raise SystemExit(f"--hold-margin: expected a margin >= 0 (nats), got {args.hold_margin}")
    if args.env not in envs.ENV_IDS:
        raise SystemExit(f"--env: expected one of {sorted(envs.ENV_IDS)}, got {args.env!r}")

    results, first_traces = {}, {}
    models = parse_models(args)
    names = [label or name for label, name in zip(args.labels, model_names(models))]
    if len(set(names)) < len(names):
        raise SystemExit(f"--model: two models share a table name ({names}); give each LABEL=ALGO:PATH")
    for (algo, path), name in zip(models, names):
        run = saved_hyperparams(algo, args.env, path)
        env = make_eval_env(args.env, *run, env_kwargs=args.env_kwargs)
        model = None if path is None else load_model(algo, path, env, args.load_kwargs)
        fitted = fit_codebook(model, env, args.codebook, args.fit_noise_scale) if args.codebook else {}
        results[name], episodes = evaluate_model(
            model,
            algo,
            env,
            args.n_episodes,
            args.seed,
            args.deterministic,
            args.tolerance,
            args.detection_bound,
            args.hold_margin,
            args.bound_hazard,
        )
        env.close()
        results[name].update(fitted)
        first_traces[name] = episodes[0]
        if args.video and len(results) == 1:
            write_video(args.video, model, args.env, run, args.seed, args.deterministic, args.env_kwargs)

    columns = [
        "return_mean",
        "return_std",
        "f1_effective",
        "f1",
        "mean_delay_effective",
        "false_alarms_per_100_effective",
        "map_accuracy_effective",
    ]
    headers = ["return", "std", "F1 eff", "F1 all", "delay", "FA/100", "G* acc"]
    if args.env == RTC_ENV:
        columns += [key for _, key, _ in QOE]
        headers += ["recv kbps", "OWD ms", "loss %", "util %"]
    title = f"{args.env}, {args.n_episodes} episodes, seeds {args.seed}..{args.seed + args.n_episodes - 1}"
    print(title)
    rows = table_rows(results)
    width = max(28, *(len(name) + 2 for name in rows))
    print(f"{'model':<{width}}" + "".join(f"{h:>10}" for h in headers))
    for name, result in rows.items():
        cells = [f"{result[c]:>10.2f}" if result.get(c) is not None else f"{'-':>10}" for c in columns]
        print(f"{name:<{width}}" + "".join(cells))
    if args.detection_bound:
        print(BOUND_NOTE)
    if args.markdown:
        lines = [f"{title}, {'deterministic' if args.deterministic else 'stochastic'} actions", ""]
        lines += ["| model | " + " | ".join(headers) + " |", "|---" * (len(headers) + 1) + "|"]
        for name, result in rows.items():
            cells = [f"{result[c]:.2f}" if result.get(c) is not None else "-" for c in columns]
            lines.append(f"| `{name}` | " + " | ".join(cells) + " |")
        if args.detection_bound:
            lines += ["", BOUND_NOTE]
        pathlib.Path(args.markdown).write_text("\n".join(lines) + "\n")
    if args.json:
        # the code that evaluated (the checkout of this script, ``-dirty`` where tracked files differ)
        commit = code_commit()
        summary = {
            "env": args.env,
            "seed": args.seed,
            "n_episodes": args.n_episodes,
            "episodes": episode_set_name(args.seed, args.n_episodes),
            "load_kwargs": args.load_kwargs,
            "codebook": args.codebook,
            "fit_noise_scale": args.fit_noise_scale,
            "commit": commit,
            "results": results,
        }
        pathlib.Path(args.json).write_text(json.dumps(summary, indent=2))
    if args.plot:
        case_study_plot(args.plot, first_traces)
        print(f"wrote {args.plot}")
    return results


if __name__ == "__main__":
    main(sys.argv[1:])
