"""Google Congestion Control's sender logic, the RTC baseline (draft-ietf-rmcat-gcc-02, libwebrtc).

:class:`GoogleCongestionControl` turns per-packet feedback (send and arrival times, sizes) and the
loss rate into a target bitrate:

- **Delay-based.** Packets sent within ``burst_ms`` of a group's first packet form a group; for
  consecutive groups the one-way delay variation is ``d = (t_i - t_{i-1}) - (T_i - T_{i-1})`` (arrival
  and send times of each group's last packet). The trendline filter accumulates ``d``, smooths it
  (``smoothing``), and fits a least-squares slope over the last ``trendline_window`` points; the
  modified trend ``min(n, 60) * slope * threshold_gain`` goes to the overuse detector, whose threshold
  adapts (``k_up`` above it, ``k_down`` below, clamped to ``[6, 600]``, no update on outliers 15 ms past
  it). Overuse needs the trend above the threshold for more than 10 ms, twice, and not falling.
- **AIMD rate control.** Overuse: decrease to ``beta`` x the measured receive rate (once per
  ``max(RTT, 200 ms)``) and hold; underuse: hold; normal: increase, multiplicatively by
  ``increase_per_s`` per second far from the link capacity estimate, additively (about one packet per
  response time ``RTT + 100 ms``) near it; never above 1.5 x the receive rate + 10 kbps.
- **Loss-based.** Below 2% loss the loss-based rate grows by 5% per report, above 10% it is multiplied
  by ``1 - 0.5 p``; it is capped by the delay-based rate (libwebrtc), and the target is the minimum of
  the two.

Simplifications, stated: no probing, no ALR, no burst merging of groups on the arrival side; the RTT
is estimated as twice the smallest one-way delay seen (the emulator's clocks are synchronised).

:class:`GCCPolicy` wraps it with SB3's ``predict(observation, state, episode_start, deterministic)``
so evaluation code can run it like a model; it reads the feedback of the environment's last step
(``RTCEnv.last_feedback``) from a gymnasium env or a VecEnv.
"""

from typing import Any, List, Optional, Tuple

import numpy as np

from envs.rtc.env import action_from_bitrate

NORMAL, OVERUSING, UNDERUSING = 0, 1, -1
HOLD, INCREASE, DECREASE = 0, 1, 2


