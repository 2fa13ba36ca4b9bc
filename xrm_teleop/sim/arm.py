"""The simulated XRM in PyBullet: URDF loading, substeps, contact ground truth.

The arm knows physics only (rad, rad/s, N*m). Each substep it asks the servo bank for motor
torques given the joint state (the AX-12 joint-mode law) and applies them in TORQUE_CONTROL,
so the torque the servo reports as load is the torque the physics actually applied,
including what wall contact forces on it.
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass, field
from pathlib import Path

from xrm_teleop.assets import URDF_DIR
from xrm_teleop.ax12 import position_to_rad
from xrm_teleop.config import check
from xrm_teleop.errors import DeviceError
from xrm_teleop.quiet import native_output_to_log
from xrm_teleop.signals import JOINTS, SHOULDER_CENTRE_RAW, START_POSE_RAW
from xrm_teleop.sim.bullet import pybullet as p
from xrm_teleop.sim.gui_view import connect_gui, frame_camera
from xrm_teleop.sim.servo import ServoBank

__all__ = ["SHOULDER_CENTRE_RAW", "START_POSE_RAW", "Arm", "ArmConfig", "ArmState"]


@dataclass
class EngineSettings:
    """PyBullet engine parameters (``setPhysicsEngineParameter`` names in the comments).

    Each one chosen by measurement, the cheapest whose cost-and-fidelity runs stay within
    the tolerances (``python -m benchmarks.physics_settings``; table and tolerances in
    docs/simulation-facts.md). Where a field is PyBullet 3.2.7's own default it is said so:
    those changed nothing measurable, or cost more when changed.
    """

    # 10 of PyBullet's 50: every figure the same to the unit; at 5 and fewer the contact
    # has not converged (a flexed shoulder creeps on, the fold deepens)
    solver_iterations: int = 10  # numSolverIterations
    residual_threshold: float = 1e-7  # solverResidualThreshold (default)
    split_impulse: bool = True  # useSplitImpulse (default; no effect on these multibodies)
    contact_erp: float = 0.08  # contactERP (default)
    global_cfm: float = 0.0  # globalCFM (default: rigid contact)
    contact_breaking_threshold_m: float = 0.02  # contactBreakingThreshold (default)
    # two friction directions instead of PyBullet's cone: cheaper, no figure moved
    cone_friction: bool = False  # enableConeFriction
    deterministic_overlapping_pairs: bool = False  # deterministicOverlappingPairs (default)
    # every link's and the box's collision margin (changeDynamics); None: as loaded (1 mm)
    collision_margin_m: float | None = None

    def validate(self) -> None:
        check(1 <= self.solver_iterations <= 1000, "solver_iterations", "must be 1-1000")
        check(0 <= self.residual_threshold <= 1.0, "residual_threshold", "must be 0-1")
        check(0 <= self.contact_erp <= 1.0, "contact_erp", "must be 0-1")
        check(0 <= self.global_cfm <= 1.0, "global_cfm", "must be 0-1")
        check(
            0 < self.contact_breaking_threshold_m <= 0.1,
            "contact_breaking_threshold_m",
            "must be > 0 and <= 0.1 m",
        )
        check(
            self.collision_margin_m is None or 0 <= self.collision_margin_m <= 0.01,
            "collision_margin_m",
            "must be 0-0.01 m",
        )

    def parameters(self) -> dict[str, float | int]:
        """Keyword arguments for ``setPhysicsEngineParameter``."""
        return {
            "numSolverIterations": self.solver_iterations,
            "solverResidualThreshold": self.residual_threshold,
            "useSplitImpulse": int(self.split_impulse),
            "contactERP": self.contact_erp,
            "globalCFM": self.global_cfm,
            "contactBreakingThreshold": self.contact_breaking_threshold_m,
            "enableConeFriction": int(self.cone_friction),
            "deterministicOverlappingPairs": int(self.deterministic_overlapping_pairs),
        }


@dataclass
class ArmConfig:
    """Physics settings. The paper's control period is 50 ms (20 Hz)."""

    period_s: float = 0.05
    # 10 substeps (dt = 5 ms), measured (docs/simulation-facts.md): the fewest at which the
    # explicit AX-12 law stays still at every Compliance Slope it held at 12 (8 and up; at
    # 8 substeps slope 8 chatters) and a full-speed impact stays under 0.6 mm deep.
    substeps: int = 10
    gravity: float = -9.81
    urdf_dir: str = ""  # empty = the urdf/ folder shipped with xrm_teleop
    start_pose: tuple[int, int, int, int] = START_POSE_RAW  # Present Position raw per joint
    # How far (rad) Goal Position may lead the measured position while the stick pushes.
    max_goal_lead_rad: float = 0.30
    engine: EngineSettings = field(default_factory=EngineSettings)

    def validate(self) -> None:
        check(0.001 <= self.period_s <= 1.0, "period_s", "must be between 0.001 and 1 s")
        check(1 <= self.substeps <= 1000, "substeps", "must be 1-1000")
        check(all(0 <= v <= 1023 for v in self.start_pose), "start_pose", "raw positions 0-1023")
        check(self.max_goal_lead_rad > 0, "max_goal_lead_rad", "must be > 0")
        self.engine.validate()

    @property
    def urdf_path(self) -> Path:
        return Path(self.urdf_dir) if self.urdf_dir else URDF_DIR


