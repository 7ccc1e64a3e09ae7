"""segment_detection_metrics, effective_segmentation and detection_summary on hand-computed cases."""

import numpy as np
import pytest

from sb3_secbad.inference import (
    MAP_OFFSET_CLASSES,
    EpisodeTrace,
    TraceBuilder,
    detection_summary,
    effective_segmentation,
    episode_detection_counts,
    map_error_counts,
    map_error_offsets,
    map_error_summary,
    misplacement_margins,
    segment_detection_metrics,
)

T = 10
CHANGE = 4  # a true change point at step 4: true G = 1, 2, 3, 4, 1, 2, 3, 4, 5, 6


def trace(segment_start, map_length, true_length, latent_context=None):
    """An EpisodeTrace; without a latent context every true change is effective (a new value each)."""
    if latent_context is None:
        latent_context = np.cumsum(segment_start)[:, None]
    return EpisodeTrace(
        segment_start=np.asarray(segment_start),
        true_length=np.asarray(true_length),
        latent_context=np.asarray(latent_context, dtype=np.float64).reshape(len(segment_start), -1),
        map_length=np.asarray(map_length),
        reward=np.zeros(len(segment_start)),
    )


def truth(change=CHANGE):
    starts = np.zeros(T, dtype=bool)
    starts[0] = True
    if change is not None:
        starts[change] = True
    lengths = np.ones(T, dtype=int)
    for t in range(1, T):
        lengths[t] = 1 if starts[t] else lengths[t - 1] + 1
    return starts, lengths


def growing_from(*resets):
    """G*_t that restarts at 1 at each of ``resets`` (and at 0) and grows by one otherwise."""
    estimate = np.ones(T, dtype=int)
    for t in range(1, T):
        estimate[t] = 1 if t in resets else estimate[t - 1] + 1
    return estimate


def metrics(estimate, change=CHANGE, tolerance=5):
    starts, lengths = truth(change)
    return segment_detection_metrics(starts, estimate, lengths, tolerance)


def test_exact_hit():
    result = metrics(growing_from(4))
    assert (result["precision"], result["recall"], result["f1"]) == (1.0, 1.0, 1.0)
    assert (result["mean_delay"], result["false_alarms_per_100"], result["map_accuracy"]) == (0.0, 0.0, 1.0)
    assert (result["n_changes"], result["n_detections"]) == (1.0, 1.0)


def test_late_hit_inside_the_tolerance():
    # G* finds the change 3 steps late, with the right length (4 at step 7)
    estimate = growing_from()
    estimate[7:] = [4, 5, 6]
    result = metrics(estimate, tolerance=5)
    assert (result["f1"], result["mean_delay"], result["false_alarms_per_100"]) == (1.0, 3.0, 0.0)
    # steps 4, 5, 6 have G* = 5, 6, 7 instead of 1, 2, 3
    assert result["map_accuracy"] == pytest.approx(7 / 10)


def test_late_hit_outside_the_tolerance_is_a_miss_and_a_false_alarm():
    estimate = growing_from()
    estimate[7:] = [4, 5, 6]
    result = metrics(estimate, tolerance=2)
    assert (result["precision"], result["recall"], result["f1"]) == (0.0, 0.0, 0.0)
    assert np.isnan(result["mean_delay"])
    assert result["false_alarms_per_100"] == pytest.approx(100 * 1 / 10)


def test_spurious_detection_without_a_change():
    result = metrics(growing_from(6), change=None)
    # no change: recall is 1 by convention, the one detection is a false alarm
    assert (result["precision"], result["recall"], result["f1"]) == (0.0, 1.0, 0.0)
    assert result["false_alarms_per_100"] == pytest.approx(10.0)
    assert result["map_accuracy"] == pytest.approx(6 / 10)


def test_revoked_reset_counts_the_revocation_as_a_false_alarm():
    # G* restarts at the change, then takes it back (6 = the old segment grown): two detections
    estimate = growing_from(4)
    estimate[5:] = [6, 7, 8, 9, 10]
    result = metrics(estimate)
    assert (result["n_detections"], result["precision"], result["recall"]) == (2.0, 0.5, 1.0)
    assert result["f1"] == pytest.approx(2 / 3)
    assert (result["mean_delay"], result["false_alarms_per_100"]) == (0.0, 10.0)
    assert result["map_accuracy"] == pytest.approx(5 / 10)


