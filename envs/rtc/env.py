"""SeCBAD-RTC-v0: pick a video sender's bitrate over a bottleneck link whose capacity and RTT are
piecewise stable and hidden (the paper's real-world experiment, §5.4 and appendix).

The sender, pacer, drop-tail queue and path are the packet-level model of :mod:`envs.rtc.link`. Each
step is one monitor interval of ``step_ms``; the action sets the encoder's target bitrate for it.

**Context.** The latent context is the normalised pair ``c = (log-capacity, RTT)`` in ``[0, 1]^2``,
uniform, so the capacity is log-uniform in ``capacity_kbps_range`` and the RTT uniform in
``rtt_ms_range``; segments follow :mod:`envs.segments`. The link of step ``t`` runs at
``x_t = c + N(0, noise_std^2)`` (clipped to ``[0, 1]`` before the mapping): the capacity fluctuates
around the segment's level. ``info["context"]`` is ``x_t``. With ``trace=...`` the link replays the
trace instead and ``x_t`` is the step's time-averaged capacity and RTT, normalised the same way (not
clipped); a step starts a segment when the trace segment at its start differs from the previous
step's. As with sampled contexts, the reset step is the first step of the trace ``[0, step)`` and the
first transition runs under the second, ``[step, 2 step)``.

**Action.** ``Box(-1, 1, (1,))``, mapped log-scale to ``bitrate_kbps_range`` (default 10 kbps..8 Mbps):
``target = low * (high / low) ** ((a + 1) / 2)``.

**Observation** (7 values in ``[0, 1]``, receiver statistics of the step):

0. sending rate (bytes leaving the pacer in the step), 1. short-term receiving rate (the step),
2. long-term receiving rate, 3. short-term loss rate, 4. long-term loss rate, 5. short-term
one-way delay, 6. long-term one-way delay. Rates are normalised like the action,
``log(rate / low) / log(high / low)`` clipped to ``[0, 1]``; loss rates are fractions; delays are
divided by 1 s (AlphaRTC's normalisation) and clipped to 1. Long-term values are exponential
averages with time constant ``long_term_s``. The reset observation is all zeros (nothing measured).

**Reward** (the paper's): ``2 R / C - (D - RTT / 2) - L - 1`` with ``R`` the receiving rate and ``C``
the step's mean capacity (bit/s), ``D`` the mean one-way delay of the packets received in the step and
``RTT`` the step's mean RTT (s), ``L`` the loss rate (packets lost or dropped over packets reaching
the link in the step). If no packet is received in the step, ``D`` is the age of the oldest packet in
flight, at least ``RTT / 2`` (the observation's delay is that age, or 0 with nothing in flight).

**Info.** The SeCBAD contract (``context``, ``latent_context``, ``segment_start``, ``segment_length``),
QoE figures ``receive_rate`` (bit/s), ``delay`` (s, the reward's ``D``), ``loss_rate``,
``utilization`` (``R / C``), the truth ``capacity`` (bit/s) and ``rtt`` (s), ``target_rate`` and
``send_rate`` (bit/s), ``queue_bytes`` (backlog at the step's end), and ``feedback``: the packets
received in the step (arrays ``send_time``, ``recv_time``, ``size``, ``seq``; times in s from the
episode start, in reception order) with ``loss_rate`` and ``now``, also kept as
:attr:`RTCEnv.last_feedback` for controllers such as :class:`envs.rtc.gcc.GCCPolicy`.
"""

import inspect
import math
from typing import Any, Dict, List, Optional, Sequence, Tuple, Union

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from envs.likelihood import REWARD_RESOLUTION, log_of, normal_pdf, uniform_context_grid
from envs.rtc import link
from envs.rtc.traces import LinkTrace, PathLike, load_trace
from envs.segments import SegmentProcess, check_range

#: frame size factors are log-normal with mean 1, clipped to this
MAX_FRAME_FACTOR = 4.0
_POOL_SIZE = 4096
OBSERVATION_NAMES = (
    "send_rate",
    "receive_rate_short",
    "receive_rate_long",
    "loss_short",
    "loss_long",
    "delay_short",
    "delay_long",
)


