"""Language annotation (CALVIN's automatic annotator) on synthetic oracle outputs."""

from collections import Counter

import numpy as np
import pytest

from lerobot_spil.datasets.annotate import (
    AnnotationConfig,
    StreamAnnotator,
    balanced_allocation,
    find_candidates,
    num_window_starts,
    select_windows,
)


def synthetic_stream(num_frames: int, events: list[tuple[int, str]]) -> list[dict]:
    """Infos whose ``done`` counts how often each task happened up to and including that frame."""
    infos, done = [], Counter()
    by_frame = {}
    for frame, task in events:
        by_frame.setdefault(frame, []).append(task)
    for t in range(num_frames):
        done.update(by_frame.get(t, []))
        infos.append({"t": t, "done": Counter(done)})
    return infos


def synthetic_completed(start: dict, end: dict, tasks=None) -> set[str]:
    """A stand-in for TaskOracle.completed: a task is done between two infos if its count grew."""
    out = {k for k, v in end["done"].items() if v > start["done"].get(k, 0)}
    return out if tasks is None else out & set(tasks)


def test_single_event_gives_the_calvin_window_starts():
    cfg = AnnotationConfig()
    t = 200
    infos = synthetic_stream(400, [(t, "open_drawer")])
    cands = find_candidates(infos, synthetic_completed, np.random.default_rng(0), cfg)
    # the event must fall after the end-margin point (s + 48) and by the window's last frame (s + 63)
    assert [c.window_start for c in cands] == list(range(t - 63, t - 48))
    assert all(c.task == "open_drawer" for c in cands)
    # nothing happens in the first 32 frames of these windows, so each is labelled from its real start
    assert all(c.start == c.window_start and c.end == c.window_start + 63 for c in cands)
    for c in cands:
        assert c.start < t <= c.end


def test_window_start_is_cut_when_another_task_happens_in_the_head():
    # a second task inside the head of the window: the annotation starts at the random prior cut instead
    t = 200
    infos = synthetic_stream(400, [(t - 55, "turn_on_led"), (t, "open_drawer")])
    cands = find_candidates(infos, synthetic_completed, np.random.default_rng(1))
    cut = [c for c in cands if c.window_start < t - 55 <= c.window_start + 32]
    assert cut, "expected windows whose head holds the LED task"
    for c in cut:
        assert c.task == "open_drawer"
        assert 16 <= c.start - c.window_start < 32
        assert c.start >= t - 55  # the cut start never includes the other task


def test_two_tasks_close_together_are_not_candidates():
    events = [(150, "open_drawer"), (152, "turn_on_led")]
    infos = synthetic_stream(300, events)
    cands = find_candidates(infos, synthetic_completed, np.random.default_rng(0))
    # only the two windows that end between the events qualify; none holds both tasks
    assert [(c.window_start, c.task) for c in cands] == [(87, "open_drawer"), (88, "open_drawer")]
    for c in cands:
        assert sum(c.start < t <= c.end for t, _ in events) == 1


def test_task_restriction():
    infos = synthetic_stream(300, [(150, "open_drawer")])
    assert find_candidates(infos, synthetic_completed, np.random.default_rng(0), tasks={"close_drawer"}) == []


def test_balanced_allocation_water_fills():
    alloc = balanced_allocation({"a": 100, "b": 2, "c": 5}, budget=12)
    assert alloc == {"a": 5, "b": 2, "c": 5}
    # prior counts are evened out first
    alloc = balanced_allocation({"a": 100, "b": 100}, budget=6, prior_counts=Counter({"a": 4}))
    assert alloc == {"a": 1, "b": 5}
    # never more than there are candidates
    assert sum(balanced_allocation({"a": 1, "b": 1}, budget=10).values()) == 2


