"""Robot-side processor steps: SPIL's 7-D relative actions -> a safe absolute end-effector target.

SPIL (like every CALVIN policy) outputs CALVIN *relative* actions: ``(dx, dy, dz, dex, dey, dez, g)`` in
[-1, 1], world frame, gripper ±1. CALVIN's own controller (``calvin_env/robot/robot.py``,
``use_target_pose: true``) turns them into an absolute TCP target by

    p* <- p* + 0.02 m · a[0:3]        e* <- e* + 0.05 rad · a[3:6]   (Euler xyz summed, no wrapping)

where ``(p*, e*)`` is the previously *commanded* target (reset to the measured TCP pose). An arm that takes
Cartesian pose targets needs exactly that, plus safety. The pipeline built by
:func:`make_ee_action_pipeline` chains LeRobot ``ProcessorStep``s, each registered so the pipeline saves
to / loads from JSON with ``save_pretrained`` / ``DataProcessorPipeline.from_pretrained``:

1. ``spil_validate_relative_action``: all 7 keys present, finite (NaN/inf always refused), values outside
   [-1, 1] clipped (CALVIN's behaviour) or refused;
2. ``spil_scale_relative_action``: normalised units -> metres and radians;
3. ``spil_accumulate_ee_target``: adds the metric delta to the reference pose (last commanded target, or
   the measured TCP pose);
4. ``spil_ee_safety_limits``: workspace box and per-step translation/rotation limits, clipped or refused;
5. ``spil_gripper_command``: gripper ±1 -> opening width and a grasp flag (see the class).

Every refusal raises :class:`UnsafeActionError` before the robot sends anything.

Transition layout: the action dict flows through the steps; the observation holds the measured TCP pose
(``tcp_x.pos`` … ``tcp_ez.pos``, CALVIN world frame) and, once something was commanded, the last commanded
target (``ee_target.x`` … ``ee_target.ez``).
"""

import logging
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from lerobot.configs import FeatureType, PipelineFeatureType, PolicyFeature
from lerobot.processor import (
    ProcessorStepRegistry,
    RobotAction,
    RobotActionProcessorStep,
    RobotProcessorPipeline,
    TransitionKey,
)
from lerobot.processor.converters import robot_action_observation_to_transition, transition_to_robot_action
from scipy.spatial.transform import Rotation

from lerobot_spil.envs.calvin.controller import GRIPPER_CLOSE, GRIPPER_OPEN, MAX_REL_ORN, MAX_REL_POS
from lerobot_spil.robots.robot_features import REL_ACTION_KEYS, action_value

logger = logging.getLogger(__name__)

PIPELINE_NAME = "spil_ee_action_processor"
PIPELINE_CONFIG_FILENAME = f"{PIPELINE_NAME}.json"

AXES = ("x", "y", "z", "ex", "ey", "ez")
DELTA_KEYS = [f"delta.{a}" for a in AXES]  # metres (x, y, z) and radians (ex, ey, ez)
TARGET_KEYS = [f"ee.{a}" for a in AXES]  # absolute target, CALVIN world frame
GRIPPER_KEY = "gripper.vel"  # the relative action's gripper entry (±1), carried through unchanged
GRIPPER_WIDTH_KEY = "ee.gripper_width"  # metres
GRIPPER_CLOSE_KEY = "ee.gripper_close"  # 1.0 = grasp, 0.0 = open
MEASURED_POSE_KEYS = ["tcp_x.pos", "tcp_y.pos", "tcp_z.pos", "tcp_ex.pos", "tcp_ey.pos", "tcp_ez.pos"]
COMMANDED_POSE_KEYS = [f"ee_target.{a}" for a in AXES]

VIOLATION_MODES = ("clip", "refuse")
REFERENCES = ("commanded", "measured")


class UnsafeActionError(ValueError):
    """An action or target was refused by a safety check; nothing was sent to the robot."""


def _check_mode(name: str, value: str, allowed: tuple[str, ...]) -> None:
    if value not in allowed:
        raise ValueError(f"{name}={value!r} is not one of {allowed}")


