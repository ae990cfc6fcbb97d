"""What the ``spil`` and ``hulc`` policies share as LeRobot policies: building from lerobot-train's dataset
(Algorithm 2's batches, the state statistics), strict checkpoint loading, and the training forward.

Each policy adds its network (:meth:`HULCEncoderPolicy.make_model`, a
:class:`~lerobot_spil.policies.hulc_encoder.HULCEncoder` with ``compute_loss``), the objective that weighs the
network's loss terms, and its inference.
"""

import abc
import contextvars
from collections.abc import Callable

from lerobot.policies.pretrained import PreTrainedPolicy
from safetensors import safe_open
from torch import Tensor, nn

from lerobot_spil.datasets.sampler import BatchRecipe, register_batch_recipe
from lerobot_spil.datasets.schema import ACTION
from lerobot_spil.policies.configuration_hulc_encoder import HULCEncoderConfig
from lerobot_spil.policies.hulc_encoder import HULCEncoder
from lerobot_spil.policies.rollout_state import RolloutState

# Set while from_pretrained builds a policy: its weights, statistics and recorded settings then come from the
# checkpoint (so nothing is read from elsewhere, and missing dataset statistics are expected).
_BUILDING_FROM_CHECKPOINT = contextvars.ContextVar("hulc_encoder_building_from_checkpoint", default=False)


class HULCEncoderPolicy(PreTrainedPolicy):
    """Base of the policies built on HULC's encoder f_Φ. Subclasses set ``config_class``, ``name`` and
    ``objective`` (terms, config → loss) and implement :meth:`make_model` and the inference methods."""

    # LeRobot requires both on every subclass; each policy sets its own (this base is never built itself).
    config_class = HULCEncoderConfig
    name = "hulc_encoder"
    objective: Callable[[dict[str, Tensor], HULCEncoderConfig], Tensor]  # a staticmethod

    def __init__(self, config: HULCEncoderConfig, **kwargs):
        super().__init__(config)
        config.validate_features()
        # lerobot-train builds the policy with its dataset's metadata, before its sampler: ask for Algorithm 2's
        # batches (and refuse a dataset without the episodes they need, before any step).
        meta = kwargs.get("dataset_meta")
        self._batch_recipe = (
            None
            if meta is None
            else register_batch_recipe(
                BatchRecipe.for_dataset(meta, self.name, config.play_batch_size, config.language_batch_size)
            )
        )
        self.config, self.model = self.make_model(config)
        # lerobot-train passes the dataset's statistics; a checkpoint brings its own buffers.
        self.model.set_dataset_stats(kwargs.get("dataset_stats"), warn=not self.building_from_checkpoint())
        self.reset()

    @abc.abstractmethod
    def make_model(self, config: HULCEncoderConfig) -> tuple[HULCEncoderConfig, HULCEncoder]:
        """(the policy's config, its network). The config returned is the given one, or a copy completed with
        what the network was built from (never the given config changed)."""

    @staticmethod
    def building_from_checkpoint() -> bool:
        """Whether the policy is being built by :meth:`from_pretrained` (its weights come from the checkpoint)."""
        return _BUILDING_FROM_CHECKPOINT.get()

    @classmethod
    def from_pretrained(cls, pretrained_name_or_path, **kwargs):
        """Load a checkpoint; it is self-contained (weights, statistics and recorded settings all come from it)."""
        token = _BUILDING_FROM_CHECKPOINT.set(True)
        try:
            return super().from_pretrained(pretrained_name_or_path, **kwargs)
        finally:
            _BUILDING_FROM_CHECKPOINT.reset(token)

    @classmethod
    def _load_as_safetensor(cls, model, model_file: str, map_location: str, strict: bool):
        """Like LeRobot's, but strict: a checkpoint that lacks weights (or holds others) is an error, not a log."""
        with safe_open(model_file, framework="pt") as f:
            stored = set(f.keys())
        missing = sorted(set(model.state_dict()) - stored)
        if missing:
            raise ValueError(f"{model_file}: lacks {len(missing)} {cls.name} weights, e.g. {missing[:3]}")
        return super()._load_as_safetensor(model, model_file, map_location, strict=True)

    def get_optim_params(self) -> list[nn.Parameter]:
        return [p for p in self.parameters() if p.requires_grad]

    def reset(self) -> None:
        """Forget every sub-env's rollout state: queued actions, plan, latent goal, recurrent state (lerobot-eval
        calls it at the start of each batch of episodes)."""
        self._rollout = RolloutState()

    def forward(self, batch: dict[str, Tensor]) -> tuple[Tensor, dict]:
        """The loss of one batch of windows and its logs (plain floats); the batch is not modified.

        Training draws its randomness from the network's own stream (``training_rng``), so a resumed run
        continues it exactly."""
        if not self.training:
            return self._loss(batch)
        if self._batch_recipe is not None:
            self._batch_recipe.check_batch(self.model.tasks_of(batch, batch[ACTION].shape[0]))
        with self.model.training_rng():
            return self._loss(batch)

    def _loss(self, batch: dict[str, Tensor]) -> tuple[Tensor, dict]:
        terms, logs = self.model.compute_loss(batch)
        loss = self.objective(terms, self.config)
        logs["loss"] = loss.item()
        return loss, logs
