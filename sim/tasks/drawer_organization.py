"""Drawer Organization: put each item into the drawer of its category, one drawer at a time, and shut them.

Rubric (report appendix): per drawer open (1) + place (1) + close (1); 3 drawers, retract (1).

A cabinet (:func:`sim.tasks.fixtures.add_cabinet`) stands at the far edge of the table with three
sliding drawers; three items lie in front of it, one per category (a fruit, a toy block, an
eraser), and the instruction says which category goes into which drawer level. "Open" is a
drawer slid out past ``OPEN_AT``; "place" the right item released inside that drawer; "close" that
drawer shut again with its item still inside (so it scores after its place). "Retract" is every
other step plus both arms back at rest and empty.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from sim import scene
from sim.tasks import objects, predicates
from sim.tasks.base import Instruction, Layout, RubricStep, Task, register
from sim.tasks.fixtures import CabinetShape, add_cabinet, drawer_joint, drawer_name
from sim.tasks.placement import scatter
from sim.tasks.primitives import (
    CLOSED,
    OPEN,
    ArmFrame,
    Grip,
    Move,
    PickPlaceParams,
    PlannedExpert,
    Segment,
    arm_frames,
    base_point,
    body_point,
    grasp_yaw,
    home_both,
    pick,
    pitched_rot,
    place,
    ready_both,
    top_down_rot,
    with_retreats,
)

if TYPE_CHECKING:  # pragma: no cover
    import mujoco

    from sim.view import SimView

CABINET = CabinetShape()
LEVELS = ("bottom", "middle", "top")  # level index -> name
CATEGORIES = ("fruit", "toy", "stationery")
CATEGORY_WORDS = {"fruit": "fruit", "toy": "toys", "stationery": "stationery"}  # as the instruction says them
FRUIT_KINDS = ("apple", "lime", "plum", "orange")
BLOCK_HALF = 0.017
ERASER_HALF = (0.025, 0.012, 0.009)
ITEM_COLORS = ("red", "blue", "green", "yellow", "purple")
OPEN_AT = 0.09  # slide [m] past which a drawer counts as open (travel 0.14)
SHUT_AT = 0.01  # and below which as shut
PULL = 0.135  # how far the expert slides a drawer out
# Where items go in a drawer, from its front (drawer frame): close to the front, so the gripper's cross
# bar (3.5 cm either side of the EE) stays clear of the handles of the shut drawers above.
PLACE_X = 0.045
PLACE_SIDE = 0.05  # and how far off its middle, towards the placing arm
HANDLE_PITCH = np.deg2rad(45.0)  # the gripper reaches the handles from the front and above, clear of the fronts
HANDLE_BACKOFF = 0.06
HANDLE_STAGE = 0.04  # the approach lines up this far in front of the handle
HANDLE_CLEAR = 0.1  # and the retreat backs off this far from it
CLEAR_BACK = 0.14  # after a release, the EE backs out of the cabinet this far, past the open drawer's front
# A hover of 8 cm carries an item 3 cm over an open drawer's front.
GRASP = PickPlaceParams(grasp_dz=0.006, hover=0.08, release_dz=0.012, close_time=0.5)


def item_rest(category: str, layout: Layout) -> float:
    """Height of an item's body origin above the surface it lies on."""
    if category == "fruit":
        return objects.FRUITS[layout.params["fruit"]].rest_height
    return BLOCK_HALF if category == "toy" else ERASER_HALF[2]


def item_label(category: str, layout: Layout) -> str:
    if category == "fruit":
        return layout.params["fruit"]
    color = layout.params["colors"][category]
    return f"{color} toy block" if category == "toy" else f"{color} eraser"


def slide(view: "SimView", level: int) -> float:
    return view.joint_pos(drawer_joint("cabinet", level))


def in_drawer(view: "SimView", body: str, level: int) -> bool:
    """``body``'s origin inside drawer ``level``'s walls, between its floor and a little above its rim."""
    drawer = drawer_name("cabinet", level)
    rel = view.body_rot(drawer).T @ (view.body_pos(body) - view.body_pos(drawer))  # drawer frame
    hx, hy = CABINET.inner_half
    return bool(
        abs(rel[0] - hx) < hx and abs(rel[1]) < hy and CABINET.floor_thickness < rel[2] < CABINET.drawer_height + 0.01
    )


