"""SeCBAD-RTC-v0: the link model against an independent simulation, physical invariants, the reward,
traces, and the GCC baseline."""

import json
import math
import pathlib

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.vec_env import DummyVecEnv

from envs.rtc import link
from envs.rtc.gcc import GCCPolicy, GoogleCongestionControl
from envs.rtc.make_traces import TRACE_FOLDER, write_traces
from envs.rtc.traces import (
    LinkTrace,
    load_alphartc_trace,
    load_mahimahi_trace,
    load_trace,
    mahimahi_timestamps,
    save_alphartc_trace,
)

SHIPPED = sorted(TRACE_FOLDER.iterdir())


# -- an independent, slow simulation of the same model -------------------------------------------


def reference_simulation(pieces, fps, packet_bytes, pacing_factor, queue_bytes, factors, uniforms):
    """Event-by-event simulation that tracks every queued packet's remaining bytes (no closed-form
    backlog), for pieces ``(t0, t1, target bit/s, capacity bytes/s, prop, loss)``.

    Returns per piece: (bytes sent, packets sent, dropped, lost, bytes received, [(send, recv, size)]).
    """
    # encoder and pacer: every packet of every piece, in send order
    packets, pacer_free, frame, used = [], 0.0, 0, 0
    for t0, t1, target, *_ in pieces:
        while frame / fps < t1:
            frame_size = target / 8.0 / fps * factors[used]
            used += 1
            count = max(1, math.ceil(frame_size / packet_bytes))
            for _ in range(count):
                send = max(frame / fps, pacer_free)
                pacer_free = send + (frame_size / count) / (pacing_factor * target / 8.0)
                packets.append([send, frame_size / count])
            frame += 1
    queue = []  # [remaining bytes, packet record], head in service
    records, clock, next_packet, next_uniform = [], 0.0, 0, 0
    results = []

    def serve_until(t, capacity, piece_start):
        nonlocal clock
        while queue and clock < t:
            head = queue[0]
            finish = clock + head[0] / capacity
            if finish <= t:
                head[1]["depart"] = finish
                head[1]["depart_piece_start"] = piece_start
                clock = finish
                queue.pop(0)
                if queue:
                    queue[0][1]["start"] = clock
            else:
                head[0] -= (t - clock) * capacity
                clock = t
        clock = max(clock, t)

    for t0, t1, target, capacity, prop, loss in pieces:
        sent = [0.0, 0, 0, 0]
        while next_packet < len(packets) and packets[next_packet][0] < t1:
            send, size = packets[next_packet]
            next_packet += 1
            serve_until(send, capacity, t0)
            sent[0] += size
            sent[1] += 1
            draw = uniforms[next_uniform]
            next_uniform += 1
            if draw < loss:
                sent[3] += 1
                continue
            if sum(item[0] for item in queue) + size > queue_bytes:
                sent[2] += 1
                continue
            record = {"send": send, "size": size, "start": send if not queue else None}
            queue.append([size, record])
            records.append(record)
        serve_until(t1, capacity, t0)
        results.append((t0, t1, prop, sent))
    # propagation with the delay of the piece a packet departs in, in-order delivery
    prop_of = {t0: prop for t0, _, prop, _ in results}
    previous = -np.inf
    for record in records:
        if "depart" not in record:
            continue
        service = record["depart"] - record["start"]
        record["recv"] = max(record["depart"] + prop_of[record["depart_piece_start"]], previous + service)
        previous = record["recv"]
    out = []
    for t0, t1, _, sent in results:
        received, delivered = 0.0, []
        for record in records:
            if "recv" not in record:
                continue
            first = record["recv"] - (record["depart"] - record["start"])
            overlap = min(record["recv"], t1) - max(first, t0)
            if overlap > 0:
                received += record["size"] * overlap / (record["depart"] - record["start"])
            if t0 < record["recv"] <= t1 or (t0 == 0 and record["recv"] == 0):
                delivered.append((record["send"], record["recv"], record["size"]))
        out.append((*sent, received, delivered))
    return out


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_link_kernel_matches_reference_simulation(seed):
    rng = np.random.default_rng(seed)
    boundaries = np.concatenate([[0.0], np.cumsum(rng.uniform(0.05, 0.4, 24))])
    pieces = []
    for t0, t1 in zip(boundaries[:-1], boundaries[1:]):
        # rates around the capacity so that queues build, drain and overflow; capacity and delay change
        capacity = float(np.exp(rng.uniform(np.log(2e4), np.log(2e5))))  # bytes/s
        target = float(capacity * 8 * rng.uniform(0.3, 2.5))
        pieces.append((float(t0), float(t1), target, capacity, float(rng.uniform(0.01, 0.2)), float(rng.choice([0.0, 0.05]))))
    factors = np.exp(0.3 * rng.standard_normal(1000))
    uniforms = rng.random(20000)
    queue_bytes = 30_000.0
    expected = reference_simulation(pieces, 30.0, 1200.0, 2.5, queue_bytes, factors, uniforms)

    state = link.LinkState(initial_rows=8)  # small: exercises the growth
    frames_used = uniforms_used = 0
    total_dropped = 0
    for (t0, t1, target, capacity, prop, loss), reference in zip(pieces, expected):
        state.reserve(2000)
        n = link.simulate_interval(
            t0,
            t1,
            target,
            capacity,
            prop,
            loss,
            queue_bytes,
            1200.0,
            30.0,
            2.5,
            factors[frames_used:],
            uniforms[uniforms_used:],
            state.fstate,
            state.istate,
            state.pending,
            state.inflight,
            state.delivered,
            state.stats,
        )
        stats = state.stats
        frames_used += int(stats[link.FRAMES_USED])
        uniforms_used += int(stats[link.UNIFORMS_USED])
        sent_bytes, sent, dropped, lost, received, delivered = reference
        assert stats[link.BYTES_SENT] == pytest.approx(sent_bytes, rel=1e-12, abs=1e-9)
        assert (stats[link.PACKETS_SENT], stats[link.PACKETS_DROPPED], stats[link.PACKETS_LOST]) == (sent, dropped, lost)
        assert stats[link.BYTES_RECEIVED] == pytest.approx(received, rel=1e-9, abs=1e-6)
        np.testing.assert_allclose(
            state.delivered[:3, :n].T[:, [0, 1, 2]], np.array(delivered).reshape(-1, 3), rtol=0, atol=1e-9
        )
        total_dropped += dropped
    assert total_dropped > 0  # the scenario does overflow the queue


