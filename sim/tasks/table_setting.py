"""Table Setting: set one Western-style place: fold the napkin, push the plate onto its mat, lay the cutlery and cup.

Rubric (report appendix): "Fold napkin (2), 1 pt per step (7 steps)". That sums to 9, so the retract
(1) step every other task ends with brings it to 10. The seven placements, each checked against
the place mat (the setting's fixed frame, robot side = the diner's side):

1. plate: the plate pushed onto the mat (centre within ``PLATE_TOL``);
2. fork: left of the plate, along the table's depth, tines away from the diner;
3. knife: right of the plate, likewise;
4. spoon: right of the knife, likewise;
5. dessert spoon: above the plate, lying across, bowl to the left;
6. cup: top right, above the knife, upright;
7. napkin: folded and lying flat in its place left of the fork (the napkin starts unfolded in that
   place, so this step credits a fold that keeps it there, once the fork is laid).

The napkin is a MuJoCo 2D flex (:mod:`sim.tasks.flex`), a 5 x 5 grid of vertices on inextensible
edges, limp: flex elasticity needs an integrator other than the scenes' ``implicitfast``, so it has
no bending stiffness. Its near edge is sewn (one equality ``connect`` per vertex) to a rigid hem
bar, which the gripper pinches: a ViperX pinch of a bare flex corner lets it slip out, and a limp
sheet lifted by one corner bunches up towards it, while one hanging from a straight hem turns over
flat. "Fold" is judged from the flex vertices alone: every vertex of the near half lies (in plan)
on its mirror image in the far half, the fold line (middle row) keeps its length, all of it lies
flat and the hem is let go. Flex self-collision is off (as in :mod:`sim.tasks.flex`), so the two
layers of the folded napkin coincide rather than stack.
Cutlery and the cup (a plain cylinder tumbler) are picked top-down; the plate, too wide for the
fingers, is pushed onto its mat by the closed fingertips.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import mujoco
import numpy as np

from sim import scene
from sim.tasks import flex, objects, predicates
from sim.tasks.base import Instruction, Layout, RubricStep, Task, register
from sim.tasks.carry import body_origin, carry_target, ee_offset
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
    pick_place_body,
    place,
    ready_both,
    top_down_rot,
)
from sim.tasks.vessels import add_plate, add_spoon

if TYPE_CHECKING:  # pragma: no cover
    from sim.view import SimView

Z = scene.TABLE_HEIGHT
# Napkin: N x N vertices, row-major; row 0 (nearest the diner) is sewn to the hem bar.
N = 5
SPACING = 0.024  # 9.6 cm square
RADIUS = 0.003
NAPKIN_MASS = 0.02
NAPKIN_FRICTION = 2.5  # a cotton napkin grips the table cloth: its flat half holds while the other turns over
HEM = tuple(range(N))  # the near edge (grid row 0), sewn to the rigid hem bar
FAR_EDGE = tuple(range(N * (N - 1), N * N))  # the edge the hem folds onto
FOLD_ROW = tuple(range(N * (N // 2), N * (N // 2 + 1)))  # the middle row: the fold line
SIDE = float((N - 1) * SPACING)
HEM_HALF = (0.006, SIDE / 2 + 0.006, 0.008)  # (across, along, up)
HEM_GAP = 0.011  # hem bar centre beyond the near edge
FOLDED = 0.025  # each near-half vertex this close (horizontally) to its mirror image in the far half
SPREAD = 0.85  # the fold line keeps this share of its length
FLAT = 0.02  # every vertex this low over the table: lying, not lifted

PLATE_RADIUS = 0.075
PLATE_TOL = 0.03
MAT_HALF = (0.1, 0.1)
HANDLE_HALF = (0.045, 0.007, 0.008)
CUTLERY_HEADS = {  # head half extents (along, across, thick): boxes for fork and knife, ellipsoids for spoons
    "fork": (0.028, 0.012, 0.004),
    "knife": (0.04, 0.009, 0.003),
    "spoon": (0.022, 0.014, 0.006),
    "dessert_spoon": (0.018, 0.011, 0.005),
}
SILVER, GOLD = (0.75, 0.76, 0.8, 1.0), (0.85, 0.7, 0.3, 1.0)
CUTLERY_COLORS = {"fork": SILVER, "knife": SILVER, "spoon": SILVER, "dessert_spoon": GOLD}
CUP_RADIUS, CUP_HALF_HEIGHT = 0.024, 0.04
# Goal spots (utensils: the handle's centre) relative to the mat centre, x away from the diner, y to the
# diner's left, and headings; utensils reach 9 cm beyond their handle's centre, so they sit back.
GOALS = {
    "fork": ((-0.035, 0.115), 0.0),
    "knife": ((-0.035, -0.115), 0.0),
    "spoon": ((-0.035, -0.15), 0.0),
    "dessert_spoon": ((0.11, 0.0), np.pi / 2),
    "cup": ((0.125, -0.13), 0.0),
}
NAPKIN_OFFSET = (0.0, 0.195)  # napkin centre from the mat centre
ZONE = (0.035, 0.015)  # cutlery origin within this of its spot
CUP_TOL = 0.03
HEADING_TOL = np.deg2rad(25.0)
NAPKIN_ZONE = (0.06, 0.04)
CUTLERY = tuple(CUTLERY_HEADS)
PROPS = ("plate", *CUTLERY, "cup", "napkin_hem")


def add_cutlery(parent: mujoco.MjsBody, name: str, xy, yaw: float) -> None:
    """A fork or knife lying flat: a box handle (origin at its centre, on the table) and a flat head along +x.

    Laid out like :func:`~sim.tasks.vessels.add_spoon` (which builds the spoons), with a flat box head.
    """
    body = parent.add_body(name=name, pos=[xy[0], xy[1], Z], quat=objects.yaw_quat(yaw))
    body.add_freejoint(name=f"{name}/free")
    hx, hy, hz = HANDLE_HALF
    ex, ey, ez = CUTLERY_HEADS[name]
    rgba = objects.color(CUTLERY_COLORS[name])
    for part, size, pos in (("handle", (hx, hy, hz), (0.0, 0.0, hz)), ("head", (ex, ey, ez), (hx + ex, 0.0, ez))):
        g = body.add_geom(name=f"{name}/{part}", type=mujoco.mjtGeom.mjGEOM_BOX, size=size, pos=pos, rgba=rgba)
        g.mass = 0.02
        g.condim = 4
        g.friction = [1.0, 0.005, 0.0001]


def napkin_grid(center, yaw: float) -> np.ndarray:
    """(N * N, 3) flat vertex positions, row-major, rows along ``yaw`` (row 0 nearest the diner at yaw 0)."""
    i, j = np.meshgrid(np.arange(N), np.arange(N), indexing="ij")
    local = (np.c_[i.ravel(), j.ravel()] - (N - 1) / 2) * SPACING  # (N * N, 2)
    c, s = np.cos(yaw), np.sin(yaw)
    xy = local @ np.array([[c, s], [-s, c]]) + np.asarray(center)
    return np.c_[xy, np.full(len(xy), Z + RADIUS + 0.0005)]


def hem_pose(points: np.ndarray) -> tuple[np.ndarray, float]:
    """(centre, yaw) of the hem bar: just beyond the near edge, resting on the table, along it."""
    u = points[FAR_EDGE, :2].mean(axis=0) - points[HEM, :2].mean(axis=0)
    u = u / np.linalg.norm(u)
    centre = points[HEM, :2].mean(axis=0) - u * HEM_GAP
    return np.array([*centre, Z + HEM_HALF[2]]), float(np.arctan2(u[1], u[0]))


def add_napkin(spec: mujoco.MjSpec, points: np.ndarray) -> None:
    elements = []
    for i in range(N - 1):
        for j in range(N - 1):
            a, b, c, d = i * N + j, i * N + j + 1, (i + 1) * N + j, (i + 1) * N + j + 1
            elements += [a, b, d, a, d, c]
    flex.attach_flexcomp(
        spec,
        "napkin",
        f'dim="2" point="{flex.numbers(points)}" element="{" ".join(map(str, elements))}" '
        f'radius="{RADIUS}" mass="{NAPKIN_MASS}" rgba="0.85 0.2 0.25 1"',
    )
    cloth = next(f for f in spec.flexes if f.name == "napkin/napkin")
    cloth.friction = [NAPKIN_FRICTION, 0.005, 0.0001]
    centre, yaw = hem_pose(points)
    objects.add_box(spec.worldbody, "napkin_hem", centre, HEM_HALF, (0.6, 0.1, 0.12, 1.0), yaw=yaw, mass=0.01)
    names = flex.vertex_names("napkin", N * N)
    for k in HEM:
        pin = spec.add_equality(
            name=f"napkin_hem_{k}", type=mujoco.mjtEq.mjEQ_CONNECT, objtype=mujoco.mjtObj.mjOBJ_BODY
        )
        pin.name1, pin.name2 = names[k], "napkin_hem"
        pin.data[:3] = 0.0  # the vertex itself, held where it starts relative to the bar
        pin.solref = [0.005, 1.0]


def napkin_folded(view: "SimView") -> bool:
    """The near edge lies on the far edge, the fold line at full length, all flat and let go."""
    v = flex.vertices(view, "napkin")  # (N * N, 3)
    grid = v.reshape(N, N, 3)  # (row, column, xyz), row 0 the hem
    mirrored = grid[: N // 2, :, :2] - grid[::-1][: N // 2, :, :2]  # each near row against its far partner
    close = bool(np.all(np.linalg.norm(mirrored, axis=-1) < FOLDED))
    line = np.linalg.norm(v[FOLD_ROW[0], :2] - v[FOLD_ROW[-1], :2]) > SPREAD * SIDE
    flat = bool(np.all(v[:, 2] < Z + FLAT))
    return bool(close and line and flat and predicates.held_by(view, "napkin_hem") is None)


def heading(view: "SimView", body: str) -> float:
    rot = view.body_rot(body)
    return float(np.arctan2(rot[1, 0], rot[0, 0]))


def cutlery_placed(view: "SimView", name: str, mat) -> bool:
    (dx, dy), yaw = GOALS[name]
    spot = np.asarray(mat) + [dx, dy]
    pos = view.body_pos(name)
    off = pos[:2] - spot
    c, s = np.cos(yaw), np.sin(yaw)
    local = np.abs([c * off[0] + s * off[1], -s * off[0] + c * off[1]])
    aligned = abs(np.angle(np.exp(1j * (heading(view, name) - yaw)))) < HEADING_TOL
    return bool(np.all(local < ZONE) and aligned and pos[2] < Z + 0.01 and predicates.held_by(view, name) is None)


@register
class TableSetting(Task):
    name = "table_setting"
    title = "Table Setting"
    category = "deformable"
    description = "Set a Western-style table: fold napkin, place plate, cutlery, etc."
    robots = ("aloha",)
    steps = (
        RubricStep("fold_napkin", 2.0, "fold napkin"),
        RubricStep("plate", 1.0, "place the plate on its mat"),
        RubricStep("fork", 1.0, "fork left of the plate"),
        RubricStep("knife", 1.0, "knife right of the plate"),
        RubricStep("spoon", 1.0, "spoon right of the knife"),
        RubricStep("dessert_spoon", 1.0, "dessert spoon above the plate"),
        RubricStep("cup", 1.0, "cup at the top right"),
        RubricStep("napkin", 1.0, "folded napkin left of the fork"),
        RubricStep("retract", 1.0, "retract"),
    )
    max_steps = 600

    def sample_layout(self, seed: int) -> Layout:
        rng = np.random.default_rng(seed)
        mat = np.array([rng.uniform(0.5, 0.52), rng.uniform(-0.015, 0.015)])
        u = lambda a, b: float(rng.uniform(a, b))  # noqa: E731
        starts = {
            "plate": [mat[0] - u(0.08, 0.1), mat[1] + u(-0.015, 0.0)],
            "fork": [u(0.36, 0.38), u(0.1, 0.11)],
            "dessert_spoon": [u(0.62, 0.64), u(0.04, 0.06)],
            "knife": [u(0.36, 0.39), u(-0.13, -0.11)],
            "spoon": [u(0.36, 0.39), u(-0.2, -0.18)],
            "cup": [u(0.6, 0.62), u(-0.23, -0.2)],
        }
        yaws = {k: round(GOALS[k][1] + u(-0.15, 0.15) * (1 if k == "fork" else 2), 4) for k in CUTLERY}
        return Layout(
            seed,
            {
                "mat": mat.round(4).tolist(),
                "starts": {k: np.round(v, 4).tolist() for k, v in starts.items()},
                "yaws": yaws,
                "napkin_yaw": round(u(-0.2, 0.2), 4),
            },
        )

    def build(self, spec: mujoco.MjSpec, layout: Layout) -> None:
        scene.add_table(spec)
        p = layout.params
        mat = np.asarray(p["mat"])
        objects.add_patch(spec.worldbody, "mat", [*mat, Z], MAT_HALF, (0.35, 0.55, 0.4, 1.0))
        add_plate(spec.worldbody, "plate", [*p["starts"]["plate"], Z], PLATE_RADIUS, "white")
        for name in ("fork", "knife"):
            add_cutlery(spec.worldbody, name, p["starts"][name], p["yaws"][name])
        for name in ("spoon", "dessert_spoon"):
            xy = p["starts"][name]
            add_spoon(
                spec.worldbody,
                name,
                [*xy, Z],
                CUTLERY_COLORS[name],
                yaw=p["yaws"][name],
                handle_half=HANDLE_HALF,
                head_half=CUTLERY_HEADS[name],
            )
        objects.add_cylinder(
            spec.worldbody,
            "cup",
            [*p["starts"]["cup"], Z + CUP_HALF_HEIGHT],
            CUP_RADIUS,
            CUP_HALF_HEIGHT,
            "blue",
            mass=0.05,
        )
        add_napkin(spec, napkin_grid(mat + NAPKIN_OFFSET, p["napkin_yaw"]))

    def instruction(self, layout: Layout) -> Instruction:
        return Instruction(
            goal="Set the table: fold the napkin, put the plate on the mat, and lay the cutlery and the cup.",
            steps=(
                "Fold the napkin in half, corner to corner.",
                "Push the plate onto the place mat.",
                "Lay the fork to the left of the plate.",
                "Lay the knife to the right of the plate.",
                "Lay the spoon to the right of the knife.",
                "Lay the dessert spoon above the plate.",
                "Put the cup at the top right, above the knife.",
                "Leave the folded napkin to the left of the fork.",
                "Return both arms to their rest pose.",
            ),
            paraphrases=(
                "Lay a Western place setting: napkin folded, plate, fork, knife, spoons and cup.",
                "Set a place at the table with the plate on the mat, cutlery around it and a folded napkin.",
                "Arrange the dinner setting: fold the napkin and put the plate, cutlery and cup in their places.",
            ),
        )

    def evaluate(self, view: "SimView", layout: Layout, scored: frozenset[str]) -> set[str]:
        mat = np.asarray(layout.params["mat"])
        done: set[str] = set()
        if napkin_folded(view):
            done.add("fold_napkin")
        plate = view.body_pos("plate")
        upright = view.body_rot("plate")[2, 2] > np.cos(np.deg2rad(10.0))
        if upright and np.linalg.norm(plate[:2] - mat) < PLATE_TOL and predicates.held_by(view, "plate") is None:
            done.add("plate")
        for name in CUTLERY:
            if cutlery_placed(view, name, mat):
                done.add(name)
        (dx, dy), _ = GOALS["cup"]
        cup = view.body_pos("cup")
        cup_up = view.body_rot("cup")[2, 2] > np.cos(np.deg2rad(15.0))
        if cup_up and np.linalg.norm(cup[:2] - mat - [dx, dy]) < CUP_TOL and predicates.held_by(view, "cup") is None:
            done.add("cup")
        centre = flex.vertices(view, "napkin")[:, :2].mean(axis=0)
        if (
            {"fold_napkin", "fork"} <= (scored | done)
            and napkin_folded(view)
            and predicates.in_rect(centre, mat + NAPKIN_OFFSET, NAPKIN_ZONE)
            and centre[1] > view.body_pos("fork")[1] + 0.03
        ):
            done.add("napkin")
        rest = {s.key for s in self.steps} - {"retract"}
        if rest <= (scored | done) and predicates.retracted(view, predicates.home_ee_base(view), PROPS):
            done.add("retract")
        return done

    def expert(self, layout: Layout) -> PlannedExpert:
        def plan(view: "SimView"):
            frames = arm_frames(view)
            left, right = frames["left"], frames["right"]
            return [
                ready_both(),
                {"left": fold_segments(left), "right": push_plate_segments(view, right, layout)},
                {
                    "left": cutlery_segments(view, left, "fork", layout),
                    "right": cutlery_segments(view, right, "knife", layout),
                },
                {
                    "left": cutlery_segments(view, left, "dessert_spoon", layout),
                    "right": cutlery_segments(view, right, "spoon", layout),
                },
                ("right", cup_segments(view, right, layout)),
                home_both(),
            ]

        return PlannedExpert(plan)


# --- expert pieces -----------------------------------------------------------------------------------

FINGERTIP = 0.0137  # from the EE down to the fingertips, pointing down
# The EE closes 7.5 mm over the bar's centre, its fingertips ~2 mm over the table. At 1.5 mm they
# pressed into the table cloth, the fingers closed dragging on it, and whether the bar snapped into
# them turned on a fraction of a millimetre: 6 of 10 expert-oracle folds at 0.1 s latency failed.
HEM_GRASP = PickPlaceParams(grasp_dz=0.0075, hover=0.015, close_time=0.5)
ARC = 1.0  # the corner's swing radius, a share of its distance from the fold line
ARC_DEGREES = (35.0, 70.0, 105.0, 140.0, 180.0)
# Half open: the fingers straddle a handle without landing on the plate's rim or a neighbour.
CUTLERY_OPEN = 0.5
CUTLERY_GRASP = PickPlaceParams(
    grasp_dz=0.0095, hover=0.08, close_time=0.5, release_dz=0.004, open_width=CUTLERY_OPEN, release_width=CUTLERY_OPEN
)
CUP_GRASP = PickPlaceParams(grasp_dz=0.012, hover=0.09)
PUSH_TIP = 0.006  # fingertips this high over the table while pushing: below the plate's rim
PUSH_GAP = 0.02  # start this far behind the plate's edge


def fold_segments(frame: ArmFrame) -> list[Segment]:
    """Pick the hem bar and swing the near edge over the fold line onto the far edge: the napkin folds in half.

    The edge travels on a half circle about the fold line at its own distance from it, so the near
    half turns over hanging from the bar (each grid column a chain: nothing pulls along the fold
    line) without being dragged; the bar, held rigidly, keeps its start offset from the edge.
    """
    arm = frame.arm
    cache: dict[str, np.ndarray] = {}

    def arc_point(theta: float):
        def target(view: "SimView") -> np.ndarray:
            if "line" not in cache:
                v = flex.vertices(view, "napkin")
                cache["line"] = v[list(FOLD_ROW)].mean(axis=0)
                edge = v[list(HEM)].mean(axis=0)
                u = cache["line"] - edge
                u[2] = 0.0
                cache["r"] = np.linalg.norm(u)
                cache["u"] = u / cache["r"]
                cache["offset"] = view.body_pos("napkin_hem") - edge  # held fixed in the hand
            r = ARC * cache["r"]
            edge = cache["line"] - cache["u"] * r * np.cos(theta) + [0.0, 0.0, r * np.sin(theta) + 3 * RADIUS]
            return edge + cache["offset"]

        return carry_target(arm, body_origin("napkin_hem"), target)

    def grasp_rot(view: "SimView") -> np.ndarray:
        at = base_point(view, view.body_pos("napkin_hem"))
        return top_down_rot(grasp_yaw(heading(view, "napkin_hem") - view.base_yaw(), frame.yaw_at(at), np.pi))

    swing = [Move(arc_point(t), None, speed=0.1, timeout=3.0) for t in np.deg2rad(ARC_DEGREES)]
    return [
        *pick(body_point("napkin_hem"), grasp_rot, HEM_GRASP),
        *swing,
        Grip(OPEN, 0.4),
        Move(ee_offset(arm, (0.0, 0.0, 0.08)), None, speed=0.2),
    ]


def push_plate_segments(view: "SimView", frame: ArmFrame, layout: Layout) -> list[Segment]:
    """Closed fingertips lowered behind the plate, then moved straight through to push it onto the mat."""
    start = view.body_pos("plate")[:2]
    mat = np.asarray(layout.params["mat"])
    d = mat - start
    dist = float(np.linalg.norm(d))
    d = d / dist
    behind = start - d * (PLATE_RADIUS + PUSH_GAP)
    z = Z + PUSH_TIP + FINGERTIP
    a = base_point(view, [*behind, z])
    b = base_point(view, [*(behind + d * (dist + PUSH_GAP)), z])
    # The fingers close across the push direction, so both pads meet the rim.
    rot = top_down_rot(grasp_yaw(float(np.arctan2(d[1], d[0])) + np.pi / 2, frame.yaw_at(a), np.pi))
    return [
        Move(a + [0.0, 0.0, 0.08], rot, gripper=CLOSED, speed=0.4, angular_speed=1.5),
        Move(a, rot, speed=0.15, tol=0.006),
        Move(b, rot, speed=0.06, timeout=4.0),
        Move(b + [0.0, 0.0, 0.08], rot, speed=0.2),
    ]


def cutlery_segments(view: "SimView", frame: ArmFrame, name: str, layout: Layout) -> list[Segment]:
    """Pick a utensil by its handle (fingers across it) and lay it on its spot with its goal heading."""
    (dx, dy), goal_yaw = GOALS[name]
    spot = base_point(view, [*(np.asarray(layout.params["mat"]) + [dx, dy]), Z])
    start_yaw = float(layout.params["yaws"][name]) - view.base_yaw()
    grasp = base_point(view, view.body_pos(name))
    across = grasp_yaw(start_yaw + np.pi / 2, frame.yaw_at(grasp), np.pi)
    twist = across - start_yaw  # the utensil's heading in the hand
    rot_pick = top_down_rot(across)
    rot_place = top_down_rot(goal_yaw - view.base_yaw() + twist)
    return [
        Move(grasp + [0.0, 0.0, 0.14], rot_pick, gripper=CUTLERY_OPEN, speed=0.4, angular_speed=1.5),
        *pick(grasp, None, CUTLERY_GRASP),
        *place(spot, rot_place, CUTLERY_GRASP),
    ]


def cup_segments(view: "SimView", frame: ArmFrame, layout: Layout) -> list[Segment]:
    (dx, dy), _ = GOALS["cup"]
    spot = base_point(view, [*(np.asarray(layout.params["mat"]) + [dx, dy]), Z + CUP_HALF_HEIGHT])
    return pick_place_body(frame, "cup", spot, CUP_GRASP, symmetry=0.0)
