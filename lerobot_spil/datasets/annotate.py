"""Automatic language annotation of play streams, the way CALVIN annotated its play data.

CALVIN (``calvin_agent/utils/automatic_lang_annotator_mp.py``, ``conf/lang_ann.yaml``) slides a 64-frame
window over the recorded play. A window is a *candidate* when the task oracle sees exactly one completed task
between a randomly cut start (16–31 frames in) and the window's last frame, and that task was not yet
completed 16 frames before the end (so the task ends inside the window's tail). The window then starts at
frame 0 if the task also counts from there and nothing was completed in the first 32 frames, else at the cut.
About ``eps = 1%`` of window starts are labelled, class-balanced over the tasks, each with a sentence drawn
from the training instruction table.

Difference to CALVIN, on purpose: CALVIN caps every task at ``eps · N / 34`` windows, so the labelled share
falls short of ``eps`` whenever a task is rare in the play. Here the budget ``lang_fraction · N`` is shared
out by water-filling (every class gets as many as the rarest can give, the rest goes to the others), so the
share equals the requested fraction whenever there are enough candidates, and is still as balanced as the
play allows. The collector annotates each finished play episode; a fractional budget remainder and the
per-task counts carry over from episode to episode, so balance and fraction hold over the whole dataset.
"""

from collections import Counter
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field

import numpy as np

# completed(start_info, end_info, tasks) -> set of task names the oracle sees done between the two infos.
CompletedFn = Callable[[dict, dict, Iterable[str] | None], set[str]]


@dataclass(frozen=True)
class AnnotationConfig:
    """CALVIN's annotation parameters (``conf/lang_ann.yaml``)."""

    window: int = 64  # frames of a language window
    lang_fraction: float = 0.01  # share of window starts that get a sentence (CALVIN's eps)
    prior_steps: tuple[int, int] = (16, 32)  # random cut of the window start, [low, high) frames
    end_margin: int = 16  # the task must still be undone this many frames before the window's end
    head_check: int = 32  # a full window needs nothing completed in its first head_check frames

    def __post_init__(self):
        if self.window < 2:
            raise ValueError(f"AnnotationConfig.window must be >= 2, got {self.window}")
        if not 0.0 <= self.lang_fraction <= 1.0:
            raise ValueError(f"AnnotationConfig.lang_fraction must be in [0, 1], got {self.lang_fraction}")
        low, high = self.prior_steps
        if not 0 <= low < high <= self.window:
            raise ValueError(
                f"AnnotationConfig.prior_steps must satisfy 0 <= low < high <= window, got {self.prior_steps}"
            )
        if not 0 < self.end_margin < self.window - high + 1:
            raise ValueError(
                f"AnnotationConfig.end_margin={self.end_margin} must be in (0, window - prior_steps[1] + 1)"
            )
        if not 0 < self.head_check < self.window:
            raise ValueError(f"AnnotationConfig.head_check must be in (0, window), got {self.head_check}")


@dataclass(frozen=True)
class WindowCandidate:
    """A window of one play episode in which the oracle sees exactly one completed task."""

    window_start: int  # the window start this candidate was found at (episode frame index)
    start: int  # first frame of the annotation (window_start, or window_start + prior cut)
    end: int  # last frame of the annotation, inclusive (window_start + window - 1)
    task: str


def num_window_starts(num_frames: int, window: int) -> int:
    """Number of full windows in an episode of ``num_frames`` frames."""
    return max(0, num_frames - window + 1)


def find_candidates(
    infos: Sequence[dict],
    completed: CompletedFn,
    rng: np.random.Generator,
    config: AnnotationConfig = AnnotationConfig(),
    tasks: Iterable[str] | None = None,
) -> list[WindowCandidate]:
    """Candidate windows of one episode, one per window start at most (CALVIN's test, see module doc).

    ``infos[i]`` is the env info after frame ``i``; ``tasks`` restricts which tasks may be annotated.
    """
    allowed = None if tasks is None else set(tasks)
    w = config.window
    out = []
    for s in range(num_window_starts(len(infos), w)):
        goal = s + w - 1
        prior = int(rng.integers(*config.prior_steps))
        done = completed(infos[s + prior], infos[goal], allowed)
        if len(done) != 1 or (allowed is not None and not done <= allowed):
            continue
        # the task must end in the tail of the window, not be done already end_margin frames before its end
        if completed(infos[s + prior], infos[s + w - config.end_margin], done):
            continue
        (task,) = done
        full = completed(infos[s], infos[goal], done) and not completed(infos[s], infos[s + config.head_check], None)
        out.append(WindowCandidate(window_start=s, start=s if full else s + prior, end=goal, task=task))
    return out