def reference_pose(observation: dict[str, Any] | None, reference: str) -> np.ndarray:
    """The 6-D pose (xyz, Euler xyz) relative actions are added to.

    ``"commanded"`` (CALVIN's ``use_target_pose: true``) uses the last commanded target when there is one,
    so a target clipped by a safety limit is where the next step starts (no wind-up beyond the limit);
    before the first command, and with ``"measured"``, it is the measured TCP pose.
    """
    if observation is None:
        raise UnsafeActionError("no observation in the transition: the measured TCP pose is needed")
    keys = MEASURED_POSE_KEYS
    if reference == "commanded" and all(k in observation for k in COMMANDED_POSE_KEYS):
        keys = COMMANDED_POSE_KEYS
    missing = [k for k in keys if k not in observation]
    if missing:
        raise UnsafeActionError(f"observation lacks {missing}; got keys {sorted(observation)}")
    pose = np.array([float(observation[k]) for k in keys])
    if not np.all(np.isfinite(pose)):
        raise UnsafeActionError(f"reference pose {dict(zip(keys, pose.tolist(), strict=True))} is not finite")
    return pose


def rotation_angle(euler_a: np.ndarray, euler_b: np.ndarray) -> float:
    """Geodesic angle (rad) between two orientations given as extrinsic xyz Euler angles."""
    ra, rb = Rotation.from_euler("xyz", euler_a), Rotation.from_euler("xyz", euler_b)
    return float((rb * ra.inv()).magnitude())


def _action_feature() -> PolicyFeature:
    return PolicyFeature(type=FeatureType.ACTION, shape=(1,))


@ProcessorStepRegistry.register("spil_validate_relative_action")
@dataclass
class ValidateRelativeActionStep(RobotActionProcessorStep):
    """Refuse malformed relative actions; clip or refuse values outside [-1, 1].

    NaN and inf are always refused. ``out_of_range="clip"`` reproduces CALVIN (its env clips rel actions to
    [-1, 1]); ``"refuse"`` stops on any value beyond ``1 + tolerance``.
    """

    out_of_range: str = "clip"  # "clip" | "refuse": what to do with |a_i| > 1
    tolerance: float = 1e-6  # slack before a value counts as out of range

    def __post_init__(self):
        _check_mode("out_of_range", self.out_of_range, VIOLATION_MODES)

    def action(self, action: RobotAction) -> RobotAction:
        missing = [k for k in REL_ACTION_KEYS if k not in action]
        if missing:
            raise UnsafeActionError(f"relative action lacks {missing}; got {sorted(action)}")
        values = np.array([action_value(action, k, UnsafeActionError) for k in REL_ACTION_KEYS])
        if not np.all(np.isfinite(values)):
            bad = {k: v for k, v in zip(REL_ACTION_KEYS, values.tolist(), strict=True) if not np.isfinite(v)}
            raise UnsafeActionError(f"relative action has non-finite values {bad}; nothing was sent")
        beyond = np.abs(values) > 1.0 + self.tolerance
        if beyond.any():
            bad = {k: v for k, v, b in zip(REL_ACTION_KEYS, values.tolist(), beyond, strict=True) if b}
            if self.out_of_range == "refuse":
                raise UnsafeActionError(f"relative action {bad} outside [-1, 1] (out_of_range='refuse')")
            logger.debug("clipping relative action %s to [-1, 1]", bad)
        action = dict(action)
        for k, v in zip(REL_ACTION_KEYS, np.clip(values, -1.0, 1.0), strict=True):
            action[k] = float(v)
        return action

    def get_config(self) -> dict[str, Any]:
        return {"out_of_range": self.out_of_range, "tolerance": self.tolerance}

    def transform_features(self, features):
        return features


