"""Teleoperation: scene choice, one EE gizmo per arm, grippers, and (mobile robot) drive pad, lift, head.

viser has no keyboard-event API (viser #691), so driving is on-screen only (the page says so in user terms): the drive-pad buttons use
viser's ``on_hold`` (repeats at 10 Hz while pressed) and the studio's deadman zeroes the base
velocity when the repeats stop. The sliders set standing velocities instead.
"""

from __future__ import annotations

import numpy as np

from app.live import mat_to_quat
from app.panels.common import PanelContext
from sim.action_space import ARMS

# Big, thick handles: a thin one is easy to miss, and a missed drag turns the camera instead.
GIZMO_SCALE = 0.26
GIZMO_LINE_WIDTH = 6.0
GIZMO_HINT = (
    "**Move an arm:** drag the coloured arrows (slide) or rings (turn) at its gripper. "
    "Dragging anywhere else turns the view; scroll to zoom. Press **Take control** first."
)
DRIVE_HZ = 10.0
DRIVE_SPEED = 0.25  # m/s
TURN_SPEED = 0.6  # rad/s
_PAD = {  # button label -> (vx, vy, wz) in units of DRIVE_SPEED / TURN_SPEED
    "Forward": (1, 0, 0),
    "Back": (-1, 0, 0),
    "Left": (0, 1, 0),
    "Right": (0, -1, 0),
    "Turn left": (0, 0, 1),
    "Turn right": (0, 0, -1),
}