class GoogleCongestionControl:
    """GCC for one stream (module docstring); all rates in bit/s, times in seconds.

    :param start_bitrate: initial target (libwebrtc's default 300 kbps)
    :param min_bitrate: lowest target
    :param max_bitrate: highest target
    :param burst_ms: packet-group length (ms)
    :param trendline_window: points in the trendline regression
    :param smoothing: exponential smoothing of the accumulated delay
    :param threshold_gain: gain on the trend
    :param initial_threshold_ms: the overuse threshold's start (ms)
    :param k_up: threshold adaptation rate above the threshold
    :param k_down: threshold adaptation rate below it
    :param increase_per_s: multiplicative increase factor per second
    :param beta: multiplicative decrease factor on the receive rate
    """

    def __init__(
        self,
        start_bitrate: float = 300e3,
        min_bitrate: float = 10e3,
        max_bitrate: float = 8e6,
        burst_ms: float = 5.0,
        trendline_window: int = 20,
        smoothing: float = 0.9,
        threshold_gain: float = 4.0,
        initial_threshold_ms: float = 12.5,
        k_up: float = 0.0087,
        k_down: float = 0.039,
        increase_per_s: float = 1.08,
        beta: float = 0.85,
    ):
        if not 0 < min_bitrate <= start_bitrate <= max_bitrate:
            raise ValueError(
                "start_bitrate, min_bitrate, max_bitrate: expected 0 < min <= start <= max, "
                f"got {min_bitrate!r}, {start_bitrate!r}, {max_bitrate!r}"
            )
        if int(trendline_window) < 2:
            raise ValueError(f"trendline_window: expected an integer >= 2, got {trendline_window!r}")
        self.start_bitrate, self.min_bitrate, self.max_bitrate = float(start_bitrate), float(min_bitrate), float(max_bitrate)
        self.burst = burst_ms / 1000.0
        self.trendline_window = int(trendline_window)
        self.smoothing, self.threshold_gain = float(smoothing), float(threshold_gain)
        self.initial_threshold_ms = float(initial_threshold_ms)
        self.k_up, self.k_down = float(k_up), float(k_down)
        self.increase_per_s, self.beta = float(increase_per_s), float(beta)
        self.reset()

    def reset(self) -> None:
        """Forget everything: a new call."""
        self.delay_based = self.start_bitrate
        self.loss_based = self.start_bitrate
        self.target = self.start_bitrate
        # packet groups: (first send, last send, last arrival) of the open group and the last closed one
        self._group: Optional[List[float]] = None
        self._previous_group: Optional[List[float]] = None
        # trendline filter
        self._accumulated = 0.0
        self._smoothed = 0.0
        self._first_arrival: Optional[float] = None
        self._points: List[Tuple[float, float]] = []
        self._num_deltas = 0
        self._trend = 0.0
        # overuse detector
        self._threshold = self.initial_threshold_ms
        self._last_threshold_update: Optional[float] = None
        self._time_over_using = -1.0
        self._overuse_count = 0
        self._previous_trend = 0.0
        self.signal = NORMAL
        # rate control
        self._rate_state = HOLD
        self._last_update: Optional[float] = None
        self._last_decrease = -np.inf
        self._capacity_mean: Optional[float] = None
        self._capacity_var = 0.4
        self._min_delay = np.inf

    # -- delay-based estimator -------------------------------------------------------------------

    def _on_group_delta(self, send_delta: float, arrival_delta: float, arrival_time: float) -> None:
        """Trendline filter and overuse detector for one inter-group delta (seconds in, ms inside)."""
        delta_ms = (arrival_delta - send_delta) * 1000.0
        self._num_deltas = min(self._num_deltas + 1, 1000)
        if self._first_arrival is None:
            self._first_arrival = arrival_time
        self._accumulated += delta_ms
        self._smoothed = self.smoothing * self._smoothed + (1.0 - self.smoothing) * self._accumulated
        self._points.append(((arrival_time - self._first_arrival) * 1000.0, self._smoothed))
        if len(self._points) > self.trendline_window:
            self._points.pop(0)
        if len(self._points) == self.trendline_window:
            x, y = np.array(self._points).T
            x_centered = x - x.mean()
            denominator = float(x_centered @ x_centered)
            if denominator > 0:
                self._trend = float(x_centered @ (y - y.mean()) / denominator)
        self._detect(send_delta * 1000.0, arrival_time * 1000.0)

    def _detect(self, send_delta_ms: float, now_ms: float) -> None:
        if self._num_deltas < 2:
            self.signal = NORMAL
            return
        modified = min(self._num_deltas, 60) * self._trend * self.threshold_gain
        if modified > self._threshold:
            if self._time_over_using == -1.0:
                self._time_over_using = send_delta_ms / 2.0
            else:
                self._time_over_using += send_delta_ms
            self._overuse_count += 1
            if self._time_over_using > 10.0 and self._overuse_count > 1 and self._trend >= self._previous_trend:
                self._time_over_using, self._overuse_count = 0.0, 0
                self.signal = OVERUSING
        elif modified < -self._threshold:
            self._time_over_using, self._overuse_count = -1.0, 0
            self.signal = UNDERUSING
        else:
            self._time_over_using, self._overuse_count = -1.0, 0
            self.signal = NORMAL
        self._previous_trend = self._trend
        self._update_threshold(modified, now_ms)

    def _update_threshold(self, modified: float, now_ms: float) -> None:
        if self._last_threshold_update is None:
            self._last_threshold_update = now_ms
        if abs(modified) > self._threshold + 15.0:
            self._last_threshold_update = now_ms
            return
        k = self.k_down if abs(modified) < self._threshold else self.k_up
        elapsed = min(now_ms - self._last_threshold_update, 100.0)
        self._threshold = float(np.clip(self._threshold + k * (abs(modified) - self._threshold) * elapsed, 6.0, 600.0))
        self._last_threshold_update = now_ms

    def _on_packets(self, send_time: np.ndarray, recv_time: np.ndarray) -> bool:
        """Group the packets by send time; returns whether the detector signalled overuse."""
        overused = False
        for send, arrival in zip(send_time.tolist(), recv_time.tolist()):
            if self._group is None:
                self._group = [send, send, arrival]
                continue
            if send - self._group[0] <= self.burst:
                self._group[1] = max(self._group[1], send)
                self._group[2] = max(self._group[2], arrival)
                continue
            if self._previous_group is not None:
                send_delta = self._group[1] - self._previous_group[1]
                arrival_delta = self._group[2] - self._previous_group[2]
                self._on_group_delta(send_delta, arrival_delta, self._group[2])
                overused |= self.signal == OVERUSING
            self._previous_group, self._group = self._group, [send, send, arrival]
        return overused

    # -- rate control ----------------------------------------------------------------------------

    def _rtt(self) -> float:
        return 2.0 * self._min_delay if np.isfinite(self._min_delay) else 0.1

    def _update_capacity_estimate(self, sample: float) -> None:
        """libwebrtc's link-capacity estimate: an exponential average of the receive rate at
        decreases, with a normalised variance."""
        if self._capacity_mean is None:
            self._capacity_mean = sample
        else:
            self._capacity_mean = 0.95 * self._capacity_mean + 0.05 * sample
        normalized = (self._capacity_mean - sample) ** 2 / max(self._capacity_mean, 1.0)
        self._capacity_var = float(np.clip(0.95 * self._capacity_var + 0.05 * normalized, 0.4, 2.5))

    def _capacity_std(self) -> float:
        return float(np.sqrt(self._capacity_var * self._capacity_mean))

    def _aimd(self, overused: bool, receive_rate: float, now: float, elapsed: float) -> None:
        signal = OVERUSING if overused else self.signal
        if signal == OVERUSING:
            self._rate_state = DECREASE
        elif signal == UNDERUSING:
            self._rate_state = HOLD
        elif self._rate_state == HOLD:
            self._rate_state = INCREASE
        rate = self.delay_based
        if self._rate_state == INCREASE:
            if self._capacity_mean is not None and receive_rate > self._capacity_mean + 3.0 * self._capacity_std():
                self._capacity_mean = None  # the link got faster: forget the old estimate
            near_capacity = self._capacity_mean is not None and receive_rate > self._capacity_mean - 3.0 * self._capacity_std()
            if near_capacity:
                packet_bits = 1200.0 * 8.0
                rate += max(1000.0 * elapsed, packet_bits * elapsed / (self._rtt() + 0.1))
            else:
                rate *= self.increase_per_s ** min(elapsed, 1.0)
            if receive_rate > 0:
                rate = min(rate, 1.5 * receive_rate + 10e3)
        elif self._rate_state == DECREASE:
            if now - self._last_decrease >= max(self._rtt(), 0.2) and receive_rate > 0:
                decreased = self.beta * receive_rate
                if decreased > rate and self._capacity_mean is not None:
                    decreased = self.beta * self._capacity_mean
                rate = min(rate, decreased)
                self._update_capacity_estimate(receive_rate)
                self._last_decrease = now
            self._rate_state = HOLD
        self.delay_based = float(np.clip(rate, self.min_bitrate, self.max_bitrate))

    def update(self, send_time: np.ndarray, recv_time: np.ndarray, size: np.ndarray, loss_rate: float, now: float) -> float:
        """Take one feedback report and return the new target bitrate (bit/s).

        :param send_time: send times of the packets received since the last report (s)
        :param recv_time: their arrival times (s), in arrival order
        :param size: their sizes (bytes)
        :param loss_rate: the fraction of packets lost since the last report
        :param now: the time of the report (s)
        """
        send_time, recv_time, size = (np.asarray(v, dtype=np.float64).reshape(-1) for v in (send_time, recv_time, size))
        if not (send_time.shape == recv_time.shape == size.shape):
            raise ValueError(
                f"send_time, recv_time, size: expected equal lengths, got {send_time.shape}, {recv_time.shape}, {size.shape}"
            )
        elapsed = 0.0 if self._last_update is None else max(now - self._last_update, 0.0)
        if send_time.size:
            self._min_delay = min(self._min_delay, float(np.min(recv_time - send_time)))
            window = max(elapsed, float(recv_time[-1] - recv_time[0]), 1e-3)
            receive_rate = float(size.sum() * 8.0 / window)
        else:
            receive_rate = 0.0
        overused = self._on_packets(send_time, recv_time)
        if self._last_update is not None:
            self._aimd(overused, receive_rate, now, elapsed)
            if loss_rate > 0.10:
                self.loss_based *= 1.0 - 0.5 * loss_rate
            elif loss_rate < 0.02:
                self.loss_based *= 1.05
        self._last_update = now
        self.loss_based = float(np.clip(min(self.loss_based, self.delay_based), self.min_bitrate, self.max_bitrate))
        self.target = min(self.delay_based, self.loss_based)
        return self.target