@ProcessorStepRegistry.register("spil_scale_relative_action")
@dataclass
class ScaleRelativeActionStep(RobotActionProcessorStep):
    """Normalised relative action -> metric delta (CALVIN ``max_rel_pos`` / ``max_rel_orn``)."""

    pos_step_m: float = MAX_REL_POS  # metres per unit of a[0:3] (CALVIN max_rel_pos, 0.02)
    rot_step_rad: float = MAX_REL_ORN  # radians per unit of a[3:6] (CALVIN max_rel_orn, 0.05)

    def __post_init__(self):
        if not (self.pos_step_m > 0 and self.rot_step_rad > 0):
            raise ValueError(f"pos_step_m={self.pos_step_m} and rot_step_rad={self.rot_step_rad} must be > 0")

    def action(self, action: RobotAction) -> RobotAction:
        scales = [self.pos_step_m] * 3 + [self.rot_step_rad] * 3
        out = {k: v for k, v in action.items() if k not in REL_ACTION_KEYS[:6]}
        for src, dst, s in zip(REL_ACTION_KEYS[:6], DELTA_KEYS, scales, strict=True):
            out[dst] = float(action[src]) * s
        return out

    def get_config(self) -> dict[str, Any]:
        return {"pos_step_m": self.pos_step_m, "rot_step_rad": self.rot_step_rad}

    def transform_features(self, features):
        act = features[PipelineFeatureType.ACTION]
        for src, dst in zip(REL_ACTION_KEYS[:6], DELTA_KEYS, strict=True):
            act.pop(src, None)
            act[dst] = _action_feature()
        return features


@ProcessorStepRegistry.register("spil_accumulate_ee_target")
@dataclass
class AccumulateEETargetStep(RobotActionProcessorStep):
    """Metric delta + reference pose -> absolute TCP target (CALVIN: Euler angles summed, no wrapping)."""

    reference: str = "commanded"  # "commanded" (CALVIN use_target_pose) | "measured" (current TCP pose)

    def __post_init__(self):
        _check_mode("reference", self.reference, REFERENCES)

    def action(self, action: RobotAction) -> RobotAction:
        ref = reference_pose(self.transition.get(TransitionKey.OBSERVATION), self.reference)
        delta = np.array([float(action[k]) for k in DELTA_KEYS])
        target = ref + delta  # p* += Δp ; e* += Δe (component-wise, as calvin_env)
        out = {k: v for k, v in action.items() if k not in DELTA_KEYS}
        out.update({k: float(v) for k, v in zip(TARGET_KEYS, target, strict=True)})
        return out

    def get_config(self) -> dict[str, Any]:
        return {"reference": self.reference}

    def transform_features(self, features):
        act = features[PipelineFeatureType.ACTION]
        for k in DELTA_KEYS:
            act.pop(k, None)
        for k in TARGET_KEYS:
            act[k] = _action_feature()
        return features