def test_two_detections_for_one_change_match_once():
    estimate = growing_from(4, 6)
    result = metrics(estimate)
    assert (result["n_detections"], result["precision"], result["recall"], result["mean_delay"]) == (2.0, 0.5, 1.0, 0.0)
    assert result["false_alarms_per_100"] == pytest.approx(10.0)


def test_a_change_that_is_not_effective_is_no_miss():
    starts, lengths = truth()
    latent = np.full((T, 1), 1.0)  # the new segment redrew the same context (CheetahDir)
    estimate = growing_from()  # G* never restarts: nothing in the data says it should
    raw = segment_detection_metrics(starts, estimate, lengths)
    assert (raw["recall"], raw["f1"]) == (0.0, 0.0)
    effective_starts, effective_lengths = effective_segmentation(starts, latent)
    assert effective_starts.tolist() == [True] + [False] * 9
    assert effective_lengths.tolist() == list(range(1, 11))
    summary = detection_summary([trace(starts, estimate, lengths, latent)])
    assert (summary["f1_effective"], summary["map_accuracy_effective"], summary["n_changes_effective"]) == (1.0, 1.0, 0.0)
    assert (summary["f1"], summary["n_changes"]) == (0.0, 1.0)
    # a reset at the change that is not effective is a false alarm of the effective metrics
    summary = detection_summary([trace(starts, growing_from(4), lengths, latent)])
    assert (summary["f1"], summary["f1_effective"], summary["false_alarms_per_100_effective"]) == (1.0, 0.0, 10.0)


def test_effective_segmentation_thresholds_and_angles():
    starts = np.zeros(9, dtype=bool)
    starts[[0, 3, 6]] = True
    # angles: 0.05 -> 6.25 is 0.083 rad around the circle (not effective at threshold 0.2); 6.25 -> 3.0 is
    latent = np.array([0.05] * 3 + [6.25] * 3 + [3.0] * 3)
    effective, lengths = effective_segmentation(starts, latent, threshold=0.2, period=2 * np.pi)
    assert np.flatnonzero(effective).tolist() == [0, 6]
    assert lengths.tolist() == [1, 2, 3, 4, 5, 6, 1, 2, 3]
    # without the period the first change is 6.2 apart
    assert np.flatnonzero(effective_segmentation(starts, latent, threshold=0.2)[0]).tolist() == [0, 3, 6]
    # the largest per-dimension change must exceed the threshold (equal does not)
    two_d = np.array([[0.0, 0.0]] * 3 + [[0.1, 0.25]] * 3 + [[0.1, 0.51]] * 3)
    assert np.flatnonzero(effective_segmentation(starts, two_d, threshold=0.25)[0]).tolist() == [0, 6]
    # batched episodes keep their own first row
    batched, _ = effective_segmentation(np.stack([starts, starts]), np.stack([latent, latent]), 0.2, 2 * np.pi)
    assert batched.tolist() == [effective.tolist()] * 2
    with pytest.raises(ValueError, match="latent_context: expected leading shape"):
        effective_segmentation(starts, latent[:5])


def test_detection_summary_pools_the_counts_of_episodes():
    starts, lengths = truth()
    latent = np.concatenate([np.zeros((CHANGE, 1)), np.ones((T - CHANGE, 1))])
    hit = trace(starts, growing_from(4), lengths, latent)
    miss = hit.with_map_length(growing_from())
    summary = detection_summary([hit, miss])
    # 1 matched detection of 1, 1 of 2 changes found: precision 1, recall 1/2, F1 2/3
    assert (summary["precision"], summary["recall"]) == (1.0, 0.5)
    assert summary["f1"] == summary["f1_effective"] == pytest.approx(2 / 3)
    assert summary["mean_delay"] == 0.0  # over the matched detections only
    assert summary["map_accuracy"] == pytest.approx((10 + 4) / 20)
    assert detection_summary([miss])["mean_delay"] is None
    assert (summary["n_changes"], summary["n_detections"]) == (2.0, 1.0)