# -- physical invariants ------------------------------------------------------------------------


def constant_trace(capacity_bps, rtt_s, seconds=200.0, loss=0.0):
    return LinkTrace([seconds], [capacity_bps], [rtt_s], [loss], name="constant")


def run(env, actions, seed=0):
    env.reset(seed=seed)
    infos, rewards, observations = [], [], []
    for action in actions:
        observation, reward, _, _, info = env.step(np.atleast_1d(action).astype(np.float32))
        infos.append(info)
        rewards.append(reward)
        observations.append(observation)
    return observations, rewards, infos


def constant_action(env, bitrate_bps, n):
    return [env.unwrapped.action_from_bitrate(bitrate_bps)] * n


@pytest.mark.parametrize("capacity", [2e5, 1e6, 5e6])
def test_receive_rate_never_exceeds_constant_capacity(capacity):
    env = gym.make("SeCBAD-RTC-v0", trace=constant_trace(capacity, 0.1))
    rng = np.random.default_rng(0)
    _, _, infos = run(env, rng.uniform(-1, 1, 150))
    rates = np.array([info["receive_rate"] for info in infos])
    assert np.all(rates <= capacity * (1 + 1e-9))
    assert rates.max() > 0.9 * capacity  # random actions do saturate the link sometimes


def test_receive_rate_bounded_by_recent_capacities_when_the_context_changes():
    env = gym.make("SeCBAD-RTC-v0", rtt_ms_range=(20, 200), segment_distribution="fixed", segment_params={"length": 5})
    rng = np.random.default_rng(1)
    _, _, infos = run(env, rng.uniform(-1, 1, 200))
    capacities = np.array([info["capacity"] for info in infos])
    rates = np.array([info["receive_rate"] for info in infos])
    # bytes arriving in a step were served at most two steps earlier (prop <= 100 ms, bunching <= 90 ms)
    bound = np.maximum.reduce([capacities, np.roll(capacities, 1), np.roll(capacities, 2)])
    assert np.all(rates[2:] <= bound[2:] * (1 + 1e-9))