class TeleopPanel:
    def __init__(self, ctx: PanelContext) -> None:
        from app.studio import robot_names, tasks_for

        self.ctx = ctx
        studio = ctx.studio
        gui = ctx.client.gui
        spec = studio.spec
        self.robot = gui.add_dropdown("Robot", robot_names(), initial_value=spec.robot)
        self.task = gui.add_dropdown("Task", tasks_for(spec.robot), initial_value=spec.task)
        self.seed = gui.add_number("Seed", initial_value=spec.seed, min=0, step=1)
        self.apply = gui.add_button("Reset scene", icon="refresh", hint="Rebuild the scene from robot, task and seed")
        self.instruction = gui.add_markdown("")
        self.hint = gui.add_markdown(GIZMO_HINT)
        self.robot.on_update(ctx.user_guard(self._robot_changed))
        self.apply.on_click(ctx.guard(self._apply))

        self.grippers = {}
        with gui.add_folder("Grippers"):
            for arm in ARMS:
                s = gui.add_slider(
                    f"{arm} gripper", min=0.0, max=1.0, step=0.01, initial_value=1.0, hint="0 closed, 1 open"
                )
                s.on_update(ctx.user_guard(lambda ev, arm=arm: studio.set_gripper(ctx.client_id, arm, ev.target.value)))
                b = gui.add_button_group(f"{arm} hand", ("Open", "Close"))
                b.on_click(ctx.guard(lambda ev, arm=arm, s=s: self._grip_button(arm, s, ev.target.value)))
                self.grippers[arm] = s

        self.mobile = gui.add_folder("Mobile base, lift, head")
        with self.mobile:
            gui.add_markdown("Press and hold a button to drive; the base stops when you let go.")
            for label, (vx, vy, wz) in _PAD.items():
                btn = gui.add_button(label)
                btn.on_hold(ctx.guard(lambda _ev, v=(vx, vy, wz): self._drive(v)), callback_hz=DRIVE_HZ)
            self.stop = gui.add_button("Stop base", color="red")
            self.stop.on_click(ctx.guard(lambda _: self._stop_base()))
            self.lift = gui.add_slider("Lift (m)", min=0.0, max=1.0, step=0.005, initial_value=0.0)
            self.lift.on_update(ctx.user_guard(lambda ev: studio.set_lift(ctx.client_id, ev.target.value)))
            self.pan = gui.add_slider("Head pan", min=-1.0, max=1.0, step=0.01, initial_value=0.0)
            self.tilt = gui.add_slider("Head tilt", min=-1.0, max=1.0, step=0.01, initial_value=0.0)
            for s in (self.pan, self.tilt):
                s.on_update(ctx.user_guard(lambda _ev: studio.set_head(ctx.client_id, self.pan.value, self.tilt.value)))

        self.gizmos = {}
        self.dragging = {arm: False for arm in ARMS}
        for arm in ARMS:
            g = ctx.client.scene.add_transform_controls(
                f"/gizmo/{arm}", scale=GIZMO_SCALE, line_width=GIZMO_LINE_WIDTH, depth_test=False, visible=False
            )
            g.on_update(ctx.guard(lambda ev, arm=arm: self._gizmo(arm, ev)))
            self.gizmos[arm] = g
        self.gizmo_events = 0  # drag updates received (checks viser #734 in the browser test)
        self._command_version = -1
        self._scene_key = None
        self._holder = object()
        self._sync_scene_controls()

    # -- callbacks ---------------------------------------------------------------------------------

    def _robot_changed(self, _ev) -> None:
        from app.studio import tasks_for

        tasks = tasks_for(self.robot.value)
        self.task.options = tasks
        if self.task.value not in tasks:
            self.task.value = tasks[0]

    def _apply(self, _ev) -> None:
        self.ctx.studio.configure(self.ctx.client_id, self.robot.value, self.task.value, int(self.seed.value))
        self._command_version = -1

    def _grip_button(self, arm: str, slider, value: str) -> None:
        opening = 1.0 if value == "Open" else 0.0
        self.ctx.studio.set_gripper(self.ctx.client_id, arm, opening)
        slider.value = opening

    def _drive(self, unit: tuple[int, int, int]) -> None:
        vx, vy, wz = unit
        self.ctx.studio.drive(self.ctx.client_id, vx * DRIVE_SPEED, vy * DRIVE_SPEED, wz * TURN_SPEED)

    def _stop_base(self) -> None:
        self.ctx.studio.set_base_velocity(self.ctx.client_id, 0.0, 0.0, 0.0)

    def _gizmo(self, arm: str, ev) -> None:
        self.dragging[arm] = ev.phase != "end"
        self.gizmo_events += 1
        if self.ctx.studio.lock.holder != self.ctx.client_id:
            return  # a watcher's stale gizmo: ignore (it is hidden on the next refresh)
        self.ctx.studio.teleop_set_target(self.ctx.client_id, arm, ev.target.position, ev.target.wxyz)

    # -- refresh -----------------------------------------------------------------------------------

    def _sync_scene_controls(self) -> None:
        studio = self.ctx.studio
        robot = studio.env.robot
        self.mobile.visible = robot.has_base or robot.has_lift or robot.has_head
        if robot.has_lift:
            self.lift.min, self.lift.max = robot.lift_range
        if robot.has_head:
            (self.pan.min, self.pan.max), (self.tilt.min, self.tilt.max) = robot.head_ranges
        self.instruction.content = f"**Instruction:** {studio.env.instruction.goal}"
        from app.studio import tasks_for

        spec = studio.spec
        self.task.options = tuple(tasks_for(spec.robot))  # before the value: it must be one of them
        self.robot.value, self.task.value, self.seed.value = spec.robot, spec.task, spec.seed

    def refresh(self, snap) -> None:
        """Follow the commanded targets (base motion, resets) unless the operator is dragging."""
        studio = self.ctx.studio
        if snap is not None and snap.scene_key != self._scene_key:
            self._scene_key = snap.scene_key
            self._sync_scene_controls()
        holder = studio.lock.holder
        mine = holder == self.ctx.client_id
        if holder != self._holder:
            self._holder = holder
            for g in self.gizmos.values():
                g.visible = mine
            self._command_version = -1
        version = studio.command.version
        base_moving = studio.env.robot.has_base
        if not mine or (version == self._command_version and not base_moving):
            return
        self._command_version = version
        for arm in ARMS:
            if self.dragging[arm]:
                continue
            pos, rot = studio.target_world(arm)
            g = self.gizmos[arm]
            g.position = pos
            g.wxyz = mat_to_quat(rot)
        target = studio.command.snapshot()
        for arm in ARMS:
            if abs(self.grippers[arm].value - target.arms[arm].gripper) > 1e-3:
                self.grippers[arm].value = float(np.round(target.arms[arm].gripper, 2))