def test_episode_counts_are_the_effective_counts_that_the_summary_pools():
    starts, lengths = truth()
    latent = np.concatenate([np.zeros((CHANGE, 1)), np.ones((T - CHANGE, 1))])
    hit = trace(starts, growing_from(4), lengths, latent)
    late_and_spurious = hit.with_map_length(growing_from(2, 7))  # a false alarm at 2, the change found at 7
    flat = trace(starts, growing_from(4), lengths, np.zeros((T, 1)))  # no effective change: the reset is a false alarm
    counts = episode_detection_counts([hit, late_and_spurious, flat])
    # G*_t = G_t: at every step; at steps 0-1 only (1, 2, 1, 2, 3 against 1, 2, 3, 4, 1); at steps 0-3
    by_hand = [(1, 1, 1, 10, 1.0), (1, 2, 1, 10, 0.2), (0, 1, 0, 10, 0.4)]
    keys = ("n_changes", "n_detections", "n_matched", "n_steps", "map_accuracy")
    assert [tuple(count[key] for key in keys) for count in counts] == [pytest.approx(row) for row in by_hand]
    summary = detection_summary([hit, late_and_spurious, flat])
    # pooled: 2 of 2 changes, 2 of 4 detections matched
    assert summary["f1_effective"] == pytest.approx(2 * 0.5 * 1.0 / 1.5)
    assert summary["false_alarms_per_100_effective"] == pytest.approx(100 * 2 / 30)
    with pytest.raises(ValueError, match="expected EpisodeTrace objects"):
        episode_detection_counts([{"map_length": growing_from()}])


def test_a_detector_that_never_fires_scores_zero_even_with_changeless_episodes():
    """A per-episode mean would give each episode without a change recall 1 and precision 1 (F1 1)."""
    starts, lengths = truth()
    never = trace(starts, growing_from(), lengths, np.arange(T)[:, None] >= CHANGE)
    quiet_starts, quiet_lengths = truth(change=None)
    changeless = trace(quiet_starts, growing_from(), quiet_lengths)
    summary = detection_summary([never, changeless, changeless])
    assert (summary["f1"], summary["f1_effective"], summary["false_alarms_per_100"]) == (0.0, 0.0, 0.0)
    assert summary["mean_delay"] is None and summary["n_changes_effective"] == 1.0


def test_match_changes_takes_the_first_unmatched_detection_within_the_tolerance():
    from sb3_secbad.inference.metrics import detections_of, match_changes

    # 49 comes before the change at 50, 13 is taken by nothing (10 took 12), 70 is missed
    assert match_changes([10, 50, 70], [12, 13, 49, 52, 80], tolerance=5) == [2, 2, None]
    assert match_changes([10, 11], [12], tolerance=5) == [2, None]  # one detection matches once
    assert match_changes([], [3]) == [] and match_changes([4], []) == [None]
    assert detections_of(np.array([1, 2, 3, 1, 2, 5, 6])).tolist() == [3, 5]


def test_context_change_size_takes_the_largest_dimension_and_wraps_angles():
    from sb3_secbad.inference.metrics import context_change_size, effective_changes

    np.testing.assert_allclose(context_change_size(np.array([[0.0, 1.0]]), np.array([[0.5, -1.0]])), [2.0])
    np.testing.assert_allclose(context_change_size(np.array([0.1]), np.array([2 * np.pi - 0.1]), period=2 * np.pi), 0.2)
    assert effective_changes(np.array([[0.0], [0.0]]), np.array([[0.3], [0.2]]), threshold=0.25).tolist() == [True, False]


def test_trace_builder_reads_the_info_contract_one_way():
    builder = TraceBuilder()
    infos = [
        {"segment_start": True, "segment_length": 1, "latent_context": np.array([0.5])},
        {"segment_start": False, "segment_length": 2, "latent_context": np.array([0.5])},
        {"segment_start": True, "segment_length": 1, "latent_context": np.array([2.0])},
    ]
    for step, info in enumerate(infos):
        builder.add_step(info, map_length=step + 1, belief=[step, -step])
        builder.add_reward(10.0 * step)
    episode = builder.finish()
    assert episode.segment_start.tolist() == [True, False, True] and episode.true_length.tolist() == [1, 2, 1]
    assert episode.latent_context.tolist() == [[0.5], [0.5], [2.0]] and episode.map_length.tolist() == [1, 2, 3]
    assert episode.reward.tolist() == [0.0, 10.0, 20.0] and episode.extras["belief"].shape == (3, 2)
    assert episode.has_truth and episode.length == 3
    summary = detection_summary([episode])
    assert (summary["n_changes"], summary["n_detections"], summary["recall"]) == (1.0, 0.0, 0.0)
    assert detection_summary([episode.with_map_length(np.array([1, 2, 1]))])["f1"] == 1.0
    with pytest.raises(ValueError, match=r"map_length: expected shape \(3,\), got \(2,\)"):
        episode.with_map_length(np.array([1, 2]))