@dataclass(frozen=True, slots=True)
class ArmState:
    """Physics state at the end of a tick."""

    q: tuple[float, ...]  # joint angles, rad
    qd: tuple[float, ...]  # joint velocities, rad/s
    torque_nm: tuple[float, ...]  # motor torque averaged over the tick's substeps, N*m
    contact: bool  # any arm link touching the box at the end of the tick


class Arm:
    """One PyBullet client holding the XRM and its workspace box."""

    def __init__(self, config: ArmConfig | None = None, gui: bool = False) -> None:
        self.config = config or ArmConfig()
        self.config.validate()
        # a GUI connection is checked (p.GUI without a display ends the process) and quiet
        self.client = connect_gui() if gui else p.connect(p.DIRECT)
        self.gui = gui
        self.dt = self.config.period_s / self.config.substeps
        with native_output_to_log("pybullet GUI") if gui else contextlib.nullcontext():
            self._load()  # the GUI prints GL details while it loads the first meshes
        if gui:
            frame_camera(self.client, (self.body, self.box))

    def _load(self) -> None:
        c = self.client
        p.resetSimulation(physicsClientId=c)
        # resetSimulation keeps the time step but resets gravity: set everything each time.
        engine = self.config.engine
        p.setPhysicsEngineParameter(
            fixedTimeStep=self.dt,
            numSubSteps=0,
            enableFileCaching=0,
            physicsClientId=c,
            **engine.parameters(),
        )
        p.setGravity(0, 0, self.config.gravity, physicsClientId=c)
        root = self.config.urdf_path
        for name in ("xrm.urdf", "workspace.urdf"):
            if not (root / name).exists():
                raise DeviceError(
                    f"URDF not found: {root / name} (set arm.urdf_dir to the urdf/ folder)"
                )
        # Load order fixed (arm, then box) for bit-identical runs.
        self.body = p.loadURDF(
            str(root / "xrm.urdf"),
            useFixedBase=True,
            flags=p.URDF_USE_INERTIA_FROM_FILE,
            physicsClientId=c,
        )
        self.box = p.loadURDF(str(root / "workspace.urdf"), useFixedBase=True, physicsClientId=c)
        names = [
            p.getJointInfo(self.body, i, physicsClientId=c)[1].decode()
            for i in range(p.getNumJoints(self.body, physicsClientId=c))
        ]
        if tuple(names) != JOINTS:
            raise DeviceError(f"{root / 'xrm.urdf'}: joints are {names}, expected {list(JOINTS)}")
        self.joint_ids = list(range(len(JOINTS)))
        self._unused = [0.0] * len(self.joint_ids)  # placeholder argument list, see step()
        for i in self.joint_ids:
            p.changeDynamics(self.body, i, linearDamping=0.0, angularDamping=0.0, physicsClientId=c)
        if engine.collision_margin_m is not None:
            for body, link in [(self.body, -1), *((self.body, i) for i in self.joint_ids)] + [
                (self.box, -1)
            ]:
                p.changeDynamics(
                    body, link, collisionMargin=engine.collision_margin_m, physicsClientId=c
                )
        self._friction_set = -1.0
        self.reset()

    def set_gear_friction(self, friction_nm: float) -> None:
        """Gearbox Coulomb friction, as a zero-velocity motor with a force cap.

        PyBullet ignores URDF friction; a velocity motor limited to ``friction_nm`` resists
        motion like dry friction and coexists with the TORQUE_CONTROL drive.
        """
        self._friction_set = friction_nm
        p.setJointMotorControlArray(
            self.body,
            self.joint_ids,
            p.VELOCITY_CONTROL,
            targetVelocities=[0.0] * 4,
            forces=[friction_nm] * 4,
            physicsClientId=self.client,
        )

    def reset(self, pose_raw: tuple[int, ...] | None = None) -> tuple[float, ...]:
        """Put the arm in ``pose_raw`` (default: the centred start pose) at rest."""
        pose = pose_raw or self.config.start_pose
        q = tuple(position_to_rad(v) for v in pose)
        self._states = None  # the joint states step() kept are stale now
        for i, angle in zip(self.joint_ids, q):
            p.resetJointState(self.body, i, angle, 0.0, physicsClientId=self.client)
        self.set_gear_friction(max(self._friction_set, 0.0))
        return q

    def state(self) -> tuple[list[float], list[float]]:
        states = p.getJointStates(self.body, self.joint_ids, physicsClientId=self.client)
        return [s[0] for s in states], [s[1] for s in states]

    def step(self, servos: ServoBank, disturbance_nm: tuple[float, ...] | None = None) -> ArmState:
        """Advance one control tick: substeps of servo law -> torques -> physics.

        ``disturbance_nm`` adds a known external torque about each joint axis (tests and
        calibration use it to check what the servo reports).
        """
        c, body, ids = self.client, self.body, self.joint_ids
        get_states, set_motors, step_sim = (
            p.getJointStates,
            p.setJointMotorControlArray,
            p.stepSimulation,
        )
        torque_mode = p.TORQUE_CONTROL
        # Hot path (3 PyBullet calls per substep): positional arguments skip PyBullet's
        # keyword parsing; in TORQUE_CONTROL the target and gain lists are parsed but
        # ignored, ``unused`` only fills their places before ``forces`` and the client id.
        # The joint states read after a tick's last substep are the next tick's first law
        # input (nothing moves the arm between ticks but reset(), which drops them): one
        # read per substep, the state read being a fixed ~40k-instruction PyBullet request.
        unused = self._unused
        control = servos.control_torques
        states = self._states if self._states is not None else get_states(body, ids, c)
        s0 = s1 = s2 = s3 = 0.0
        n = self.config.substeps
        if disturbance_nm is None:
            for _ in range(n):
                tau = control(states)
                set_motors(body, ids, torque_mode, unused, unused, tau, unused, unused, c)
                step_sim(c)
                states = get_states(body, ids, c)
                s0 += tau[0]
                s1 += tau[1]
                s2 += tau[2]
                s3 += tau[3]
        else:
            for _ in range(n):
                tau = control(states)
                applied = [t + d for t, d in zip(tau, disturbance_nm)]
                set_motors(body, ids, torque_mode, unused, unused, applied, unused, unused, c)
                step_sim(c)
                states = get_states(body, ids, c)
                s0 += tau[0]
                s1 += tau[1]
                s2 += tau[2]
                s3 += tau[3]
        self._states = states
        contact = bool(p.getContactPoints(body, self.box, physicsClientId=c))
        return ArmState(
            (states[0][0], states[1][0], states[2][0], states[3][0]),  # q
            (states[0][1], states[1][1], states[2][1], states[3][1]),  # qd
            (s0 / n, s1 / n, s2 / n, s3 / n),  # torque_nm
            contact,
        )

    def tip_position(self) -> tuple[float, float, float]:
        """World position of the fingertip pad centre, m."""
        link = p.getLinkState(
            self.body, len(JOINTS) - 1, computeForwardKinematics=True, physicsClientId=self.client
        )
        # link frame is at the hand joint; the pad sits FINGER along its x axis
        pos, orn = link[4], link[5]
        rot = p.getMatrixFromQuaternion(orn)
        finger = 0.0212
        return (pos[0] + rot[0] * finger, pos[1] + rot[3] * finger, pos[2] + rot[6] * finger)

    def close(self) -> None:
        if self.client is not None and p.isConnected(self.client):
            # a GUI's disconnect prints its thread shutdown
            with native_output_to_log("pybullet GUI") if self.gui else contextlib.nullcontext():
                p.disconnect(self.client)
        self.client = None

    def __enter__(self) -> Arm:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
