"""Per-sub-env inference state of a policy that acts in a batch of envs (lerobot-eval's vector env).

``lerobot-eval --eval.batch_size=B`` steps B sub-envs together and hands the policy one batch per step, but
each sub-env moves on to its next instruction on its own schedule (a CALVIN chain advances when its subtask is
done). A policy with memory — queued actions, a plan, a recurrent hidden state, a latent goal, step counters —
must keep that memory per sub-env and forget it only for the sub-env whose instruction changed; otherwise a
subtask change in one sub-env cuts the others off in the middle of a skill, and a batched evaluation no longer
gives what B separate evaluations give.

:class:`RolloutState` holds that memory as batched tensors indexed by sub-env (one tensor per named slot, the
sub-envs along a batch dimension of the slot's choosing, so recurrent hidden states ``(layers, B, H)`` and
LSTM ``(h, c)`` pairs fit as they are) with a per-slot mask of the sub-envs holding a value, plus a per-sub-env
action queue. A policy asks which sub-envs need work (an empty queue, a plan that is due), runs its networks
once on exactly those (all of them in the usual lock-step case: sub-envs that start together stay in step until
one of them is reset alone) and writes the results back.
"""

from collections.abc import Callable, Sequence

import numpy as np
import torch
from torch import Tensor

State = Tensor | tuple[Tensor, ...]  # a slot value: one tensor, or a tuple of tensors (an LSTM's (h, c))
Envs = np.ndarray | Tensor | Sequence[int] | None  # sub-envs: indices, a (B,) bool mask, or None for all


class NonFiniteOutputError(ValueError):
    """A policy produced NaN or inf during a rollout (diverged or corrupt weights, or non-finite inputs)."""


def _map(value: State, fn) -> State:
    return tuple(fn(v) for v in value) if isinstance(value, tuple) else fn(value)


