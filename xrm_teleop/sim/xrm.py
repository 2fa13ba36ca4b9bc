"""The simulated XRM: the PyBullet arm with its four emulated AX-12s, as the loop's arm stage.

Per tick: the servos take the joint command as Goal Positions, the AX-12 law drives the
physics for the tick's substeps, and the servos report their registers (``ServoReadings``).
``physics`` (``Arm``) and ``servos`` (``ServoBank``) stay reachable for tests and benchmarks.
The bus emulator (``devices/emulators/dynamixel.py``) runs one of these too, writing the
servos' registers itself and calling ``advance``.

A real AX-12 protects itself (overload after a few seconds at its torque cap, overheating
past its Temperature Limit; with the factory Shutdown it then cuts its torque). The simulated
arm does not stop, but with ``events`` it says when and where the real arm would have
(a ``warning`` event, once per joint and kind in a task, shown by the console and kept in
the trial's events).
"""

from __future__ import annotations

from xrm_teleop.ax12 import ERR_OVERHEAT, ERR_OVERLOAD
from xrm_teleop.events import EventLog
from xrm_teleop.signals import JOINTS, JointCommand, ServoReadings
from xrm_teleop.sim.arm import Arm
from xrm_teleop.sim.servo import ServoBank, ServoConfig


class SimulatedXRM:
    """An ``ArmStage`` backed by physics; starts at the centred pose, servos holding it."""

    def __init__(
        self,
        physics: Arm | None = None,
        servos: ServoBank | None = None,
        events: EventLog | None = None,
    ) -> None:
        self.physics = physics or Arm()
        self.servos = servos or ServoBank(ServoConfig())
        self.events = events
        self._warned: set[tuple[int, int]] = set()  # (joint, error bit) said this task
        self.period_s = self.physics.config.period_s
        self._goal_lead_rad = self.physics.config.max_goal_lead_rad
        self.physics.set_gear_friction(self.servos.config.gear_friction_nm)
        self.q: tuple[float, ...] = ()
        self.contact = False  # the arm touched the box at the end of the last tick (ground truth)
        self.reset_pose()

    def reset_pose(self) -> None:
        self.q = self.physics.reset()
        self.contact = False
        self.servos.hold(self.q)

    def begin_task(self, noise_seed: int) -> None:
        """Each task draws its servo noise from its own seed, so it re-simulates on its own."""
        self.servos.reseed(noise_seed)
        self._warned.clear()

    def step(self, command: JointCommand) -> ServoReadings:
        self.servos.apply(command, self.q, self.period_s, self._goal_lead_rad)
        return self.advance()

    def advance(self) -> ServoReadings:
        """One period of physics with the servos' registers as they stand; their readings."""
        state = self.physics.step(self.servos)
        self.q = state.q
        self.contact = state.contact
        readings = self.servos.read(state.q, state.qd, state.torque_nm, self.period_s,
                                    state.contact)  # fmt: skip
        if self.servos.new_alarms and self.events is not None:
            self._say_what_the_real_arm_would_do()
        return readings

    def _say_what_the_real_arm_would_do(self) -> None:
        servos = self.servos
        name = servos.model.name
        for j, onset in enumerate(servos.onsets):
            bit = ERR_OVERLOAD if onset & ERR_OVERLOAD else onset & ERR_OVERHEAT
            if not bit or (j, bit) in self._warned:
                continue  # once per joint and kind in a task: heat hovers about the limit
            self._warned.add((j, bit))
            if onset & ERR_OVERLOAD:
                what = (f"{servos.config.overload_after_s:g} s at its torque cap: a real {name} "
                        "reports overload here")  # fmt: skip
            elif onset & ERR_OVERHEAT:
                # the heating constants are derived, not measured (docs/ax12.md, "Heat"): say so
                what = (f"{servos.temperature_c[j]:.0f} C by the thermal model (its constants "
                        f"derived, not measured: docs/ax12.md), past its "
                        f"{servos.temperature_limit_c[j]} C Temperature Limit: a real {name} that "
                        "hot reports overheating")  # fmt: skip
            else:
                continue
            assert self.events is not None
            self.events.emit(
                "warning",
                f"{JOINTS[j]} servo: {what} and, with the factory Shutdown (36), cuts its "
                "torque: on the real arm the task would stop (the simulated arm goes on)",
                device="arm",
                joint=JOINTS[j],
                would_stop=True,
            )

    def close(self) -> None:
        self.physics.close()