def test_one_way_delay_at_least_half_the_rtt():
    env = gym.make("SeCBAD-RTC-v0", segment_distribution="fixed", segment_params={"length": 10})
    _, _, infos = run(env, np.random.default_rng(2).uniform(-1, 1, 200))
    floor = min(info["rtt"] for info in infos) / 2
    delays = np.concatenate([info["feedback"]["recv_time"] - info["feedback"]["send_time"] for info in infos])
    assert delays.size > 1000 and delays.min() >= floor
    # with a constant RTT, at least RTT/2 plus the packet's own transmission time
    env = gym.make("SeCBAD-RTC-v0", trace=constant_trace(1e6, 0.25))
    _, _, infos = run(env, np.random.default_rng(3).uniform(-1, 1, 100))
    for info in infos:
        feedback = info["feedback"]
        assert np.all(feedback["recv_time"] - feedback["send_time"] >= 0.125 + feedback["size"] * 8 / 1e6 - 1e-12)


def test_sender_well_below_capacity_sees_propagation_delay_and_no_loss():
    env = gym.make("SeCBAD-RTC-v0", trace=constant_trace(4e6, 0.2))
    _, _, infos = run(env, constant_action(env, 4e5, 100))
    delays = [info["delay"] for info in infos[5:]]
    assert np.all(np.abs(np.array(delays) - 0.1) <= 0.01)
    assert all(info["loss_rate"] == 0 for info in infos)
    assert np.mean([info["receive_rate"] for info in infos[5:]]) == pytest.approx(4e5, rel=0.05)


def test_sender_at_twice_capacity_fills_the_queue_and_loses_half():
    env = gym.make("SeCBAD-RTC-v0", trace=constant_trace(1e6, 0.1), frame_size_noise=0.0)
    _, _, infos = run(env, constant_action(env, 2e6, 100))
    # the queue (112.5 kB) fills at the excess rate 1 Mbit/s in about 0.9 s
    assert infos[0]["loss_rate"] == 0
    assert all(info["queue_bytes"] > 100_000 for info in infos[10:])
    assert np.mean([info["loss_rate"] for info in infos[10:]]) == pytest.approx(0.5, abs=0.03)
    assert np.mean([info["receive_rate"] for info in infos[10:]]) == pytest.approx(1e6, rel=0.01)
    # a full queue delays by its size over the rate: 112.5 kB / 125 kB/s = 0.9 s, plus RTT/2
    assert np.mean([info["delay"] for info in infos[20:]]) == pytest.approx(0.9 + 0.05, abs=0.02)


