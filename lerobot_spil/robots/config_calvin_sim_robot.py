"""Config of ``--robot.type=calvin_sim``: the MuJoCo CALVIN scene as a LeRobot robot (a digital twin)."""

from dataclasses import dataclass, field

from lerobot.robots import RobotConfig

from lerobot_spil.datasets.schema import GRIPPER_SHAPE, STATIC_SHAPE
from lerobot_spil.robots.ee_action_processor import EESafetyConfig

INITIAL_STATES = ("default", "eval", "random")
CONTROLS = ("rel", "ee_pipeline")
NUM_CALVIN_INITIAL_STATES = 192  # len(chains.initial_scene_states())


@RobotConfig.register_subclass("calvin_sim")
@dataclass
class CalvinSimRobotConfig(RobotConfig):
    """The simulated CALVIN scene behind LeRobot's Robot interface.

    Each ``send_action`` advances the simulation by one CALVIN control step (1/30 s: 8 physics substeps
    of 1/240 s), whatever the wall-clock rate of the caller; ``lerobot-rollout --fps=30`` paces it in real
    time. The policy sees what it was trained on: cameras ``static`` and ``gripper`` and the 15-D CALVIN
    ``robot_obs`` as ``observation.state``.

    Args:
        scene: CALVIN scene "A", "B", "C" or "D".
        static_size / gripper_size: square camera images in pixels (CALVIN: 200 and 84).
        fast_render: render without shadows/reflections (much faster on CPU; see the env docs).
        initial_state: "default" = the scene's default state and CALVIN's initial joints; "eval" = CALVIN's
            evaluation start: robot at the eval reset pose, scene from CALVIN initial state
            ``eval_state_index`` (0…191, enumerated like calvin_agent's evaluation); "random" = an initial
            state drawn with ``seed`` and Gaussian noise of ``joint_noise_rad`` on the initial joints.
        control: "rel" = the sim's own CALVIN controller (target pose += scaled relative action);
            "ee_pipeline" = the real arm's robot-side pipeline (same validation, workspace and speed limits
            as ``spil_franka_ee``, settings in ``safety``) producing absolute targets, to rehearse a real
            deployment's limits in simulation.
        task: a CALVIN task id ("open_drawer") or an instruction sentence ("open the drawer"); the summary
            then says whether the oracle saw that task done. Without it, it lists every task seen done.
        summary_path: JSON file written on disconnect with what the oracle saw (see CalvinSimRobot).
        max_logged_actions: how many received actions the summary keeps per episode (in order).
        reset_on_return: when LeRobot returns the robot to its initial position (the episodic strategy's
            reset phase between episodes, and the teardown), reset the whole scene to a fresh initial state
            and judge a new episode from there: episode k starts from CALVIN initial state
            ``eval_state_index + k`` ("eval") or draws with ``seed + k`` ("random"). So
            ``lerobot-rollout --strategy.type=episodic --dataset.num_episodes=N`` records N judged attempts.
    """

    scene: str = "D"
    static_size: int = STATIC_SHAPE[0]
    gripper_size: int = GRIPPER_SHAPE[0]
    fast_render: bool = True
    initial_state: str = "default"
    eval_state_index: int = 0
    seed: int = 0
    joint_noise_rad: float = 0.05
    control: str = "rel"
    safety: EESafetyConfig = field(default_factory=EESafetyConfig)
    task: str | None = None
    summary_path: str | None = None
    max_logged_actions: int = 2000
    reset_on_return: bool = False

    def __post_init__(self):
        super().__post_init__()
        self.scene = str(self.scene).upper()
        if self.scene not in ("A", "B", "C", "D"):
            raise ValueError(f"scene={self.scene!r}; expected one of A, B, C, D")
        if self.initial_state not in INITIAL_STATES:
            raise ValueError(f"initial_state={self.initial_state!r}; expected one of {INITIAL_STATES}")
        if self.control not in CONTROLS:
            raise ValueError(f"control={self.control!r}; expected one of {CONTROLS}")
        if not 0 <= self.eval_state_index < NUM_CALVIN_INITIAL_STATES:
            raise ValueError(f"eval_state_index={self.eval_state_index}; expected 0..{NUM_CALVIN_INITIAL_STATES - 1}")
        if self.static_size <= 0 or self.gripper_size <= 0:
            raise ValueError(f"static_size={self.static_size} and gripper_size={self.gripper_size} must be > 0")
        if self.joint_noise_rad < 0 or self.max_logged_actions < 0:
            raise ValueError(
                f"joint_noise_rad={self.joint_noise_rad} and max_logged_actions={self.max_logged_actions} must be >= 0"
            )