@ProcessorStepRegistry.register("spil_ee_safety_limits")
@dataclass
class EESafetyLimitsStep(RobotActionProcessorStep):
    """Workspace box and per-step speed limits on the absolute target, then a final finiteness check.

    Order: the position is first kept inside ``[workspace_min, workspace_max]`` (CALVIN world frame, m);
    then the step from the reference pose (the same one the target was accumulated on) is limited to
    ``max_step_translation_m`` (Euclidean) and ``max_step_rotation_rad`` (geodesic angle). With
    ``on_violation="clip"`` a violating target is moved onto the limit (a rotation step is shrunk along its
    Euler delta); with ``"refuse"`` it raises :class:`UnsafeActionError`. At 30 Hz, 0.035 m per step is
    1.05 m/s. The defaults let every in-range CALVIN action through (its largest step is √3·0.02 m and
    √3·0.05 rad) and stop anything larger.
    """

    workspace_min: list[float] = field(default_factory=lambda: [-0.50, -0.60, 0.28])  # m, world frame
    workspace_max: list[float] = field(default_factory=lambda: [0.50, 0.25, 0.90])  # m, world frame
    max_step_translation_m: float = 0.035  # per control step
    max_step_rotation_rad: float = 0.09  # per control step
    on_violation: str = "clip"  # "clip" | "refuse"
    reference: str = "commanded"  # must match AccumulateEETargetStep.reference

    def __post_init__(self):
        _check_mode("on_violation", self.on_violation, VIOLATION_MODES)
        _check_mode("reference", self.reference, REFERENCES)
        lo, hi = np.asarray(self.workspace_min, float), np.asarray(self.workspace_max, float)
        if lo.shape != (3,) or hi.shape != (3,) or not np.all(lo < hi):
            raise ValueError(
                f"workspace_min={self.workspace_min} and workspace_max={self.workspace_max} must be 3 numbers "
                "each with min < max on every axis"
            )
        if not (self.max_step_translation_m > 0 and self.max_step_rotation_rad > 0):
            raise ValueError(
                f"max_step_translation_m={self.max_step_translation_m} and "
                f"max_step_rotation_rad={self.max_step_rotation_rad} must be > 0"
            )

    def _violation(self, message: str) -> None:
        if self.on_violation == "refuse":
            raise UnsafeActionError(f"{message} (on_violation='refuse'); nothing was sent")
        logger.warning("%s; clipped", message)

    def action(self, action: RobotAction) -> RobotAction:
        target = np.array([float(action[k]) for k in TARGET_KEYS])
        if not np.all(np.isfinite(target)):
            raise UnsafeActionError(f"target pose {target.tolist()} is not finite; nothing was sent")
        ref = reference_pose(self.transition.get(TransitionKey.OBSERVATION), self.reference)
        lo, hi = np.asarray(self.workspace_min, float), np.asarray(self.workspace_max, float)

        pos, euler = target[:3], target[3:]
        if np.any(pos < lo) or np.any(pos > hi):
            self._violation(
                f"target position {np.round(pos, 4).tolist()} outside workspace [{lo.tolist()}, {hi.tolist()}]"
            )
            pos = np.clip(pos, lo, hi)

        step = pos - ref[:3]
        dist = float(np.linalg.norm(step))
        if dist > self.max_step_translation_m:
            self._violation(f"translation step {dist:.4f} m > max_step_translation_m={self.max_step_translation_m}")
            pos = ref[:3] + step * (self.max_step_translation_m / dist)

        angle = rotation_angle(ref[3:], euler)
        if angle > self.max_step_rotation_rad:
            self._violation(f"rotation step {angle:.4f} rad > max_step_rotation_rad={self.max_step_rotation_rad}")
            d_euler = euler - ref[3:]
            for _ in range(3):  # shrink along the Euler delta; converges in 1-2 passes for small steps
                d_euler = d_euler * (self.max_step_rotation_rad / max(angle, 1e-12))
                angle = rotation_angle(ref[3:], ref[3:] + d_euler)
                if angle <= self.max_step_rotation_rad * (1 + 1e-6):
                    break
            euler = ref[3:] + d_euler

        out = dict(action)
        out.update({k: float(v) for k, v in zip(TARGET_KEYS, np.concatenate([pos, euler]), strict=True)})
        return out

    def get_config(self) -> dict[str, Any]:
        return {
            "workspace_min": list(map(float, self.workspace_min)),
            "workspace_max": list(map(float, self.workspace_max)),
            "max_step_translation_m": self.max_step_translation_m,
            "max_step_rotation_rad": self.max_step_rotation_rad,
            "on_violation": self.on_violation,
            "reference": self.reference,
        }

    def transform_features(self, features):
        return features


@ProcessorStepRegistry.register("spil_gripper_command")
@dataclass
class GripperCommandStep(RobotActionProcessorStep):
    """CALVIN gripper action -> opening width and grasp flag.

    Mapping (CALVIN: +1 open, -1 close; its agent wrapper maps ``>0 -> open, else close``):
    ``a > threshold`` -> ``ee.gripper_width = open_width_m``, ``ee.gripper_close = 0.0``;
    otherwise -> ``ee.gripper_width = closed_width_m``, ``ee.gripper_close = 1.0``. A driver typically
    calls ``move(width)`` to open and ``grasp(width, force)`` when ``ee.gripper_close`` is 1.
    """

    open_width_m: float = 0.08  # Franka Hand fully open (2 × 0.04 m), as CALVIN's open target
    closed_width_m: float = 0.0  # CALVIN closes to 0 (the fingers stop on the object)
    threshold: float = 0.0  # a > threshold means open

    def __post_init__(self):
        if not (0.0 <= self.closed_width_m < self.open_width_m):
            raise ValueError(f"need 0 <= closed_width_m ({self.closed_width_m}) < open_width_m ({self.open_width_m})")

    def action(self, action: RobotAction) -> RobotAction:
        if GRIPPER_KEY not in action:
            raise UnsafeActionError(f"action lacks {GRIPPER_KEY!r}; got {sorted(action)}")
        g = float(action[GRIPPER_KEY])
        if not np.isfinite(g):
            raise UnsafeActionError(f"gripper action {g} is not finite; nothing was sent")
        out = {k: v for k, v in action.items() if k != GRIPPER_KEY}
        is_open = g > self.threshold
        out[GRIPPER_WIDTH_KEY] = self.open_width_m if is_open else self.closed_width_m
        out[GRIPPER_CLOSE_KEY] = 0.0 if is_open else 1.0
        return out

    def get_config(self) -> dict[str, Any]:
        return {
            "open_width_m": self.open_width_m,
            "closed_width_m": self.closed_width_m,
            "threshold": self.threshold,
        }

    def transform_features(self, features):
        act = features[PipelineFeatureType.ACTION]
        act.pop(GRIPPER_KEY, None)
        act[GRIPPER_WIDTH_KEY] = _action_feature()
        act[GRIPPER_CLOSE_KEY] = _action_feature()
        return features