def test_queueing_delay_equals_queued_bytes_over_capacity():
    """Each packet waits for the bytes queued ahead of it at its arrival, recomputed from the
    delivered packets' records (departure = arrival - RTT/2 at a constant RTT)."""
    capacity, prop = 5e5, 0.05
    env = gym.make("SeCBAD-RTC-v0", trace=constant_trace(capacity, 2 * prop))
    rng = np.random.default_rng(4)
    _, _, infos = run(env, rng.uniform(0.0, 0.6, 150))
    send = np.concatenate([info["feedback"]["send_time"] for info in infos])
    recv = np.concatenate([info["feedback"]["recv_time"] for info in infos])
    size = np.concatenate([info["feedback"]["size"] for info in infos])
    depart = recv - prop
    rate = capacity / 8
    waits = []
    for i in range(send.size):
        ahead = depart[:i] > send[i]
        queued = np.minimum(size[:i][ahead], rate * (depart[:i][ahead] - send[i])).sum()
        np.testing.assert_allclose(depart[i] - send[i] - size[i] / rate, queued / rate, atol=1e-9)
        waits.append(queued / rate)
    assert max(waits) > 0.2  # the test covered a real queue


def test_reward_and_observation_from_info():
    env = gym.make("SeCBAD-RTC-v0")
    observations, rewards, infos = run(env, np.random.default_rng(5).uniform(-1, 1, 200))
    low, high = env.unwrapped.bitrate_range_bps

    def normalised(rate):
        return np.clip(np.log(max(rate, 1e-300) / low) / np.log(high / low), 0, 1)

    weight = 1 - np.exp(-0.2 / 1.0)
    long = None
    for observation, reward, info in zip(observations, rewards, infos):
        expected = 2 * info["receive_rate"] / info["capacity"] - (info["delay"] - info["rtt"] / 2) - info["loss_rate"] - 1
        assert reward == pytest.approx(expected, abs=1e-12)
        short = np.array([normalised(info["receive_rate"]), info["loss_rate"], min(observation[5], 1.0)])
        long = short if long is None else long + weight * (short - long)
        np.testing.assert_allclose(observation[[1, 3]], short[:2], atol=1e-6)
        np.testing.assert_allclose(observation[[2, 4, 6]], long, atol=1e-5)
        assert observation[0] == pytest.approx(normalised(info["send_rate"]), abs=1e-6)
        if info["feedback"]["seq"].size:
            assert observation[5] == pytest.approx(min(info["delay"], 1.0), abs=1e-6)
        assert info["utilization"] == pytest.approx(info["receive_rate"] / info["capacity"])
        assert env.observation_space.contains(observation)
    assert np.array(observations)[:, 3].max() > 0  # random actions do lose packets


def test_context_maps_to_capacity_and_rtt():
    env = gym.make("SeCBAD-RTC-v0", noise_std=0.0).unwrapped
    _, info = env.reset(seed=0)
    for _ in range(50):
        _, _, _, _, info = env.step(env.action_space.sample())
        capacity, rtt = info["capacity"], info["rtt"]
        assert 2e5 <= capacity <= 6e6 and 0.02 <= rtt <= 0.4
        np.testing.assert_allclose(info["context"], [np.log(capacity / 2e5) / np.log(30), (rtt - 0.02) / 0.38], atol=1e-6)
    assert env.bitrate_from_action(np.array([-1.0])) == pytest.approx(1e4)
    assert env.bitrate_from_action(np.array([1.0])) == pytest.approx(8e6)
    assert env.bitrate_from_action(env.action_from_bitrate(123456.0)) == pytest.approx(123456.0, rel=1e-6)


def test_trace_replay_segments_and_boundaries_inside_steps():
    # 0.3 s segments with 0.2 s steps: every other step straddles a capacity change
    trace = LinkTrace([0.3, 0.3], [1e6, 3e5], [0.1, 0.3], [0.0, 0.0])
    env = gym.make("SeCBAD-RTC-v0", trace=trace)
    _, info = env.reset(seed=0)
    assert info["segment_start"] and info["segment_length"] == 1
    _, _, infos = run(env, constant_action(env, 5e5, 6))
    # the reset is the trace's step [0, 0.2); step t covers [0.2 t, 0.2 (t + 1)): means weighted by the
    # time in each segment
    np.testing.assert_allclose([i["capacity"] for i in infos], [0.5 * 1e6 + 0.5 * 3e5, 3e5, 1e6] * 2)
    np.testing.assert_allclose([i["rtt"] for i in infos], [0.2, 0.3, 0.1] * 2)
    assert [i["segment_start"] for i in infos] == [False, True, True, False, True, True]