def _check_positive(name: str, value: float) -> float:
    number = float(value)
    if not np.isfinite(number) or number <= 0:
        raise ValueError(f"{name}: expected a float > 0, got {value!r}")
    return number


def log_fraction(value: float, value_range: Tuple[float, float]) -> float:
    """Where ``value > 0`` lies on the log scale of ``value_range``: 0 at its low end, 1 at its high
    end (not clipped)."""
    low, high = math.log(value_range[0]), math.log(value_range[1])
    return (math.log(value) - low) / (high - low)


def from_log_fraction(fraction: float, value_range: Tuple[float, float]) -> float:
    """The value at ``fraction`` of the log scale of ``value_range`` (inverse of :func:`log_fraction`)."""
    low, high = math.log(value_range[0]), math.log(value_range[1])
    return float(math.exp(low + fraction * (high - low)))


def bitrate_from_action(action: np.ndarray, bitrate_range_bps: Tuple[float, float]) -> float:
    """The target bitrate (bit/s) of an action in ``[-1, 1]`` (clipped): log-scale over the range."""
    value = float(np.clip(np.asarray(action, dtype=np.float64).reshape(-1)[0], -1.0, 1.0))
    return from_log_fraction((value + 1.0) / 2.0, bitrate_range_bps)


def action_from_bitrate(bitrate_bps: float, bitrate_range_bps: Tuple[float, float]) -> np.ndarray:
    """The action that asks for ``bitrate_bps`` (clipped to the range), shape ``(1,)``."""
    fraction = log_fraction(max(float(bitrate_bps), 1e-12), bitrate_range_bps)
    return np.array([np.clip(2.0 * fraction - 1.0, -1.0, 1.0)], dtype=np.float32)


# module-level samplers (not lambdas), so that the env pickles
def _standard_normal(rng: np.random.Generator, size: int) -> np.ndarray:
    return rng.standard_normal(size)


def _uniform(rng: np.random.Generator, size: int) -> np.ndarray:
    return rng.random(size)


def _uniform_context(rng: np.random.Generator) -> np.ndarray:
    """A segment's latent context: uniform on the normalised square."""
    return rng.uniform(0.0, 1.0, 2)


class _DrawPool:
    """Draws of one distribution taken from a block (one generator call per 4096 draws, a measurable
    share of a step otherwise); the stream stays a function of the reset seed.

    :param sample: ``sample(rng, size) -> array`` of fresh draws
    """

    def __init__(self, sample):
        self.sample = sample
        self.clear()

    def clear(self) -> None:
        """Forget the block (at reset)."""
        self.values, self.used = np.zeros(0), 0

    def take(self, rng: np.random.Generator, count: int) -> np.ndarray:
        """The next ``count`` draws (a view)."""
        if self.used + count > self.values.shape[0]:
            self.values, self.used = self.sample(rng, max(_POOL_SIZE, count)), 0
        taken = self.values[self.used : self.used + count]
        self.used += count
        return taken

    def give_back(self, count: int) -> None:
        """Return the last ``count`` draws unused, so that the next take starts with them."""
        self.used -= count