@dataclass
class EESafetyConfig:
    """The robot-side settings the pipeline is built from (a field of the arm's and the twin's RobotConfig).

    Positions are in CALVIN's world frame (metres), angles in radians; one step is one control tick
    (1/30 s). Set them from the command line, e.g. ``--robot.safety.workspace_min="[-0.3,-0.5,0.35]"``
    ``--robot.safety.on_violation=refuse``.
    """

    pos_step_m: float = MAX_REL_POS  # metres per unit of relative action (CALVIN max_rel_pos, 0.02)
    rot_step_rad: float = MAX_REL_ORN  # radians per unit of relative action (CALVIN max_rel_orn, 0.05)
    out_of_range: str = "clip"  # |a_i| > 1: "clip" (CALVIN) or "refuse"
    reference: str = "commanded"  # accumulate on the last commanded target (CALVIN) or the "measured" pose
    workspace_min: list[float] = field(default_factory=lambda: [-0.50, -0.60, 0.28])
    workspace_max: list[float] = field(default_factory=lambda: [0.50, 0.25, 0.90])
    max_step_translation_m: float = 0.035
    max_step_rotation_rad: float = 0.09
    on_violation: str = "clip"  # workspace / speed violations: "clip" or "refuse"
    gripper_open_width_m: float = 0.08
    gripper_closed_width_m: float = 0.0

    def __post_init__(self):
        # Build once so a bad value fails when the config is parsed, with the step's message.
        make_ee_action_pipeline(self)


def make_ee_action_pipeline(
    cfg: EESafetyConfig | None = None,
) -> RobotProcessorPipeline[tuple[RobotAction, dict], RobotAction]:
    """The robot-side pipeline: ``(relative action dict, observation dict) -> target dict``."""
    cfg = cfg if cfg is not None else EESafetyConfig()
    steps = [
        ValidateRelativeActionStep(out_of_range=cfg.out_of_range),
        ScaleRelativeActionStep(pos_step_m=cfg.pos_step_m, rot_step_rad=cfg.rot_step_rad),
        AccumulateEETargetStep(reference=cfg.reference),
        EESafetyLimitsStep(
            workspace_min=list(cfg.workspace_min),
            workspace_max=list(cfg.workspace_max),
            max_step_translation_m=cfg.max_step_translation_m,
            max_step_rotation_rad=cfg.max_step_rotation_rad,
            on_violation=cfg.on_violation,
            reference=cfg.reference,
        ),
        GripperCommandStep(open_width_m=cfg.gripper_open_width_m, closed_width_m=cfg.gripper_closed_width_m),
    ]
    return RobotProcessorPipeline[tuple[RobotAction, dict], RobotAction](
        steps=steps,
        name=PIPELINE_NAME,
        to_transition=robot_action_observation_to_transition,
        to_output=transition_to_robot_action,
    )