def test_trace_list_picks_per_reset():
    env = gym.make("SeCBAD-RTC-v0", trace=[constant_trace(1e6, 0.1), constant_trace(2e6, 0.1)])
    seen = set()
    for seed in range(12):
        env.reset(seed=seed)
        _, _, _, _, info = env.step(np.zeros(1, dtype=np.float32))
        seen.add(info["capacity"])
    assert seen == {1e6, 2e6}


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"step_ms": 0}, "step_ms: expected a float > 0, got 0"),
        ({"capacity_kbps_range": (600, 200)}, "capacity_kbps_range: expected finite 0.001 <= low < high, got \\(600, 200\\)"),
        ({"random_loss": 1.5}, "random_loss: expected a probability in \\[0, 1\\), got 1.5"),
        ({"queue_byte": 5}, "unknown keyword arguments \\['queue_byte'\\]; allowed: \\[.*'queue_bytes'.*\\]"),
        ({"trace": []}, "trace: expected a path, a LinkTrace or a non-empty list of them, got an empty list"),
        ({"render_mode": "human"}, "render_mode: SeCBAD-RTC-v0 does not render"),
    ],
)
def test_bad_arguments(kwargs, message):
    with pytest.raises(ValueError, match=message):
        gym.make("SeCBAD-RTC-v0", **kwargs)


def test_bad_action_shape():
    env = gym.make("SeCBAD-RTC-v0").unwrapped
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action: expected one value in \\[-1, 1\\], got shape \\(2,\\)"):
        env.step(np.zeros(2))


def test_queue_tables_grow_for_large_queues():
    env = gym.make("SeCBAD-RTC-v0", trace=constant_trace(2e5, 0.1), queue_bytes=5e6, bitrate_kbps_range=(10, 8000))
    _, _, infos = run(env, constant_action(env, 8e6, 30))
    assert infos[-1]["queue_bytes"] > 1e6
    assert env.unwrapped.link_state.inflight.shape[1] > 1024


# -- traces -------------------------------------------------------------------------------------


def test_shipped_traces_are_what_the_generator_writes(tmp_path):
    written = write_traces(tmp_path)
    assert sorted(path.name for path in written) == [path.name for path in SHIPPED]
    for path in written:
        assert path.read_text() == (TRACE_FOLDER / path.name).read_text(), path.name


@pytest.mark.parametrize("path", [p for p in SHIPPED if p.suffix == ".json"], ids=lambda p: p.name)
def test_alphartc_round_trip(path, tmp_path):
    trace = load_alphartc_trace(path)
    save_alphartc_trace(trace, tmp_path / "copy.json")
    assert (tmp_path / "copy.json").read_text() == path.read_text()
    again = load_trace(tmp_path / "copy.json")
    for field in ("durations", "capacity_bps", "rtt", "loss"):
        np.testing.assert_array_equal(getattr(again, field), getattr(trace, field))
    document = json.loads(path.read_text())
    segments = document["uplink"]["trace_pattern"]
    np.testing.assert_allclose(trace.capacity_bps, [s["capacity"] * 1000 for s in segments])
    np.testing.assert_allclose(trace.loss, [s["loss"] / 100 for s in segments])


@pytest.mark.parametrize("name", ["staircase", "random_0"])
def test_mahimahi_trace_recovers_the_capacities(name):
    """The shipped MahiMahi file, binned per second, gives the JSON trace's capacities back (to one
    1500-byte opportunity per bin) wherever the segments are whole seconds."""
    mahimahi = load_mahimahi_trace(TRACE_FOLDER / f"{name}.mahi", bin_ms=1000)
    reference = load_alphartc_trace(TRACE_FOLDER / f"{name}.json")
    assert mahimahi.total_duration == pytest.approx(round(reference.total_duration))
    stamps = mahimahi_timestamps(TRACE_FOLDER / f"{name}.mahi")
    assert np.all(np.diff(stamps) >= 0)
    if name == "staircase":
        expected = np.repeat(reference.capacity_bps, 15)
        assert np.all(np.abs(mahimahi.capacity_bps - expected) <= 1500 * 8 + 1e-6)