class RolloutState:
    """Memory of a policy across the steps of a batched rollout, kept per sub-env.

    Usage, once per ``select_action`` call: :meth:`begin_step` with the sub-envs' instructions (it resets the
    sub-envs whose instruction changed, and everything when the batch size changes), then :meth:`get` /
    :meth:`put` slots and :meth:`mark` / :meth:`steps_since` events for the sub-envs that need new values,
    :meth:`push_actions` / :meth:`pop_actions` for queued actions, and :meth:`end_step`. :meth:`clear` forgets
    everything (the policy's ``reset()``).

    Sub-envs are given as indices, a (B,) bool mask or None (all); they come back as numpy index arrays. The
    bookkeeping (masks, counters) lives in numpy, so a step costs microseconds; only the slot tensors live on
    the policy's device. A slot read for sub-envs of which only some hold a value gives zeros for the others,
    which is the initial state of a recurrent net; :meth:`holds` tells which sub-envs hold a value.
    """

    def __init__(self):
        self.clear()

    def clear(self) -> None:
        """Forget every sub-env's state (start of a new rollout)."""
        self.num_envs = 0
        self.tasks: list[str] | None = None
        self.rollout_step = 0  # steps counted by end_step since clear(): lerobot-eval's step of the rollout
        self.task_steps = np.zeros(0, dtype=np.int64)  # per sub-env: steps since its instruction began
        self._values: dict[str, State] = {}
        self._batch_dims: dict[str, int] = {}
        self._held: dict[str, np.ndarray] = {}  # per slot: (B,) bool, which sub-envs hold a value
        self._marks: dict[str, np.ndarray] = {}  # per event: (B,) task step of its last mark, -1 for none
        self._queue: Tensor | None = None  # (B, T, action_dim) queued chunks
        self._queued = np.zeros(0, dtype=np.int64)  # per sub-env: actions left in its queue

    # ------------------------------------------------------------------------------------------- step / reset

    def begin_step(self, tasks: Sequence[str]) -> np.ndarray:
        """Start a step of all sub-envs with their current instructions.

        Sub-envs whose instruction differs from the previous step's are reset (all of them on the first step
        and when the number of sub-envs changes). Returns the (B,) bool mask of the sub-envs reset here.
        """
        tasks = list(tasks)
        if self.tasks is None or len(tasks) != self.num_envs:
            rollout_step = self.rollout_step if self.tasks is not None else 0
            self.clear()
            self.rollout_step = rollout_step
            self.num_envs = len(tasks)
            self.task_steps = np.zeros(self.num_envs, dtype=np.int64)
            self._queued = np.zeros(self.num_envs, dtype=np.int64)
            fresh = np.ones(self.num_envs, dtype=bool)
        elif tasks == self.tasks:
            fresh = np.zeros(self.num_envs, dtype=bool)
        else:
            fresh = np.array([new != old for new, old in zip(tasks, self.tasks, strict=True)])
            self.reset_envs(fresh)
        self.tasks = tasks
        return fresh

    def end_step(self, steps: int = 1) -> None:
        """Count the step that :meth:`begin_step` started: ``steps`` actions handed to every sub-env (one from
        a queue, or a whole chunk)."""
        self.rollout_step += steps
        self.task_steps += steps

    def reset_envs(self, envs: Envs) -> None:
        """Forget the state of some sub-envs; the others keep theirs."""
        idx = self.indices(envs)
        if len(idx) == 0:
            return
        for name in list(self._values):
            self.forget(name, idx)
        for marks in self._marks.values():
            marks[idx] = -1
        self._queued[idx] = 0
        self.task_steps[idx] = 0

    # ------------------------------------------------------------------------------------------------- slots

    def holds(self, name: str, envs: Envs = None) -> np.ndarray:
        """Bool per sub-env of ``envs`` (all: (B,)): which of them hold a value for slot ``name``."""
        held = self._held.get(name)
        idx = self.indices(envs)
        return np.zeros(len(idx), dtype=bool) if held is None else held[idx]

    def get(self, name: str, envs: Envs = None) -> State | None:
        """Slot ``name`` for the sub-envs ``envs``, gathered along the slot's batch dimension in that order; None
        when none of them holds a value. Sub-envs without a value read as zeros. With all sub-envs in order the
        stored value itself is returned (no copy): do not modify it in place."""
        idx = self.indices(envs)
        held = self._held.get(name)
        if held is None or not held[idx].any():
            return None
        value, dim = self._values[name], self._batch_dims[name]
        if self._all(idx):
            return value
        return _map(value, lambda v: v.index_select(dim, torch.from_numpy(idx).to(v.device)))

    def put(self, name: str, value: State, envs: Envs = None, batch_dim: int = 0) -> None:
        """Store ``value`` (sub-envs ``envs`` along ``batch_dim``, in that order) as slot ``name`` of those
        sub-envs. The slot's shape and batch dimension are fixed by its first value."""
        idx = self.indices(envs)
        parts = value if isinstance(value, tuple) else (value,)
        for v in parts:
            if v.shape[batch_dim] != len(idx):
                raise ValueError(
                    f"slot {name!r}: value of shape {tuple(v.shape)} has {v.shape[batch_dim]} entries along dim "
                    f"{batch_dim}, expected one per sub-env given ({len(idx)})"
                )
        if name in self._batch_dims and self._batch_dims[name] != batch_dim:
            raise ValueError(f"slot {name!r} holds sub-envs along dim {self._batch_dims[name]}, not {batch_dim}")
        if name not in self._values:
            self._batch_dims[name] = batch_dim
            self._held[name] = np.zeros(self.num_envs, dtype=bool)
            if not self._all(idx):

                def empty(v: Tensor) -> Tensor:
                    shape = list(v.shape)
                    shape[batch_dim] = self.num_envs
                    return v.new_zeros(shape)

                self._values[name] = _map(value, empty)
        if self._all(idx):
            self._values[name] = value
        else:
            # Out of place: a value handed out by get() (e.g. a hidden state a network still reads) stays intact.
            stored = self._values[name]
            stored_parts = stored if isinstance(stored, tuple) else (stored,)
            where = torch.from_numpy(idx).to(stored_parts[0].device)
            merged = tuple(
                s.index_copy(batch_dim, where, v.to(s.dtype)) for s, v in zip(stored_parts, parts, strict=True)
            )
            self._values[name] = merged if isinstance(stored, tuple) else merged[0]
        self._held[name][idx] = True

    def forget(self, name: str, envs: Envs = None) -> None:
        """Drop slot ``name`` of the sub-envs ``envs`` (their entries become zeros, :meth:`holds` False)."""
        if name not in self._values:
            return
        idx = self.indices(envs)
        if len(idx) == 0:
            return
        dim = self._batch_dims[name]
        if self._all(idx) or not self._held[name][np.setdiff1d(np.arange(self.num_envs), idx)].any():
            del self._values[name], self._held[name], self._batch_dims[name]  # nobody holds it: as never set
            return
        where = torch.from_numpy(idx)
        self._values[name] = _map(self._values[name], lambda v: v.index_fill(dim, where.to(v.device), 0))
        self._held[name][idx] = False

    # ------------------------------------------------------------------------------------------------ events

    def mark(self, name: str, envs: Envs = None) -> None:
        """Record that event ``name`` (e.g. a replan) happens for the sub-envs ``envs`` at this step."""
        marks = self._marks.setdefault(name, np.full(self.num_envs, -1, dtype=np.int64))
        idx = self.indices(envs)
        marks[idx] = self.task_steps[idx]

    def steps_since(self, name: str, envs: Envs = None) -> np.ndarray:
        """Steps since event ``name`` was last marked, per sub-env of ``envs``; -1 where it never was since the
        sub-env's last reset."""
        idx = self.indices(envs)
        marks = self._marks.get(name)
        if marks is None:
            return np.full(len(idx), -1, dtype=np.int64)
        return np.where(marks[idx] < 0, -1, self.task_steps[idx] - marks[idx])

    # ------------------------------------------------------------------------------------------ action queue

    def envs_needing_actions(self) -> np.ndarray:
        """Indices of the sub-envs whose action queue is empty."""
        return np.flatnonzero(self._queued == 0)

    def push_actions(self, envs: Envs, actions: Tensor) -> None:
        """Queue a chunk ``actions`` (len(envs), T, action_dim) for sub-envs whose queue is empty."""
        idx = self.indices(envs)
        if (self._queued[idx] > 0).any():
            busy = idx[self._queued[idx] > 0].tolist()
            raise RuntimeError(f"push_actions: sub-envs {busy} still hold queued actions")
        if actions.ndim != 3 or actions.shape[0] != len(idx):
            raise ValueError(
                f"push_actions: chunk of shape {tuple(actions.shape)}, expected ({len(idx)}, T, action_dim)"
            )
        if self._all(idx):
            self._queue = actions
        else:
            if self._queue is None or self._queue.shape[1:] != actions.shape[1:]:
                if self._queue is not None and (self._queued > 0).any():
                    raise ValueError(
                        f"push_actions: chunk shape {tuple(actions.shape[1:])} differs from the queued chunks' "
                        f"{tuple(self._queue.shape[1:])}"
                    )
                self._queue = actions.new_zeros(self.num_envs, *actions.shape[1:])
            where = torch.from_numpy(idx).to(actions.device)
            self._queue = self._queue.index_copy(0, where, actions.to(self._queue.dtype))
        self._queued[idx] = actions.shape[1]

    def pop_actions(self) -> Tensor:
        """The next queued action of every sub-env, (B, action_dim); every queue must hold one."""
        if self._queue is None or (self._queued == 0).any():
            empty = self.envs_needing_actions().tolist()
            raise RuntimeError(f"pop_actions: the action queues of sub-envs {empty} are empty")
        position = self._queue.shape[1] - self._queued
        self._queued -= 1
        if (position == position[0]).all():  # lock-step: one slice
            return self._queue[:, int(position[0])]
        rows = torch.arange(self.num_envs, device=self._queue.device)
        return self._queue[rows, torch.from_numpy(position).to(self._queue.device)]

    def queued(self) -> np.ndarray:
        """(B,) actions left in each sub-env's queue."""
        return self._queued.copy()

    # ---------------------------------------------------------------------------------------------- checks

    def check_finite(
        self, value: Tensor, what: str, envs: Envs = None, policy: str = "policy",
        inputs: Callable[[], dict[str, Tensor]] | None = None,
    ) -> None:  # fmt: skip
        """Raise :class:`NonFiniteOutputError` if ``value`` (sub-envs ``envs`` along dim 0) holds NaN or inf,
        naming the rollout step, the sub-envs, their instructions and whether the non-finite values came in with
        the observation: ``inputs()`` gives the same sub-envs' observation tensors by key (called only on
        failure, so a healthy step copies nothing)."""
        if bool(torch.isfinite(value).all()):
            return
        finite = torch.isfinite(value).flatten(1).all(1).cpu().numpy()
        idx = self.indices(envs)
        where = ", ".join(
            f"sub-env {i} (step {int(self.task_steps[i])} of instruction {self.tasks[i]!r})"
            if self.tasks
            else f"sub-env {i}"
            for i in idx[~finite].tolist()
        )
        causes = []
        for key, tensor in (inputs() if inputs is not None else {}).items():
            rows = ~torch.isfinite(tensor.float()).flatten(1).all(1).cpu().numpy()
            if rows[~finite].any():
                causes.append(key)
        cause = (
            f"the observation already holds non-finite values in {causes}"
            if causes
            else "its observation is finite, so the weights or the computation produce them "
            "(e.g. a diverged checkpoint)"
        )
        raise NonFiniteOutputError(
            f"{policy} produced non-finite values (NaN/inf) in its {what} at rollout step {self.rollout_step} for "
            f"{where}: {cause}"
        )

    # ------------------------------------------------------------------------------------------------ helpers

    def indices(self, envs: Envs) -> np.ndarray:
        """Sub-env indices (a numpy int array) from None (all), a (B,) bool mask or indices."""
        if envs is None:
            return np.arange(self.num_envs)
        envs = envs.cpu().numpy() if isinstance(envs, Tensor) else np.asarray(envs)
        if envs.dtype == bool:
            if envs.shape != (self.num_envs,):
                raise ValueError(f"sub-env mask of shape {envs.shape}, expected ({self.num_envs},)")
            return np.flatnonzero(envs)
        envs = envs.astype(np.int64).reshape(-1)
        if len(envs) and (envs.min() < 0 or envs.max() >= self.num_envs):
            raise IndexError(f"sub-env indices {envs.tolist()} outside 0..{self.num_envs - 1}")
        return envs

    def _all(self, idx: np.ndarray) -> bool:
        """Whether ``idx`` is every sub-env in order (the lock-step case: no gather or scatter needed)."""
        return len(idx) == self.num_envs and bool((idx == np.arange(self.num_envs)).all())