def load_ee_action_pipeline(path: str) -> RobotProcessorPipeline[tuple[RobotAction, dict], RobotAction]:
    """Load a pipeline saved with ``pipeline.save_pretrained(dir)`` (a directory or the JSON file itself)."""
    pipeline = RobotProcessorPipeline.from_pretrained(
        path,
        config_filename=PIPELINE_CONFIG_FILENAME,
        to_transition=robot_action_observation_to_transition,
        to_output=transition_to_robot_action,
    )
    names = [type(s).__name__ for s in pipeline.steps]
    required = (ValidateRelativeActionStep, ScaleRelativeActionStep, EESafetyLimitsStep)
    lacking = [c._registry_name for c in required if not any(isinstance(s, c) for s in pipeline.steps)]
    if lacking:
        raise ValueError(
            f"{path}: pipeline steps {names} lack {lacking}; refusing to drive an arm without its safety checks"
        )
    if not all(k in _output_keys(pipeline) for k in (*TARGET_KEYS, GRIPPER_WIDTH_KEY, GRIPPER_CLOSE_KEY)):
        raise ValueError(f"{path}: pipeline steps {names} do not produce {TARGET_KEYS + [GRIPPER_WIDTH_KEY]}")
    return pipeline


def _output_keys(pipeline) -> set[str]:
    features = {
        PipelineFeatureType.ACTION: {k: _action_feature() for k in REL_ACTION_KEYS},
        PipelineFeatureType.OBSERVATION: {},
    }
    return set(pipeline.transform_features(features)[PipelineFeatureType.ACTION])


def pose_target_from_output(output: dict[str, Any]) -> tuple[np.ndarray, np.ndarray, float, bool]:
    """Pipeline output -> (position (3,), Euler xyz (3,), gripper width, close?) with a last finite check."""
    pose = np.array([float(output[k]) for k in TARGET_KEYS])
    width = float(output[GRIPPER_WIDTH_KEY])
    if not (np.all(np.isfinite(pose)) and np.isfinite(width)):
        raise UnsafeActionError(f"pipeline output {output} is not finite; nothing was sent")
    return pose[:3], pose[3:], width, bool(output[GRIPPER_CLOSE_KEY] > 0.5)


def commanded_pose_observation(pose: np.ndarray | None) -> dict[str, float]:
    """The ``ee_target.*`` observation entries for a commanded 6-D pose (empty before the first command)."""
    if pose is None:
        return {}
    return {k: float(v) for k, v in zip(COMMANDED_POSE_KEYS, pose, strict=True)}


@dataclass
class EETarget:
    """One safe absolute command (CALVIN world frame) and the relative action it amounts to."""

    position: np.ndarray  # (3,) m
    euler: np.ndarray  # (3,) rad, extrinsic xyz (summed like CALVIN: not wrapped)
    gripper_width: float  # m
    gripper_close: bool
    executed_action: np.ndarray  # (7,) relative action actually executed (after clipping), gripper ±1


class EETargetCommander:
    """Runs the robot-side pipeline and remembers the last commanded target (the ``ee_target.*`` input).

    Shared by ``spil_franka_ee`` and ``calvin_sim --robot.control=ee_pipeline``. Call :meth:`reset` on connect.
    """

    def __init__(self, pipeline: RobotProcessorPipeline):
        self.pipeline = pipeline
        scale = [s for s in pipeline.steps if isinstance(s, ScaleRelativeActionStep)]
        if not scale:
            raise ValueError(f"pipeline {pipeline} has no spil_scale_relative_action step")
        self.scale = scale[0]
        self.reference = next(
            (s.reference for s in pipeline.steps if isinstance(s, AccumulateEETargetStep)), "commanded"
        )
        self.commanded_pose: np.ndarray | None = None

    def reset(self) -> None:
        self.commanded_pose = None
        self.pipeline.reset()

    def command(self, action: dict[str, float], measured_pose: np.ndarray) -> EETarget:
        """Relative action dict + measured 6-D TCP pose -> target; raises UnsafeActionError (state untouched)."""
        observation = {k: float(v) for k, v in zip(MEASURED_POSE_KEYS, measured_pose, strict=True)}
        observation.update(commanded_pose_observation(self.commanded_pose))
        ref = reference_pose(observation, self.reference)
        pos, euler, width, close = pose_target_from_output(self.pipeline((dict(action), observation)))
        self.commanded_pose = np.concatenate([pos, euler])
        executed = np.concatenate(
            [
                (pos - ref[:3]) / self.scale.pos_step_m,
                (euler - ref[3:]) / self.scale.rot_step_rad,
                [GRIPPER_CLOSE if close else GRIPPER_OPEN],
            ]
        )
        return EETarget(pos, euler, width, close, executed)