def test_mahimahi_bins_count_opportunities(tmp_path):
    path = tmp_path / "link.mahi"
    path.write_text("".join(f"{t}\n" for t in [1, 1, 500, 1000, 1001, 2000]))
    trace = load_mahimahi_trace(path, bin_ms=1000, rtt_ms=50)
    np.testing.assert_allclose(trace.capacity_bps, [4 * 1500 * 8, 2 * 1500 * 8])
    np.testing.assert_allclose(trace.rtt, [0.05, 0.05])
    assert trace.total_duration == 2.0


@pytest.mark.parametrize(
    "content, message",
    [
        ("", "the file is empty"),
        ("  \n", "the file is empty"),
        ('{"uplink": {"trace_pattern": [', "not valid JSON \\(line 1, column"),
        ('{"uplink": {"trace_pattern": []}}', "at least one segment"),
        (
            '{"uplink": {"trace_pattern": [{"duration": 1000, "capacity": -5}]}}',
            "segment 0: 'capacity' must be > 0 kbps, got -5",
        ),
        (
            '{"uplink": {"trace_pattern": [{"duration": 1000, "capacity": 500}, {"duration": 0, "capacity": 500}]}}',
            "segment 1: 'duration' must be > 0 ms",
        ),
        (
            '{"uplink": {"trace_pattern": [{"duration": 1000, "capacity": "fast"}]}}',
            "segment 0: 'capacity' must be a number, got 'fast'",
        ),
        (
            '{"uplink": {"trace_pattern": [{"duration": 1000, "capacity": 500, "loss": 150}]}}',
            "'loss' must be a percentage in \\[0, 100\\], got 150",
        ),
        ("10\n20\nabc\n", "line 3: expected a non-negative integer timestamp in ms, got 'abc'"),
        ("10\n5\n", "timestamps must not decrease, got 10 then 5"),
        ("0\n0\n", "the last timestamp must be > 0 ms"),
    ],
)
def test_bad_traces_give_clear_errors(tmp_path, content, message):
    path = tmp_path / "bad.trace"
    path.write_text(content)
    with pytest.raises(ValueError, match=f"trace {path}: .*{message}" if "line" not in message else message):
        load_trace(path)
    with pytest.raises(ValueError, match=message):
        gym.make("SeCBAD-RTC-v0", trace=str(path))


def test_missing_trace_file(tmp_path):
    with pytest.raises(ValueError, match="cannot read the file"):
        load_trace(tmp_path / "absent.json")


def test_env_replays_the_shipped_trace():
    env = gym.make("SeCBAD-RTC-v0", trace=str(TRACE_FOLDER / "staircase.json"), max_episode_steps=400)
    _, _, infos = run(env, constant_action(env, 3e5, 380))
    capacities = [info["capacity"] for info in infos]
    assert capacities[0] == 3e6 and capacities[80] == 1e6 and capacities[160] == 5e5 and capacities[375] == 3e6  # looped
    assert sum(info["segment_start"] for info in infos) == 5


# -- GCC ----------------------------------------------------------------------------------------


def run_gcc(trace, n_steps, **env_kwargs):
    env = gym.make("SeCBAD-RTC-v0", trace=trace, max_episode_steps=n_steps, **env_kwargs)
    policy = GCCPolicy(env)
    observation, _ = env.reset(seed=0)
    infos, start = [], True
    for _ in range(n_steps):
        action, _ = policy.predict(observation, episode_start=np.array([start]))
        start = False
        observation, _, _, _, info = env.step(action)
        infos.append(info)
    return infos