class GCCPolicy:
    """GCC with SB3's ``predict`` interface, for evaluation next to learned models.

    :param env: the RTC environment (a gymnasium env, possibly wrapped, or a VecEnv of them); GCC
        reads each env's ``last_feedback``
    :param gcc_kwargs: arguments of :class:`GoogleCongestionControl`
    """

    def __init__(self, env, **gcc_kwargs: Any):
        self.env = env
        self.gcc_kwargs = gcc_kwargs
        self.controllers: List[GoogleCongestionControl] = []
        self._bitrate_ranges: List[Tuple[float, float]] = []

    def _attribute(self, name: str) -> List[Any]:
        if hasattr(self.env, "get_attr"):  # a VecEnv
            return self.env.get_attr(name)
        return [getattr(self.env.unwrapped, name)]

    def predict(
        self,
        observation: np.ndarray,
        state: Optional[Any] = None,
        episode_start: Optional[np.ndarray] = None,
        deterministic: bool = True,
    ) -> Tuple[np.ndarray, None]:
        """The next action of each env: GCC's target after the env's last feedback.

        :param observation: the observations (used only for their batch size)
        :param state: unused (GCC keeps its own state per env)
        :param episode_start: which envs start an episode (their controllers are reset)
        :param deterministic: unused (GCC is deterministic)
        :return: actions in ``[-1, 1]``, shaped like SB3's (a batch for a VecEnv), and ``None``
        """
        feedbacks = self._attribute("last_feedback")
        if len(self.controllers) != len(feedbacks):
            self.controllers = [GoogleCongestionControl(**self.gcc_kwargs) for _ in feedbacks]
            self._bitrate_ranges = self._attribute("bitrate_range_bps")  # fixed per env: read once
        starts = (
            np.ones(len(feedbacks), dtype=bool) if episode_start is None else np.asarray(episode_start, dtype=bool).reshape(-1)
        )
        actions = []
        for index, (feedback, controller) in enumerate(zip(feedbacks, self.controllers)):
            if starts[index % starts.size]:
                controller.reset()
            target = controller.update(
                feedback["send_time"], feedback["recv_time"], feedback["size"], feedback["loss_rate"], feedback["now"]
            )
            actions.append(action_from_bitrate(target, self._bitrate_ranges[index]))
        batch = np.stack(actions).astype(np.float32)
        return (batch if hasattr(self.env, "get_attr") else batch[0]), None