def test_an_env_without_the_contract_has_no_truth_and_a_partial_one_is_an_error():
    builder = TraceBuilder()
    builder.add_step({"other": 1}, map_length=1)
    builder.add_reward(1.0)
    episode = builder.finish()
    assert not episode.has_truth and np.isnan(episode.latent_context).all()
    with pytest.raises(ValueError, match="episodes: expected traces with the true segment lengths"):
        detection_summary([episode])
    with pytest.raises(ValueError, match=r"info: expected all of \['segment_start', 'segment_length', 'latent_context'\]"):
        TraceBuilder().add_step({"segment_start": True, "segment_length": 1})
    with pytest.raises(ValueError, match="episodes: expected EpisodeTrace objects, got dict"):
        detection_summary([{"segment_start": np.ones(1, bool)}])


def test_named_episode_sets_are_disjoint():
    """No episode is in two named sets: choices (validation), claims (test), the codebook and the
    training-time monitor each have episodes of their own."""
    from sb3_secbad.episodes import EPISODE_SETS
    from sb3_secbad.ppo import TrajectoryDetectionCallback

    seeds = {name: set(range(s.seed, s.seed + s.n_episodes)) for name, s in EPISODE_SETS.items()}
    names = sorted(seeds)
    for index, first in enumerate(names):
        for second in names[index + 1 :]:
            assert not seeds[first] & seeds[second], (first, second)
    callback = TrajectoryDetectionCallback()
    assert (callback.seed, callback.n_episodes) == EPISODE_SETS["monitor"] == (5000, 8)


def test_map_errors_of_a_late_hit_a_miss_and_a_false_alarm():
    starts, lengths = truth()  # true G = 1, 2, 3, 4, 1, 2, 3, 4, 5, 6
    # seen 3 steps late, with the right length: steps 4-6 place the start too early, within the tolerance
    late = growing_from()
    late[7:] = [4, 5, 6]
    assert map_error_counts(late, lengths, tolerance=5) == {"right": 7, "late": 3, "stale": 0, "early": 0}
    # at tolerance 1, only G_t <= 2 (steps 4, 5) counts as the delay; step 6 (G_t = 3) is stale
    assert map_error_counts(late, lengths, tolerance=1) == {"right": 7, "late": 2, "stale": 1, "early": 0}
    # never seen: steps 4-9 too early; G_t <= 6 at all of them, so late at tolerance 5, stale past 2 at tolerance 1
    missed = growing_from()
    assert map_error_counts(missed, lengths, tolerance=5) == {"right": 4, "late": 6, "stale": 0, "early": 0}
    assert map_error_counts(missed, lengths, tolerance=1) == {"right": 4, "late": 2, "stale": 4, "early": 0}
    # a false alarm at step 2 (the start too recent at 2, 3) and the change found at once
    assert map_error_counts(growing_from(2, 4), lengths) == {"right": 8, "late": 0, "stale": 0, "early": 2}
    # a change placed one step after its true step: G* = 1 at step 5 where G = 2, and on
    placed_after = growing_from(5)
    assert map_error_counts(placed_after, lengths) == {"right": 4, "late": 1, "stale": 0, "early": 5}
    with pytest.raises(ValueError, match="map_length, true_length: expected one shape"):
        map_error_counts(late, lengths[:-1])