def test_gcc_converges_on_a_constant_link():
    infos = run_gcc(constant_trace(1e6, 0.1), 300)  # 60 s
    last = infos[-100:]  # the last 20 s
    assert np.mean([i["target_rate"] for i in last]) == pytest.approx(1e6, rel=0.2)
    assert np.mean([i["loss_rate"] for i in last]) < 0.01
    assert np.mean([i["delay"] for i in last]) < 0.05 + 0.1  # no standing queue: under 100 ms of queueing


def test_gcc_backs_off_after_a_capacity_drop():
    infos = run_gcc(LinkTrace([30.0, 30.0], [2e6, 5e5], [0.1, 0.1], [0.0, 0.0]), 300)
    targets = np.array([i["target_rate"] for i in infos])
    before = targets[100:150]
    assert before.mean() > 1.2e6  # it had ramped up towards 2 Mbit/s
    after = targets[150 + 15 : 150 + 50]  # from 3 s after the drop
    assert targets[150:165].min() < 1.2 * 5e5 and after.mean() < 1.2 * 5e5


def test_gcc_loss_based_controller():
    gcc = GoogleCongestionControl(start_bitrate=1e6)
    empty = np.zeros(0)
    gcc.update(empty, empty, empty, 0.0, 0.0)
    gcc.update(empty, empty, empty, 0.2, 0.2)  # 20% loss: x (1 - 0.1)
    assert gcc.loss_based == pytest.approx(0.9e6) and gcc.target == pytest.approx(0.9e6)
    gcc.update(empty, empty, empty, 0.05, 0.4)  # between 2% and 10%: hold
    assert gcc.loss_based == pytest.approx(0.9e6)
    with pytest.raises(ValueError, match="start_bitrate, min_bitrate, max_bitrate: expected 0 < min <= start <= max"):
        GoogleCongestionControl(start_bitrate=1.0)


def test_gcc_policy_on_a_vec_env():
    capacities = (2e5, 1e6, 5e6)
    vec_env = DummyVecEnv([lambda c=c: gym.make("SeCBAD-RTC-v0", trace=constant_trace(c, 0.1)) for c in capacities])
    policy = GCCPolicy(vec_env)
    observations = vec_env.reset()
    starts = np.ones(3, dtype=bool)
    for _ in range(100):
        actions, state = policy.predict(observations, episode_start=starts)
        assert actions.shape == (3, 1) and state is None and np.all(np.abs(actions) <= 1)
        observations, _, dones, _ = vec_env.step(actions)
        starts = dones
    # each env has its own controller: after 20 s the slow link has backed off, the fast one not
    targets = [controller.target for controller in policy.controllers]
    assert targets[0] < 1.2 * capacities[0] < targets[1] < targets[2]


def test_pickle_round_trip_mid_episode():
    import pickle

    env = gym.make("SeCBAD-RTC-v0", queue_bytes=50_000).unwrapped
    env.reset(seed=0)
    for _ in range(10):
        env.step(np.array([0.3], dtype=np.float32))
    clone = pickle.loads(pickle.dumps(env))
    assert clone.queue_bytes == 50_000
    for _ in range(10):
        action = np.array([0.5], dtype=np.float32)
        first, second = env.step(action), clone.step(action)
        np.testing.assert_array_equal(first[0], second[0])
        assert first[1] == second[1]


def test_trace_replay_example_writes_its_figure(tmp_path):
    import subprocess
    import sys

    script = pathlib.Path(__file__).resolve().parents[1] / "examples" / "rtc_trace_replay.py"
    result = subprocess.run(
        [sys.executable, str(script), "--out", str(tmp_path / "trace.png")], capture_output=True, text=True, timeout=300
    )
    assert result.returncode == 0, result.stderr[-2000:]
    assert "staircase.json: 374 steps" in result.stdout and "gcc" in result.stdout
    assert (tmp_path / "trace.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