def test_selection_is_class_balanced_and_reproducible():
    rng = np.random.default_rng(3)
    events = []
    for k in range(30):  # "open_drawer" 9 times more often than "turn_on_led"
        events.append((100 + 100 * k, "open_drawer" if k % 10 else "turn_on_led"))
    infos = synthetic_stream(3200, events)
    cands = find_candidates(infos, synthetic_completed, rng)
    counts = Counter(c.task for c in cands)
    assert counts["open_drawer"] == 9 * counts["turn_on_led"] > 0
    chosen = select_windows(cands, 40, np.random.default_rng(5))
    chosen_counts = Counter(c.task for c in chosen)
    assert chosen_counts == {"turn_on_led": 20, "open_drawer": 20}
    again = select_windows(cands, 40, np.random.default_rng(5))
    assert again == chosen
    assert len(set(chosen)) == len(chosen)


def test_stream_annotator_reaches_the_requested_fraction():
    cfg = AnnotationConfig(lang_fraction=0.02)
    ann = StreamAnnotator(cfg)
    rng = np.random.default_rng(0)
    tasks = ["open_drawer", "close_drawer", "turn_on_led", "turn_off_led"]
    total_starts = 0
    for ep in range(6):
        n = 900 + 37 * ep
        events = [(80 + 90 * k, tasks[(k + ep) % 4]) for k in range((n - 100) // 90)]
        infos = synthetic_stream(n, events)
        chosen = ann.annotate_episode(infos, synthetic_completed, rng)
        total_starts += num_window_starts(n, cfg.window)
        # every labelled window holds its task, fully
        for c in chosen:
            assert synthetic_completed(infos[c.start], infos[c.end], None) == {c.task}
            assert c.end - c.window_start == cfg.window - 1
    assert ann.window_starts == total_starts
    assert ann.labelled == round(0.02 * total_starts)
    assert abs(ann.fraction - 0.02) < 1e-3
    assert max(ann.counts.values()) - min(ann.counts.values()) <= 1


def test_stream_annotator_pays_back_a_shortfall():
    cfg = AnnotationConfig(lang_fraction=0.05)
    ann = StreamAnnotator(cfg)
    rng = np.random.default_rng(0)
    quiet = synthetic_stream(500, [])  # no task at all: nothing to label
    assert ann.annotate_episode(quiet, synthetic_completed, rng) == []
    busy = synthetic_stream(500, [(80 + 70 * k, f"task_{k % 3}") for k in range(6)])
    ann.annotate_episode(busy, synthetic_completed, rng)
    assert ann.labelled == round(0.05 * 2 * num_window_starts(500, 64))


@pytest.mark.parametrize(
    "kwargs,match",
    [
        ({"lang_fraction": 1.5}, "lang_fraction"),
        ({"window": 1}, "window"),
        ({"prior_steps": (40, 20)}, "prior_steps"),
        ({"end_margin": 0}, "end_margin"),
    ],
)
def test_config_validation(kwargs, match):
    with pytest.raises(ValueError, match=match):
        AnnotationConfig(**kwargs)


def test_overlapping_windows_of_one_task_count_as_one_demonstration():
    """Labelling window starts gives one task completion several nearly identical language episodes; the
    demonstration count merges windows of one task and one source that overlap, and nothing else."""
    from lerobot_spil.datasets.schema import LanguageEpisodeRecord, count_demonstrations

    def rec(i, task, source, start, end):
        return LanguageEpisodeRecord(i, task, "an instruction", source, start, end)

    records = [
        rec(0, "open_drawer", "play_episode:0", 10, 73),
        rec(1, "open_drawer", "play_episode:0", 13, 76),  # the same completion, cut 3 frames later
        rec(2, "open_drawer", "play_episode:0", 70, 120),  # touches the chain above: still the same
        rec(3, "open_drawer", "play_episode:0", 150, 199),  # a second opening in the same play episode
        rec(4, "open_drawer", "play_episode:5", 12, 75),  # same frames, another play episode
        rec(5, "close_drawer", "play_episode:0", 20, 80),  # same frames, another task
    ]
    assert count_demonstrations(records) == {"close_drawer": 1, "open_drawer": 3}
    assert count_demonstrations(list(reversed(records))) == {"close_drawer": 1, "open_drawer": 3}
    assert count_demonstrations([]) == {}