class RTCEnv(gym.Env):
    """Bandwidth control for real-time video over a piecewise-stable bottleneck (module docstring).

    :param step_ms: monitor interval, the length of one step (ms); AlphaRTC's gym uses 60
    :param capacity_kbps_range: capacity range of the sampled contexts (kbps), log-uniform
    :param rtt_ms_range: RTT range of the sampled contexts (ms), uniform
    :param random_loss: random loss probability per packet on the link (sampled contexts)
    :param queue_bytes: drop-tail queue size (bytes); AlphaRTC's 112,500 by default
    :param packet_bytes: largest packet payload (bytes)
    :param fps: encoder frame rate
    :param pacing_factor: pacer rate over target bitrate
    :param frame_size_noise: std of the log of the frame-size factor (0: frames exactly follow the
        target)
    :param bitrate_kbps_range: target bitrates the action maps to, log-scale (kbps)
    :param long_term_s: time constant of the long-term statistics (s)
    :param noise_std: per-step noise on the normalised context (see the module docstring)
    :param segment_distribution: see :mod:`envs.segments`
    :param segment_params: see :mod:`envs.segments`
    :param trace: a trace file (AlphaRTC JSON or MahiMahi), a :class:`LinkTrace`, or a list of them
        (each reset picks one uniformly); ``None`` samples contexts
    :param mahimahi_bin_ms: capacity bin width for MahiMahi traces (ms)
    :param trace_rtt_ms: RTT for traces that give none (MahiMahi, AlphaRTC segments without ``rtt``)
    """

    metadata = {"render_modes": []}
    #: a change counts when the capacity or the RTT moves by more than 5 % of its (log) range
    #: (``sb3_secbad.inference.effective_segmentation``)
    change_spec = {"threshold": 0.05, "period": None}

    def __init__(
        self,
        step_ms: float = 200.0,
        capacity_kbps_range: Tuple[float, float] = (200.0, 6000.0),
        rtt_ms_range: Tuple[float, float] = (20.0, 400.0),
        random_loss: float = 0.0,
        queue_bytes: float = 112_500.0,
        packet_bytes: float = 1200.0,
        fps: float = 30.0,
        pacing_factor: float = 2.5,
        frame_size_noise: float = 0.1,
        bitrate_kbps_range: Tuple[float, float] = (10.0, 8000.0),
        long_term_s: float = 1.0,
        noise_std: float = 0.02,
        segment_distribution: str = "clipped_normal",
        segment_params: Optional[Dict[str, Any]] = None,
        trace: Union[None, PathLike, LinkTrace, Sequence[Union[PathLike, LinkTrace]]] = None,
        mahimahi_bin_ms: float = 1000.0,
        trace_rtt_ms: float = 100.0,
        render_mode: Optional[str] = None,
        **unknown: Any,
    ):
        if unknown:
            allowed = sorted(inspect.signature(RTCEnv.__init__).parameters.keys() - {"self", "unknown"})
            raise ValueError(f"RTCEnv: unknown keyword arguments {sorted(unknown)}; allowed: {allowed}")
        if render_mode is not None:
            raise ValueError(f"render_mode: SeCBAD-RTC-v0 does not render, expected None, got {render_mode!r}")
        self.render_mode = None
        self.step_s = _check_positive("step_ms", step_ms) / 1000.0
        self.capacity_range_bps = tuple(v * 1000.0 for v in check_range("capacity_kbps_range", capacity_kbps_range, 1e-3))
        self.rtt_range_s = tuple(v / 1000.0 for v in check_range("rtt_ms_range", rtt_ms_range, 0.0))
        self.random_loss = float(random_loss)
        if not 0.0 <= self.random_loss < 1.0:
            raise ValueError(f"random_loss: expected a probability in [0, 1), got {random_loss!r}")
        self.queue_bytes = _check_positive("queue_bytes", queue_bytes)
        self.packet_bytes = _check_positive("packet_bytes", packet_bytes)
        self.fps = _check_positive("fps", fps)
        self.pacing_factor = _check_positive("pacing_factor", pacing_factor)
        self.frame_size_noise = float(frame_size_noise)
        if not np.isfinite(self.frame_size_noise) or self.frame_size_noise < 0:
            raise ValueError(f"frame_size_noise: expected a float >= 0, got {frame_size_noise!r}")
        self.bitrate_range_bps = tuple(v * 1000.0 for v in check_range("bitrate_kbps_range", bitrate_kbps_range, 1e-3))
        self.long_term_s = _check_positive("long_term_s", long_term_s)
        self.mahimahi_bin_ms = _check_positive("mahimahi_bin_ms", mahimahi_bin_ms)
        self.trace_rtt_ms = float(trace_rtt_ms)
        if not np.isfinite(self.trace_rtt_ms) or self.trace_rtt_ms < 0:
            raise ValueError(f"trace_rtt_ms: expected a float >= 0, got {trace_rtt_ms!r}")
        self.traces = self._load_traces(trace)

        self.process = SegmentProcess(_uniform_context, noise_std, segment_distribution, segment_params)
        self.observation_space = spaces.Box(0.0, 1.0, (len(OBSERVATION_NAMES),), np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, (1,), np.float32)
        self.latent_context_space = spaces.Box(0.0, 1.0, (2,), np.float32)
        self.context_prior = {
            "mean": np.full(2, 0.5),
            "std": np.full(2, 1.0 / np.sqrt(12.0)),
            "noise_std": self.process.noise_std,
        }

        self._long_term_weight = 1.0 - math.exp(-self.step_s / self.long_term_s)
        self.link_state = link.LinkState()
        self._normals = _DrawPool(_standard_normal)
        self._uniforms = _DrawPool(_uniform)
        self.last_feedback: Dict[str, Any] = {}
        self._reset_state()

    def _load_traces(self, trace) -> Tuple[LinkTrace, ...]:
        if trace is None:
            return ()
        items = list(trace) if isinstance(trace, (list, tuple)) else [trace]
        if not items:
            raise ValueError("trace: expected a path, a LinkTrace or a non-empty list of them, got an empty list")
        return tuple(
            item
            if isinstance(item, LinkTrace)
            else load_trace(item, mahimahi_bin_ms=self.mahimahi_bin_ms, rtt_ms=self.trace_rtt_ms)
            for item in items
        )

    def _reset_state(self) -> None:
        self._step_index = 0
        self._trace: Optional[LinkTrace] = None
        self._trace_segment = -1
        self._normals.clear()
        self._uniforms.clear()
        self._long = np.zeros(3)  # receive rate (normalised), loss, delay (normalised)

    @property
    def segment_spec(self) -> Dict[str, Any]:
        """Segment-length distribution, for ``sb3_secbad.inference.hazard_from_spec`` (with traces,
        the configured prior: the trace's own segments are not described)."""
        return self.process.segment_spec

    # -- mappings --------------------------------------------------------------------------------

    def bitrate_from_action(self, action: np.ndarray) -> float:
        """The target bitrate (bit/s) of an action in ``[-1, 1]`` (clipped)."""
        return bitrate_from_action(action, self.bitrate_range_bps)

    def action_from_bitrate(self, bitrate_bps: float) -> np.ndarray:
        """The action that asks for ``bitrate_bps`` (clipped to the bitrate range)."""
        return action_from_bitrate(bitrate_bps, self.bitrate_range_bps)

    def conditions_from_context(self, context: np.ndarray) -> Tuple[float, float]:
        """Capacity (bit/s) and RTT (s) of a normalised context (clipped to ``[0, 1]``)."""
        fraction = np.clip(np.asarray(context, dtype=np.float64), 0.0, 1.0)
        capacity = from_log_fraction(float(fraction[0]), self.capacity_range_bps)
        rtt = self.rtt_range_s[0] + fraction[1] * (self.rtt_range_s[1] - self.rtt_range_s[0])
        return capacity, rtt

    def context_from_conditions(self, capacity_bps: float, rtt_s: float) -> np.ndarray:
        """The normalised context of a capacity (bit/s) and RTT (s) (not clipped)."""
        return np.array(
            [
                log_fraction(capacity_bps, self.capacity_range_bps),
                (rtt_s - self.rtt_range_s[0]) / (self.rtt_range_s[1] - self.rtt_range_s[0]),
            ]
        )

    def _normalised_rate(self, rate_bps: float) -> float:
        if rate_bps <= 0:
            return 0.0
        return min(max(log_fraction(rate_bps, self.bitrate_range_bps), 0.0), 1.0)

    # -- gymnasium API ---------------------------------------------------------------------------

    def reset(self, *, seed: Optional[int] = None, options: Optional[dict] = None):
        super().reset(seed=seed)
        self._reset_state()
        self.link_state.reset()
        self.last_feedback = self._feedback(np.zeros((4, 0)), 0.0, 0.0)
        info: Dict[str, Any] = {}
        if self.traces:
            self._trace = self.traces[int(self.np_random.integers(len(self.traces)))]
            self._trace_step_info(info)
        else:
            self.process.reset(self.np_random)
            self.process.write_info(info)
        return np.zeros(self.observation_space.shape, dtype=np.float32), info

    def _trace_step_info(self, info: Dict[str, Any]) -> Tuple[float, float, List[Tuple[float, float, int]]]:
        """Context info of the trace's step ``self._step_index``; returns the step's mean capacity
        and RTT and its constant-conditions pieces ``(start, end, segment)`` in trace time."""
        t0 = self._step_index * self.step_s
        pieces = self._trace.intervals(t0, t0 + self.step_s)
        weights = np.array([end - start for start, end, _ in pieces])
        indices = [index for _, _, index in pieces]
        if len(pieces) == 1:
            capacity, rtt = float(self._trace.capacity_bps[indices[0]]), float(self._trace.rtt[indices[0]])
        else:
            capacity = float(weights @ self._trace.capacity_bps[indices] / weights.sum())
            rtt = float(weights @ self._trace.rtt[indices] / weights.sum())
        segment = indices[0]
        if segment != self._trace_segment:
            self._segment_length = 1
        else:
            self._segment_length += 1
        self._trace_segment = segment
        context = self.context_from_conditions(capacity, rtt).astype(np.float32)
        info["context"] = context
        info["latent_context"] = context.copy()
        info["segment_start"] = self._segment_length == 1
        info["segment_length"] = self._segment_length
        return capacity, rtt, pieces

    def _simulate(self, t0: float, t1: float, target: float, capacity: float, rtt: float, loss: float):
        """One constant-conditions piece of a step; returns its statistics and delivered packets."""
        state = self.link_state
        frames = int(math.floor(t1 * self.fps)) - int(state.istate[link.NEXT_FRAME]) + 2
        per_frame = max(1, math.ceil(MAX_FRAME_FACTOR * target / 8.0 / self.fps / self.packet_bytes))
        new_packets = max(frames, 0) * per_frame
        state.reserve(new_packets)
        if self.frame_size_noise > 0:
            sigma = self.frame_size_noise
            normals = self._normals.take(self.np_random, max(frames, 1))
            factors = np.minimum(np.exp(sigma * normals - 0.5 * sigma * sigma), MAX_FRAME_FACTOR)
        else:
            factors = np.ones(max(frames, 1))
        uniforms = self._uniforms.take(self.np_random, int(state.istate[link.N_PENDING]) + new_packets)
        n_delivered = link.simulate_interval(
            t0,
            t1,
            target,
            capacity / 8.0,
            rtt / 2.0,
            loss,
            self.queue_bytes,
            self.packet_bytes,
            self.fps,
            self.pacing_factor,
            factors,
            uniforms,
            state.fstate,
            state.istate,
            state.pending,
            state.inflight,
            state.delivered,
            state.stats,
        )
        # give back what the piece did not use, so the streams do not depend on the bounds above
        if self.frame_size_noise > 0:
            self._normals.give_back(factors.shape[0] - int(state.stats[link.FRAMES_USED]))
        self._uniforms.give_back(uniforms.shape[0] - int(state.stats[link.UNIFORMS_USED]))
        return state.stats.copy(), state.delivered[:, :n_delivered].copy()

    def step(self, action):
        if np.asarray(action).size != 1:
            raise ValueError(f"action: expected one value in [-1, 1], got shape {np.shape(action)}")
        target = self.bitrate_from_action(action)
        self._step_index += 1
        t0, t1 = (self._step_index - 1) * self.step_s, self._step_index * self.step_s
        info: Dict[str, Any] = {}
        if self._trace is not None:
            capacity, rtt, trace_pieces = self._trace_step_info(info)
            # the reset step is the trace's first step, so the step simulated over [t0, t1) of the
            # link's clock is the trace's [t0 + step, t1 + step)
            pieces = [
                (start - self.step_s, end - self.step_s, self._trace.capacity_bps[i], self._trace.rtt[i], self._trace.loss[i])
                for start, end, i in trace_pieces
            ]
        else:
            self.process.advance(self.np_random)
            self.process.write_info(info)
            capacity, rtt = self.conditions_from_context(self.process.context)
            pieces = [(t0, t1, capacity, rtt, self.random_loss)]
        totals = np.zeros(link.STATS_SIZE)
        delivered = []
        for start, end, piece_capacity, piece_rtt, piece_loss in pieces:
            stats, packets = self._simulate(start, end, target, piece_capacity, piece_rtt, piece_loss)
            totals += stats
            delivered.append(packets)
            oldest = stats[link.OLDEST_INFLIGHT_SEND]
        packets = np.concatenate(delivered, axis=1) if len(delivered) > 1 else delivered[0]

        received = totals[link.PACKETS_RECEIVED]
        arrived = totals[link.PACKETS_SENT]
        receive_rate = totals[link.BYTES_RECEIVED] * 8.0 / self.step_s
        send_rate = totals[link.BYTES_SENT] * 8.0 / self.step_s
        loss_rate = (totals[link.PACKETS_DROPPED] + totals[link.PACKETS_LOST]) / arrived if arrived > 0 else 0.0
        oldest_age = t1 - oldest if np.isfinite(oldest) else 0.0
        if received > 0:
            delay = totals[link.DELAY_SUM] / received
            observed_delay = delay
        else:
            delay = max(oldest_age, rtt / 2.0)
            observed_delay = oldest_age
        reward = self.reward_of(receive_rate, capacity, delay, rtt, loss_rate)

        short = np.array([self._normalised_rate(receive_rate), loss_rate, min(observed_delay, 1.0)])
        if self._step_index == 1:
            self._long = short.copy()
        else:
            self._long += self._long_term_weight * (short - self._long)
        observation = np.array(
            [self._normalised_rate(send_rate), short[0], self._long[0], short[1], self._long[1], short[2], self._long[2]],
            dtype=np.float32,
        )
        self.last_feedback = self._feedback(packets, float(loss_rate), t1)
        info.update(
            receive_rate=float(receive_rate),
            delay=float(delay),
            loss_rate=float(loss_rate),
            utilization=float(receive_rate / capacity),
            capacity=float(capacity),
            rtt=float(rtt),
            target_rate=float(target),
            send_rate=float(send_rate),
            queue_bytes=self.link_state.backlog_bytes(t1),
            feedback=self._feedback(packets, float(loss_rate), t1),
        )
        return observation, float(reward), False, False, info

    @staticmethod
    def reward_of(receive_rate: float, capacity: float, delay: float, rtt: float, loss_rate: float) -> float:
        """The paper's reward ``2 R / C - (D - RTT / 2) - L - 1`` (rates in bit/s, times in s)."""
        return 2.0 * receive_rate / capacity - (delay - rtt / 2.0) - loss_rate - 1.0

    # -- the reward-likelihood contract (envs.likelihood) -----------------------------------------

    def reward_given_context(self, info: Dict[str, Any], context: np.ndarray) -> float:
        """The reward the step of ``info`` would have given with its receive rate, delay and loss under
        the noisy context ``context`` (``x_t``, clipped as the link clips it): for Monte Carlo over the
        context noise.

        :param info: the step's info (``receive_rate``, ``delay``, ``loss_rate``)
        :param context: ``(2,)`` a value of ``x_t``
        """
        capacity, rtt = self.conditions_from_context(context)
        return self.reward_of(info["receive_rate"], capacity, info["delay"], rtt, info["loss_rate"])

    #: RTC declares :meth:`reward_log_likelihood`
    declares_reward_likelihood = True
    #: cells per context dimension of :meth:`context_grid` (half the default noise)
    context_grid_points = 100
    #: Gauss-Legendre nodes of the one integral the likelihood does numerically
    _QUADRATURE_NODES = 24

    def context_grid(self, n_points: Optional[int] = None) -> Tuple[np.ndarray, np.ndarray]:
        """Midpoints of ``n_points`` x ``n_points`` equal cells of the normalised square, each with
        its uniform prior mass (the reward-likelihood contract of :mod:`envs.likelihood`).

        :param n_points: cells per dimension (default :attr:`context_grid_points`)
        :return: ``(K, 2)`` contexts and ``(K,)`` log prior
        """
        return uniform_context_grid(0.0, 1.0, n_points or self.context_grid_points, dim=2)

    def reward_log_likelihood(self, reward: float, info: Dict[str, Any], contexts: np.ndarray) -> np.ndarray:
        """Log density of a step's reward given the step's receive rate ``R``, delay ``D`` and loss
        ``L`` (from ``info``) and each latent context ``c`` (the contract of :mod:`envs.likelihood`).

        ``K = r + D + L + 1 = a(x_0) + b(x_1)`` with ``a = 2 R / C(x_0)``, ``b = RTT(x_1) / 2`` and
        ``x = clip(c + N(0, noise_std^2), 0, 1)``: each of ``x_0``, ``x_1`` is a point mass at 0, one at
        1 and a normal density between, so the density of ``K`` has nine parts: both clipped (a point
        mass, read at :data:`~envs.likelihood.REWARD_RESOLUTION`), one clipped (a change of
        variables through the other), neither (a convolution, integrated numerically over the
        narrower of the two). With nothing received ``a = 0`` and only the RTT is revealed. Taking
        ``R``, ``D`` and ``L`` as given, it is the likelihood of the reward alone, a lower bound on
        what the whole transition reveals (the delays of single packets also carry the RTT).

        :param reward: the step's reward
        :param info: the step's info (``receive_rate``, ``delay``, ``loss_rate``)
        :param contexts: ``(K, 2)`` latent contexts, e.g. from :meth:`context_grid`
        :return: ``(K,)`` float64 log densities
        """
        if self.traces:
            raise ValueError("reward_log_likelihood: a replayed trace has no context process; use sampled contexts")
        contexts = np.asarray(contexts, dtype=np.float64).reshape(-1, 2)
        total = float(reward) + float(info["delay"]) + float(info["loss_rate"]) + 1.0
        received = float(info["receive_rate"])
        parts = _ClippedAxis(contexts[:, 1], self.process.noise_std, *(r / 2.0 for r in self.rtt_range_s), linear=True)
        if received <= 0.0:
            return log_of(parts.density(total))
        low, high = (2.0 * received / c for c in self.capacity_range_bps)  # a at x_0 = 0 and 1
        rates = _ClippedAxis(contexts[:, 0], self.process.noise_std, low, high, linear=False)
        density = (
            rates.p_low * parts.density(total - low)
            + rates.p_high * parts.density(total - high)
            + parts.p_low * rates.interior_density(total - parts.low)
            + parts.p_high * rates.interior_density(total - parts.high)
            + _interior_convolution(rates, parts, total, self._QUADRATURE_NODES)
        )
        return log_of(density)

    @staticmethod
    def _feedback(packets: np.ndarray, loss_rate: float, now: float) -> Dict[str, Any]:
        return {
            "send_time": packets[link.O_SEND].copy(),
            "recv_time": packets[link.O_RECV].copy(),
            "size": packets[link.O_SIZE].copy(),
            "seq": packets[link.O_SEQ].astype(np.int64),
            "loss_rate": loss_rate,
            "now": now,
        }

    def context_behaviour(self, info: Dict[str, Any]) -> float:
        """What the agent does that the context is about, on the context's scale (for case-study
        plots): the target bitrate, on the capacity's normalised log scale.

        :param info: the info of the step that led to the current state
        """
        return float(self.context_from_conditions(info["target_rate"], info["rtt"])[0])