@register
class DrawerOrganization(Task):
    name = "drawer_organization"
    title = "Drawer Organization"
    category = "long-horizon"
    description = "Place items into correct drawer levels by category"
    robots = ("aloha",)
    steps = tuple(
        RubricStep(f"{what}_{level}", 1.0, f"{LEVELS[i]} drawer: {what}")
        for i, level in enumerate(LEVELS)
        for what in ("open", "place", "close")
    ) + (RubricStep("retract", 1.0, "retract"),)
    max_steps = 2000

    def sample_layout(self, seed: int) -> Layout:
        rng = np.random.default_rng(seed)
        front = [rng.uniform(0.65, 0.68), rng.uniform(-0.02, 0.02)]
        items = scatter(rng, len(CATEGORIES), [0.36, -0.2], [0.44, 0.2], min_dist=0.1)
        levels = rng.permutation(len(LEVELS))
        colors = rng.choice(ITEM_COLORS, size=2, replace=False)
        return Layout(
            seed,
            {
                "cabinet": np.round(front, 4).tolist(),
                "cabinet_yaw": round(float(rng.uniform(-0.06, 0.06)), 4),
                "drawer_of": {c: LEVELS[int(levels[i])] for i, c in enumerate(CATEGORIES)},
                "items": {c: items[i].round(4).tolist() for i, c in enumerate(CATEGORIES)},
                "item_yaw": {c: round(float(rng.uniform(-np.pi / 2, np.pi / 2)), 4) for c in CATEGORIES},
                "fruit": str(rng.choice(FRUIT_KINDS)),
                "colors": {"toy": str(colors[0]), "stationery": str(colors[1])},
            },
        )

    def build(self, spec: "mujoco.MjSpec", layout: Layout) -> None:
        scene.add_table(spec)
        z = scene.TABLE_HEIGHT
        fx, fy = layout.params["cabinet"]
        add_cabinet(spec, spec.worldbody, "cabinet", [fx, fy, z], CABINET, yaw=layout.params["cabinet_yaw"])
        p = layout.params
        for c in CATEGORIES:
            x, y = p["items"][c]
            at = [x, y, z + item_rest(c, layout)]
            yaw = p["item_yaw"][c]
            if c == "fruit":
                objects.add_fruit(spec.worldbody, "fruit", p["fruit"], at, yaw=yaw)
            elif c == "toy":
                objects.add_box(spec.worldbody, "toy", at, [BLOCK_HALF] * 3, p["colors"]["toy"], yaw=yaw, mass=0.04)
            else:
                objects.add_box(
                    spec.worldbody, "stationery", at, ERASER_HALF, p["colors"]["stationery"], yaw=yaw, mass=0.02
                )

    def instruction(self, layout: Layout) -> Instruction:
        where = layout.params["drawer_of"]
        by_level = {level: c for c, level in where.items()}
        steps: list[str] = []
        for level in reversed(LEVELS):  # the expert's order: top first
            label = item_label(by_level[level], layout)
            steps += [
                f"Open the {level} drawer.",
                f"Put the {label} into the {level} drawer.",
                f"Close the {level} drawer.",
            ]
        steps.append("Return both arms to their rest pose.")
        rule = ", ".join(f"{CATEGORY_WORDS[c]} in the {where[c]} drawer" for c in CATEGORIES)
        return Instruction(
            goal=f"Sort the items into the drawers by category: {rule}.",
            steps=tuple(steps),
            paraphrases=(
                f"Put each item into its drawer ({rule}) and close every drawer afterwards.",
                f"Organize the cabinet: {rule}; open each drawer, put the item in, and shut it.",
                f"Store the items by category with {rule}, closing the drawers when done.",
            ),
        )

    def evaluate(self, view: "SimView", layout: Layout, scored: frozenset[str]) -> set[str]:
        where = layout.params["drawer_of"]
        by_level = {LEVELS.index(level): c for c, level in where.items()}
        done: set[str] = set()
        for level, name in enumerate(LEVELS):
            item = by_level[level]
            inside = in_drawer(view, item, level)
            if slide(view, level) > OPEN_AT:
                done.add(f"open_{name}")
            if inside and predicates.held_by(view, item) is None:
                done.add(f"place_{name}")
            if f"place_{name}" in scored | done and inside and slide(view, level) < SHUT_AT:
                done.add(f"close_{name}")
        others = {s.key for s in self.steps} - {"retract"}
        if others <= (scored | done) and predicates.retracted(view, predicates.home_ee_base(view), list(CATEGORIES)):
            done.add("retract")
        return done

    def expert(self, layout: Layout) -> PlannedExpert:
        where = layout.params["drawer_of"]

        def plan(view: "SimView"):
            frames = arm_frames(view)
            steps: list = [ready_both()]
            for level in reversed(range(len(LEVELS))):
                item = next(c for c, name in where.items() if name == LEVELS[level])
                rest = item_rest(item, layout)
                drop_b = base_point(view, drop_world(view, level, rest, 0.0, opened=PULL))
                # One arm carries the item, the other works the drawer, so the item is already up in the
                # air when the drawer opens: nothing reaches under an open drawer, and the item arm never
                # turns to a handle. Of the two ways to share the work, the one with the shorter reach.
                item_b = base_point(view, view.body_pos(item))
                handle_b = base_point(view, handle_world(view, level))
                i_arm, h_arm = min(
                    (("left", "right"), ("right", "left")),
                    key=lambda ih: max(
                        frames[ih[0]].reach(item_b), frames[ih[0]].reach(drop_b), frames[ih[1]].reach(handle_b)
                    ),
                )
                side = PLACE_SIDE if frames[i_arm].mount[1] > drop_b[1] else -PLACE_SIDE
                take, put = item_segments(frames[i_arm], item, level, rest, side)
                steps += [
                    {i_arm: take},
                    {h_arm: handle_segments(view, h_arm, level, PULL)},
                    {i_arm: put},
                    {h_arm: handle_segments(view, h_arm, level, -PULL)},
                ]
            return with_retreats([*steps, home_both()])

        return PlannedExpert(plan)