def test_map_error_offsets_split_stale_and_early_by_the_distance_of_the_placed_start():
    def split(offsets):  # (stale near, stale far, early near, early far)
        assert tuple(offsets) == MAP_OFFSET_CLASSES
        return tuple(offsets.values())

    _, lengths = truth()  # true G = 1, 2, 3, 4, 1, 2, 3, 4, 5, 6: a change at step 4
    # never seen: G* = 5..10 at steps 4-9, 4 steps past the true start; at tolerance 1 steps 6-9
    # are stale (G_t > 2) and their start is 4 steps too early: far (> 1); at tolerance 4 only step 9
    # (G_t = 6 > 5) is stale, and 4 steps is near
    missed = growing_from()
    assert split(map_error_offsets(missed, lengths, tolerance=1)) == (0, 4, 0, 0)
    assert split(map_error_offsets(missed, lengths, tolerance=4)) == (1, 0, 0, 0)
    # a false alarm at step 2 (2 steps after the episode's start) and one at 8 (4 after the change)
    alarms = growing_from(2, 4, 8)
    assert map_error_counts(alarms, lengths)["early"] == 4
    assert split(map_error_offsets(alarms, lengths, tolerance=3)) == (0, 0, 2, 2)
    # a start placed 2 steps before the true one, kept to the end: stale beyond G_t = 2 at tolerance 1
    before = growing_from()
    before[4:] = np.arange(3, 9)
    assert split(map_error_offsets(before, lengths, tolerance=1)) == (0, 4, 0, 0)
    assert split(map_error_offsets(before, lengths, tolerance=2)) == (3, 0, 0, 0)
    # the split adds up to its classes, against a from-scratch count over random estimates
    rng = np.random.default_rng(0)
    estimates = rng.integers(1, 12, size=(50, T))
    full = np.broadcast_to(lengths, estimates.shape)
    for tolerance in (1, 3, 5):
        counts, offsets = map_error_counts(estimates, full, tolerance), map_error_offsets(estimates, full, tolerance)
        assert offsets["stale_near"] + offsets["stale_far"] == counts["stale"]
        assert offsets["early_near"] + offsets["early_far"] == counts["early"]
        by_hand = sum(1 for e, g in zip(estimates.ravel(), full.ravel()) if e < g and g - e > tolerance)
        assert offsets["early_far"] == by_hand
    with pytest.raises(ValueError, match="map_length, true_length: expected one shape"):
        map_error_offsets(missed, lengths[:-1])


def test_map_error_summary_pools_steps_on_the_effective_segmentation():
    starts, lengths = truth()
    # the change at 4 keeps the context: the effective segmentation has one segment (G = 1..10)
    same = np.zeros((T, 1))
    kept = trace(starts, growing_from(), lengths, latent_context=same)
    moved = trace(starts, growing_from(2, 4), lengths)
    summary = map_error_summary([kept, moved])
    offsets = {"stale_near": 0.0, "stale_far": 0.0, "early_near": 2 / 20, "early_far": 0.0}
    assert summary == pytest.approx({"right": 18 / 20, "late": 0.0, "stale": 0.0, "early": 2 / 20, **offsets})
    # right is the effective G* accuracy of detection_summary
    assert summary["right"] == pytest.approx(detection_summary([kept, moved])["map_accuracy_effective"])


def test_misplacement_margins_read_the_posterior_at_the_misplaced_steps():
    _, lengths = truth()  # true G = 1, 2, 3, 4, 1, 2, 3, 4, 5, 6
    estimate = growing_from(5)  # the change at 4 placed at 5: G* = G - 1 at steps 5-9
    posterior = np.full((T, 8), 1e-3)
    posterior[np.arange(T), np.minimum(estimate, 8) - 1] = 0.6
    posterior[9, 5] = 0.0  # step 9's true length (6) has no mass
    posterior /= posterior.sum(axis=1, keepdims=True)
    margins = misplacement_margins(posterior, estimate, lengths, tolerance=5)
    expected = [np.log(posterior[t, estimate[t] - 1] / posterior[t, lengths[t] - 1]) for t in (5, 6, 7, 8)]
    np.testing.assert_allclose(margins[:4], expected)
    assert margins[4] == np.inf and len(margins) == map_error_offsets(estimate, lengths)["early_near"]
    # a true length beyond the posterior's lengths has no mass either
    assert misplacement_margins(posterior[:, :5], estimate, lengths)[-1] == np.inf
    assert len(misplacement_margins(posterior, lengths, lengths)) == 0  # nothing misplaced
    with pytest.raises(ValueError, match="posterior, map_length, true_length: expected"):
        misplacement_margins(posterior, estimate[:-1], lengths)