class _ClippedAxis:
    """One context dimension's contribution to RTC's reward: ``f(clip(x, 0, 1))`` with
    ``x ~ N(context, noise_std^2)`` per context and ``f`` linear from ``low`` (at 0) to ``high`` (at 1)
    or, with ``linear=False``, geometric (``low (high / low)^x``, the term ``2 R / C``).

    :param contexts: ``(K,)`` latent values of the dimension
    """

    def __init__(self, contexts: np.ndarray, noise_std: float, low: float, high: float, linear: bool):
        self.contexts, self.std, self.low, self.high, self.linear = contexts, max(noise_std, 1e-12), low, high, linear
        self.p_low = _normal_cdf(-contexts / self.std)
        self.p_high = _normal_cdf((contexts - 1.0) / self.std)

    def inverse(self, value: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
        """The ``x`` in ``(0, 1)`` with ``f(x) = value`` (NaN where none) and ``|f'(x)|``."""
        value = np.asarray(value, dtype=np.float64)
        with np.errstate(divide="ignore", invalid="ignore"):
            if self.linear:
                x, slope = (value - self.low) / (self.high - self.low), np.full(value.shape, abs(self.high - self.low))
            else:
                log_ratio = math.log(self.high / self.low)
                x, slope = np.log(value / self.low) / log_ratio, np.abs(value * log_ratio)
        inside = (x > 0.0) & (x < 1.0)
        return np.where(inside, x, np.nan), slope

    def interior_density(self, value: np.ndarray) -> np.ndarray:
        """Density of ``f(x)`` at ``value`` from the unclipped part of ``x`` (0 outside ``f``'s range),
        per context (``value`` broadcast against the contexts)."""
        x, slope = self.inverse(value)
        return np.nan_to_num(normal_pdf(x, self.contexts, self.std) / slope, nan=0.0)

    def density(self, value: np.ndarray) -> np.ndarray:
        """Density of ``f(clip(x))`` at ``value``: the interior part and the two point masses, read at
        the reward's resolution."""
        masses = self.p_low * normal_pdf(value, self.low, REWARD_RESOLUTION)
        masses = masses + self.p_high * normal_pdf(value, self.high, REWARD_RESOLUTION)
        return masses + self.interior_density(value)

    @property
    def spread(self) -> np.ndarray:
        """``(K,)`` std of ``f(x)`` near each context to first order: the narrower one is integrated."""
        _, slope = self.inverse(self._values(np.clip(self.contexts, 0.0, 1.0)))
        return self.std * slope

    def _values(self, x: np.ndarray) -> np.ndarray:
        if self.linear:
            return self.low + x * (self.high - self.low)
        return self.low * (self.high / self.low) ** x


def _normal_cdf(z: np.ndarray) -> np.ndarray:
    return 0.5 * (1.0 + _erf(np.asarray(z, dtype=np.float64) / math.sqrt(2.0)))


_erf = np.vectorize(math.erf, otypes=[np.float64])


def _interior_convolution(first: _ClippedAxis, second: _ClippedAxis, total: float, n_nodes: int) -> np.ndarray:
    """``(K,)`` density of ``f_1(x_1) + f_2(x_2) = total`` with both ``x`` unclipped: per context, a
    Gauss-Legendre integral over the dimension whose term is the narrower (the other term's density is
    smooth on its scale), on ``context +- 8 noise_std`` within ``(0, 1)``."""
    nodes, weights = np.polynomial.legendre.leggauss(n_nodes)
    result = np.zeros(first.contexts.shape[0])
    narrow_first = first.spread <= second.spread
    for outer, inner, rows in ((first, second, narrow_first), (second, first, ~narrow_first)):
        if not rows.any():
            continue
        centre, std = outer.contexts[rows], outer.std
        low, high = np.clip(centre - 8.0 * std, 0.0, 1.0), np.clip(centre + 8.0 * std, 0.0, 1.0)
        half = (high - low) / 2.0
        x = (low + high)[:, None] / 2.0 + half[:, None] * nodes[None, :]
        outer_density = normal_pdf(x, centre[:, None], std)
        remainder = total - outer._values(x)
        inner_x, slope = inner.inverse(remainder)
        inner_density = np.nan_to_num(normal_pdf(inner_x, inner.contexts[rows, None], inner.std) / slope, nan=0.0)
        result[rows] = (half[:, None] * weights[None, :] * outer_density * inner_density).sum(axis=1)
    return result