# --- expert pieces -----------------------------------------------------------------------------------


def handle_world(view: "SimView", level: int) -> np.ndarray:
    return view.data.site(f"{drawer_name('cabinet', level)}/handle").xpos.copy()  # (3,)


def drop_world(view: "SimView", level: int, rest: float, side: float, opened: float | None = None) -> np.ndarray:
    """(3,) world: where an item's origin rests in drawer ``level``, slid out by ``opened`` (None: as it is now).

    ``side`` (drawer frame y) shifts it towards the placing arm: the top drawer is high, and a
    top-down release over its middle is at the edge of the far arm's reach.
    """
    drawer = drawer_name("cabinet", level)
    rot = view.body_rot(drawer)
    pos = view.body_pos(drawer)
    if opened is not None:
        pos = pos + rot[:, 0] * (slide(view, level) - opened)  # the drawer's slide axis is its -x
    return pos + rot @ np.array([PLACE_X, side, CABINET.floor_thickness + rest])


def cabinet_axis_base(view: "SimView") -> np.ndarray:
    """(3,) base frame: the way into the cabinet (a drawer slides out against it)."""
    _, rot = view.to_base(view.body_pos("cabinet"), view.body_rot("cabinet"))
    return rot[:, 0]


def handle_segments(view: "SimView", arm: str, level: int, pull: float) -> list[Segment]:
    """Take drawer ``level``'s handle from the front, slide the drawer ``pull`` out (negative: in), let go."""
    axis = cabinet_axis_base(view)
    rot = pitched_rot(float(np.arctan2(axis[1], axis[0])), HANDLE_PITCH)
    approach = rot[:, 0]

    def bar(v: "SimView") -> np.ndarray:
        return base_point(v, handle_world(v, level))

    cache: dict[str, np.ndarray] = {}

    def at_bar(v: "SimView") -> np.ndarray:
        cache["bar"] = bar(v)
        return cache["bar"]

    return [
        # Line up well in front of the handle first: a straight line from the ready pose to it sweeps
        # along the fronts, and the open drawer's sticks out.
        Move(
            lambda v: bar(v) - approach * HANDLE_BACKOFF - axis * HANDLE_STAGE,
            rot,
            gripper=OPEN,
            speed=0.3,
            angular_speed=1.5,
            tol=0.03,
            timeout=1.0,
        ),
        Move(lambda v: bar(v) - approach * HANDLE_BACKOFF, rot, speed=0.2),
        Move(at_bar, rot, speed=0.12, tol=0.006),
        Grip(CLOSED, 0.5),
        Move(lambda v: cache["bar"] - axis * pull, rot, speed=0.1, tol=0.01, timeout=1.5),
        Grip(OPEN, 0.4),
        Move(
            lambda v: np.asarray(v.ee_pose_base(arm)[0]) - approach * HANDLE_BACKOFF,
            rot,
            speed=0.2,
            tol=0.02,
            timeout=1.0,
        ),
        # Well back from the handle, so the way to the ready pose does not sweep through it.
        Move(lambda v: np.asarray(v.ee_pose_base(arm)[0]) - axis * HANDLE_CLEAR, rot, speed=0.3, tol=0.02, timeout=1.0),
    ]