def balanced_allocation(available: dict[str, int], budget: int, prior_counts: Counter | None = None) -> dict[str, int]:
    """Water-filling: share ``budget`` over classes, each taking at most ``available[c]``.

    Repeatedly gives one to the class with the fewest labels so far (``prior_counts`` plus this allocation)
    that still has candidates left; ties go to the class name order, so the result is deterministic.
    """
    prior_counts = prior_counts or Counter()
    alloc = {c: 0 for c in available}
    for _ in range(budget):
        open_classes = [c for c in sorted(available) if alloc[c] < available[c]]
        if not open_classes:
            break
        c = min(open_classes, key=lambda k: prior_counts[k] + alloc[k])
        alloc[c] += 1
    return {c: n for c, n in alloc.items() if n > 0}


def select_windows(
    candidates: Sequence[WindowCandidate],
    budget: int,
    rng: np.random.Generator,
    prior_counts: Counter | None = None,
) -> list[WindowCandidate]:
    """Class-balanced choice of ``budget`` candidates (fewer if there are not enough), sorted by start."""
    by_task: dict[str, list[WindowCandidate]] = {}
    for cand in candidates:
        by_task.setdefault(cand.task, []).append(cand)
    alloc = balanced_allocation({t: len(c) for t, c in by_task.items()}, budget, prior_counts)
    chosen = []
    for task, n in sorted(alloc.items()):
        pool = by_task[task]
        chosen.extend(pool[i] for i in sorted(rng.choice(len(pool), size=n, replace=False)))
    return sorted(chosen, key=lambda c: (c.window_start, c.task))


@dataclass
class StreamAnnotator:
    """Annotates play episodes one after another, keeping the fraction and class balance over all of them.

    Its state (``counts``, ``window_starts``, ``labelled``) is what ``--resume`` restores from the language
    records already written, so a resumed collection keeps the same balance and fraction.
    """

    config: AnnotationConfig = field(default_factory=AnnotationConfig)
    counts: Counter = field(default_factory=Counter)  # labelled windows per task so far
    window_starts: int = 0  # window starts seen so far
    labelled: int = 0  # windows labelled so far

    def budget(self, num_frames: int) -> int:
        """Labels owed after an episode of ``num_frames``: the running target minus what was given.

        An episode with too few candidates leaves a debt that later episodes pay back, so the overall share
        converges to ``lang_fraction`` as long as the play holds enough single-task windows.
        """
        starts = self.window_starts + num_window_starts(num_frames, self.config.window)
        return max(0, int(round(self.config.lang_fraction * starts)) - self.labelled)

    @property
    def fraction(self) -> float:
        """Labelled share of the window starts so far."""
        return self.labelled / self.window_starts if self.window_starts else 0.0

    def annotate_episode(
        self,
        infos: Sequence[dict],
        completed: CompletedFn,
        rng: np.random.Generator,
        tasks: Iterable[str] | None = None,
    ) -> list[WindowCandidate]:
        """The windows of one finished episode to label; updates the running counts."""
        budget = self.budget(len(infos))
        candidates = find_candidates(infos, completed, rng, self.config, tasks) if budget > 0 else []
        return self.choose(candidates, len(infos), rng)

    def choose(
        self, candidates: Sequence[WindowCandidate], num_frames: int, rng: np.random.Generator
    ) -> list[WindowCandidate]:
        """The windows to label among the candidates of a finished episode of ``num_frames`` frames (as
        :func:`find_candidates` found them, possibly in another process); updates the running counts."""
        chosen = select_windows(candidates, self.budget(num_frames), rng, self.counts)
        self.window_starts += num_window_starts(num_frames, self.config.window)
        self.labelled += len(chosen)
        self.counts.update(c.task for c in chosen)
        return chosen