# How each item is taken: (closing yaw offset from the body's x axis, its symmetry); a fruit is round.
ITEM_GRASP = {"fruit": (0.0, 0.0), "toy": (0.0, np.pi / 2), "stationery": (np.pi / 2, np.pi)}


def item_segments(
    frame: ArmFrame, item: str, level: int, rest: float, side: float
) -> tuple[list[Segment], list[Segment]]:
    """(take, put): top-down pick of ``item``; its release over the drawer, fingers closing along the drawer's width.

    Closing across the drawer keeps the gripper's wide parts (its finger mounts and cross bar) off
    the drawer fronts above the open one.
    """
    offset, symmetry = ITEM_GRASP[item]

    def drop_b(view: "SimView") -> np.ndarray:
        return base_point(view, drop_world(view, level, rest, side))

    # Each yaw nearest the arm's untwisted one where it is used, so the wrist never nears its limits.
    def place_yaw(view: "SimView") -> float:
        _, rot = view.to_base(view.body_pos("cabinet"), view.body_rot("cabinet"))
        across = float(np.arctan2(rot[1, 1], rot[0, 1]))
        return grasp_yaw(across, frame.yaw_at(drop_b(view)), np.pi)

    def grasp_rot(view: "SimView") -> np.ndarray:
        at = base_point(view, view.body_pos(item))
        _, rot = view.to_base(view.body_pos(item), view.body_rot(item))
        body_yaw = float(np.arctan2(rot[1, 0], rot[0, 0])) + offset
        yaw = frame.yaw_at(at) if symmetry <= 0 else grasp_yaw(body_yaw, frame.yaw_at(at), symmetry)
        return top_down_rot(yaw)

    def place_rot(view: "SimView") -> np.ndarray:
        return top_down_rot(place_yaw(view))

    def rise(view: "SimView") -> np.ndarray:
        # Straight up to the height the release hovers at before moving over: a drawer's front stands
        # taller than its walls, and a diagonal climb would drag the item against it.
        ee = np.asarray(view.ee_pose_base(frame.arm)[0], dtype=float)
        return np.array([ee[0], ee[1], drop_b(view)[2] + GRASP.grasp_dz + GRASP.release_dz + GRASP.hover])

    take = [
        Move(lambda v: body_point(item)(v) + [0.0, 0.0, 0.14], grasp_rot, gripper=OPEN, speed=0.35, angular_speed=1.5),
        *pick(body_point(item), grasp_rot, GRASP),
    ]
    put = [
        Move(rise, None, speed=0.3),
        *place(drop_b, place_rot, GRASP),
        # Back out over the drawer's front before anything else: the way down to the ready pose
        # would otherwise catch the fingers on it.
        Move(
            lambda v: np.asarray(v.ee_pose_base(frame.arm)[0]) - cabinet_axis_base(v) * CLEAR_BACK,
            None,
            speed=0.3,
            tol=0.02,
            timeout=1.0,
        ),
    ]
    return take, put
