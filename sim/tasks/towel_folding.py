"""Towel Folding: two towels, each picked up, spread flat, folded in half and placed on the mat.

Rubric (report appendix), per towel: pick up (1), spread (1.5), fold (1.5), place (1).

A towel is a MuJoCo 2D flex (:mod:`sim.tasks.flex`): an :data:`N` x :data:`N` grid of vertices on
inextensible edges, limp (no elastic stiffness, see :mod:`sim.tasks.flex`), self-colliding so a
fold's two layers rest one on the other. Pinching the flex itself with the ViperX fingers is
unreliable (a corner vertex slips out and the towel bunches), so each corner carries a small rigid
tab, like a real towel's hanging loop, tied to its corner vertex by a ball (``connect``) constraint;
the fingers pinch tabs. Contacts: see :data:`TOWEL_BITS`.

A towel starts dog-eared: the corner it will be folded by is turned over onto its middle, along a
crease of grid edges, so the start keeps every edge at its flat rest length (flexcomp takes the rest
shape from the points it is given; a flat grid is built and the dog-ear is an isometric fold of it).
Predicates read the flex vertices only:

* pick up: an arm holds one of the towel's tabs and part of the towel is :data:`LIFT` off the table;
* spread: the towel lies flat, its signed top-view area (a flipped-over part counts negative) at
  least :data:`SPREAD` of the flat area and both diagonals at least :data:`SPREAD` of full length;
* fold (once spread): folded in half along the diagonal through corners 0 and N*N-1: every vertex
  lies over its mirror image across that diagonal, the diagonal still at full length, and the two
  halves layered, one lying above the other;
* place (once folded): let go, still folded, every vertex on the mat and its middle on the towel's half.

The expert works both towels at once, one arm each (left arm towel 1, right arm towel 2): turn the
dog-ear back (pick up, spread), fold the corner onto the opposite one (fold), then, in turns, carry
the folded towel by its corner tabs to the mat. Known gap: that carry does not yet keep the towel
folded (the fingers hold one of the two stacked corner tabs, the other slides off and the towel
opens), so the expert reaches 80 of 100, not the place steps.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import mujoco
import numpy as np

from sim import scene
from sim.errors import SimError
from sim.tasks import flex
from sim.tasks.base import Instruction, Layout, RubricStep, Task, register
from sim.tasks.objects import add_box, add_patch
from sim.tasks.primitives import (
    OPEN,
    ArmFrame,
    Grip,
    Move,
    PickPlaceParams,
    PlannedExpert,
    Segment,
    arm_frames,
    base_point,
    grasp_yaw,
    home_both,
    pick,
    ready_both,
    top_down_rot,
)

if TYPE_CHECKING:  # pragma: no cover
    from sim.view import SimView

N = 4  # vertices per side: coarse, so the limp towel keeps its shape
SPACING = 0.06  # towel side 18 cm
RADIUS = 0.004  # half the towel's thickness
MASS = 0.025
TOWELS = ("towel_1", "towel_2")
CORNERS = (0, N - 1, N * N - 1, N * (N - 1))  # grid indices of the corners, going round
DIAGONAL = float(np.hypot(N - 1, N - 1) * SPACING)
AREA = float(((N - 1) * SPACING) ** 2)
SPREAD = 0.9  # share of the flat area / diagonal length that counts as spread
FLAT = 0.025  # every vertex this close to the table top: lying on it
PAIRED = 0.03  # a folded vertex lies this close (top view) to its mirror image
LAYERED = 0.6 * RADIUS  # the folded-over half this much above the other, on average
LIFT = 0.03
TAB_HALF = (0.008, 0.008, 0.006)
TAB_OFFSET = 0.0  # tab centre beyond its corner, along the diagonal: none, a clip over the corner
TAB_MASS = 0.004
MAT_HALF = (0.13, 0.28)
COLORS = {"towel_1": (0.2, 0.5, 0.85, 1.0), "towel_2": (0.9, 0.45, 0.45, 1.0)}
# Contact bits: the towels (contype 8, conaffinity 8) touch the table (which gets conaffinity bit 8
# added) and each other, never the robot: the arm handles a towel by its tabs only, and its links
# sweeping over a limp flex would drag it about (and mesh-flex contacts are slow). Tabs (1, 3) touch
# the table, the fingers (1, 1) and each other but not the towels, so a tab never fights the tie to
# its corner; folded corners' tabs stack, and one pinch takes both.
TOWEL_BITS = (8, 8)
FRICTION = 1.5  # towel on table: enough grip that a turned-over flap does not drag the rest along
TAB_BITS = (1, 3)


def grid(origin, yaw: float) -> np.ndarray:
    """(N * N, 2) world xy of a flat towel's vertices, row-major (index i * N + j), corner 0 at ``origin``."""
    i, j = np.meshgrid(np.arange(N), np.arange(N), indexing="ij")
    local = np.c_[i.ravel(), j.ravel()] * SPACING  # (N * N, 2)
    c, s = np.cos(yaw), np.sin(yaw)
    return local @ np.array([[c, s], [-s, c]]) + np.asarray(origin)


def flap_mirror(corner: int) -> dict[int, int]:
    """{vertex: vertex it lies on} for the dog-ear that turns ``corner`` (N-1 or N*(N-1)) over onto the middle.

    The crease runs one row in from the diagonal through ``corner``'s neighbours, along grid edges of
    :func:`triangles`, so the dog-eared towel keeps every edge's length (its rest shape is flat).
    """
    if corner == CORNERS[1]:  # (0, N-1): vertices with j - i > N - 3 mirror across j - i = N - 3
        d = N - 3
        return {i * N + j: (j - d) * N + (i + d) for i in range(N) for j in range(N) if j - i > d}
    if corner == CORNERS[3]:
        return {j * N + i: (i + N - 3) * N + (j - (N - 3)) for i in range(N) for j in range(N) if j - i > N - 3}
    raise SimError(f"only corners {CORNERS[1]} and {CORNERS[3]} dog-ear; got {corner}")


def flapped(flat_xy: np.ndarray, corner: int) -> np.ndarray:
    """(N * N, 3) vertex positions (z above the table top) with ``corner`` dog-eared over onto the middle."""
    pts = np.c_[flat_xy, np.full(len(flat_xy), RADIUS + 0.0005)]
    for k, onto in flap_mirror(corner).items():
        pts[k, :2] = flat_xy[onto]
        pts[k, 2] = 3 * RADIUS + 0.001
    return pts


def reflect(point, a, b) -> np.ndarray:
    """``point`` (xy) mirrored across the line through ``a`` and ``b``."""
    point, a, b = (np.asarray(x, float) for x in (point, a, b))
    u = (b - a) / np.linalg.norm(b - a)
    foot = a + u * float(np.dot(point - a, u))
    return 2 * foot - point


def triangles() -> np.ndarray:
    """(2 (N-1)^2, 3) the grid's triangles, counter-clockwise in the grid's own (i, j) axes."""
    out = []
    for i in range(N - 1):
        for j in range(N - 1):
            a, b, c, d = i * N + j, i * N + j + 1, (i + 1) * N + j, (i + 1) * N + j + 1
            out += [(a, c, d), (a, d, b)]
    return np.array(out)


MIRROR = np.array([j * N + i for i in range(N) for j in range(N)])  # vertex i*N+j <-> j*N+i
OFF_DIAGONAL = np.array([i * N + j for i in range(N) for j in range(N) if i < j])  # one side of the fold


def tab_name(towel: str, corner: int) -> str:
    return f"{towel}_tab_{corner}"


def _outward(flat_xy: np.ndarray, corner: int) -> np.ndarray:
    d = flat_xy[corner] - flat_xy.mean(axis=0)
    return d / np.linalg.norm(d)


def add_towel(spec: "mujoco.MjSpec", name: str, points: np.ndarray, flat_xy: np.ndarray, yaw: float) -> None:
    """The flex ``name`` through world ``points`` (N*N, 3) and a tab tied to each corner vertex."""
    flex.attach_flexcomp(
        spec,
        name,
        f'dim="2" point="{flex.numbers(points)}" element="{" ".join(map(str, triangles().ravel()))}" '
        f'radius="{RADIUS}" mass="{MASS}" rgba="{flex.numbers(COLORS[name])}"',
    )
    f = spec.flex(f"{name}/{name}")
    f.contype, f.conaffinity = TOWEL_BITS
    f.friction = [FRICTION, 0.005, 0.0001]
    f.selfcollide = mujoco.mjtFlexSelf.mjFLEXSELF_NARROW  # a fold's layers rest one on the other
    for corner in CORNERS:
        xy = points[corner, :2] + _outward(flat_xy, corner) * TAB_OFFSET
        centre = [*xy, scene.TABLE_HEIGHT + TAB_HALF[2] + (points[corner, 2] - scene.TABLE_HEIGHT - RADIUS)]
        tab = add_box(spec.worldbody, tab_name(name, corner), centre, TAB_HALF, COLORS[name], yaw=yaw, mass=TAB_MASS)
        tab.geoms[0].contype, tab.geoms[0].conaffinity = TAB_BITS
        c, s = np.cos(yaw), np.sin(yaw)
        rel = points[corner] - np.asarray(centre)  # the vertex seen from the tab centre, world axes
        anchor = [c * rel[0] + s * rel[1], -s * rel[0] + c * rel[1], rel[2]]  # in the tab's frame
        eq = spec.add_equality(
            type=mujoco.mjtEq.mjEQ_CONNECT,
            objtype=mujoco.mjtObj.mjOBJ_BODY,
            name1=tab.name,
            name2=f"{name}/{name}_{corner}",
        )
        eq.data[:3] = anchor
        eq.solref = [0.01, 1.0]


# --- predicates from the vertices ----------------------------------------------------------------------


def signed_area(verts: np.ndarray) -> float:
    """Top-view area of the towel, flipped-over triangles counting negative (so a fold in half gives ~0)."""
    tri = verts[triangles()][:, :, :2]  # (T, 3, 2)
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    area = 0.5 * (e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])
    return float(abs(area.sum()))


def diagonals(verts: np.ndarray) -> np.ndarray:
    """(2,) top-view lengths of the diagonals corner 0 - N*N-1 and N-1 - N*(N-1)."""
    v = verts[:, :2]
    return np.array([np.linalg.norm(v[CORNERS[0]] - v[CORNERS[2]]), np.linalg.norm(v[CORNERS[1]] - v[CORNERS[3]])])


def is_flat(verts: np.ndarray) -> bool:
    return bool(np.all(verts[:, 2] < scene.TABLE_HEIGHT + FLAT))


def is_spread(verts: np.ndarray) -> bool:
    return is_flat(verts) and signed_area(verts) > SPREAD * AREA and bool(np.all(diagonals(verts) > SPREAD * DIAGONAL))


def is_folded(verts: np.ndarray) -> bool:
    """Folded in half on the diagonal 0 - N*N-1: each vertex over its mirror, one half layered over the other."""
    paired = np.linalg.norm(verts[:, :2] - verts[MIRROR, :2], axis=1)  # (N*N,)
    dz = verts[OFF_DIAGONAL, 2] - verts[MIRROR[OFF_DIAGONAL], 2]
    return (
        is_flat(verts)
        and bool(np.all(paired < PAIRED))
        and diagonals(verts)[0] > SPREAD * DIAGONAL
        and abs(float(dz.mean())) > LAYERED
    )


def holder(view: "SimView", towel: str) -> str | None:
    """The arm holding one of the towel's tabs, if any."""
    for arm in view.robot.arms:
        if any(view.is_grasped(arm, tab_name(towel, c)) for c in CORNERS):
            return arm
    return None


def mat_half_centre(layout: Layout, k: int) -> np.ndarray:
    """Centre of towel ``k``'s half of the mat (towel 1 on the left, +y)."""
    return np.asarray(layout.params["mat"]) + [0.0, (1.0 if k == 1 else -1.0) * MAT_HALF[1] / 2]


def on_mat(verts: np.ndarray, layout: Layout, k: int) -> bool:
    """The whole towel on the mat, its middle on the towel's own half."""
    inside = np.all(np.abs(verts[:, :2] - np.asarray(layout.params["mat"])) < MAT_HALF)
    middle = np.abs(verts[:, :2].mean(axis=0) - mat_half_centre(layout, k))
    return bool(inside and np.all(middle < [MAT_HALF[0], MAT_HALF[1] / 2]))


@register
class TowelFolding(Task):
    name = "towel_folding"
    title = "Towel Folding"
    category = "deformable"
    description = "Sequentially pick up, spread, fold, and place 2 towels"
    robots = ("aloha",)
    steps = tuple(
        RubricStep(f"{key}_{k}", pts, f"towel {k}: {label}")
        for k in (1, 2)
        for key, pts, label in (
            ("pick_up", 1.0, "pick up"),
            ("spread", 1.5, "spread"),
            ("fold", 1.5, "fold"),
            ("place", 1.0, "place"),
        )
    )
    max_steps = 1200

    def sample_layout(self, seed: int) -> Layout:
        rng = np.random.default_rng(seed)
        mat = [round(float(rng.uniform(0.62, 0.65)), 4), round(float(rng.uniform(-0.02, 0.02)), 4)]
        towels = {}
        half = (N - 1) * SPACING / 2
        for k, towel in enumerate(TOWELS, start=1):  # towel 1 on the left (+y)
            side = 1.0 if k == 1 else -1.0
            centre = np.array([rng.uniform(0.38, 0.43), side * rng.uniform(0.14, 0.17)])
            # A diamond whose corner N*(N-1) (local direction -45 deg) points roughly at the towel's half of
            # the mat: folded onto it, that corner is the apex the towel is slid there by.
            goal = np.asarray(mat) + [0.0, side * MAT_HALF[1] / 2]
            to_goal = float(np.arctan2(*(goal - centre)[::-1]))
            yaw = to_goal + np.pi / 4 + float(rng.uniform(-0.15, 0.15))
            c, s = np.cos(yaw), np.sin(yaw)
            origin = centre - np.array([[c, -s], [s, c]]) @ [half, half]
            flat = grid(origin, yaw)
            flap = max((CORNERS[1], CORNERS[3]), key=lambda c: float(np.linalg.norm(flat[c] - goal)))
            towels[towel] = {"origin": origin.round(4).tolist(), "yaw": round(yaw, 4), "flap": flap}
        return Layout(seed, {"towels": towels, "mat": mat})

    def build(self, spec: "mujoco.MjSpec", layout: Layout) -> None:
        scene.add_table(spec)
        for geom in spec.body("table").geoms:
            geom.conaffinity |= TOWEL_BITS[0]
        z = scene.TABLE_HEIGHT
        add_patch(spec.worldbody, "mat", [*layout.params["mat"], z], MAT_HALF, (0.75, 0.72, 0.6, 1.0))
        for towel, p in layout.params["towels"].items():
            flat = grid(p["origin"], p["yaw"])
            add_towel(spec, towel, flapped(flat, p["flap"]) + [0.0, 0.0, z], flat, p["yaw"])

    def instruction(self, layout: Layout) -> Instruction:
        steps = []
        for k in (1, 2):
            steps += [
                f"Pick up towel {k} by its folded-over corner.",
                f"Spread towel {k} flat on the table.",
                f"Fold towel {k} in half, corner to corner.",
                f"Place the folded towel {k} on the mat.",
            ]
        return Instruction(
            goal="Spread out both towels, fold each in half and put them on the mat.",
            steps=tuple(steps),
            paraphrases=(
                "Fold the two towels and lay them side by side on the mat.",
                "Flatten each towel, fold it corner to corner, and place it on the mat.",
                "Tidy up the towels: spread, fold and put both on the mat.",
            ),
        )

    def evaluate(self, view: "SimView", layout: Layout, scored: frozenset[str]) -> set[str]:
        done: set[str] = set()
        for k, towel in enumerate(TOWELS, start=1):
            verts = flex.vertices(view, towel)
            held = holder(view, towel)
            if held is not None and float(verts[:, 2].max()) > scene.TABLE_HEIGHT + RADIUS + LIFT:
                done.add(f"pick_up_{k}")
            if is_spread(verts):
                done.add(f"spread_{k}")
            folded = is_folded(verts)
            if f"spread_{k}" in scored | done and folded:
                done.add(f"fold_{k}")
            if f"fold_{k}" in scored | done and held is None and folded and on_mat(verts, layout, k):
                done.add(f"place_{k}")
        return done

    def expert(self, layout: Layout) -> PlannedExpert:
        def plan(view: "SimView"):
            frames = arm_frames(view)
            work = {
                "left": towel_segments(frames["left"], "towel_1", layout),
                "right": towel_segments(frames["right"], "towel_2", layout),
            }
            return [
                ready_both(),
                work,
                ("left", place_segments(frames["left"], "towel_1", layout, 1)),
                ("right", place_segments(frames["right"], "towel_2", layout, 2)),
                home_both(),
            ]

        return PlannedExpert(plan)


# --- expert pieces -------------------------------------------------------------------------------------

FINGERTIP = 0.0137  # from the EE down to the fingertips, pointing down
TIP = 0.005  # fingertips this far above the table when pinching a tab: the pads take most of its height
GRASP = PickPlaceParams(hover=LIFT + 0.03, close_time=0.5)


def fold_corners(layout: Layout, towel: str) -> tuple[int, int]:
    """(corner to fold, corner it goes onto): the dog-eared one, farther from the mat, moves.

    The folded triangle's apex then points at the mat, so sliding it there by the apex keeps it folded.
    """
    near = layout.params["towels"][towel]["flap"]
    return near, CORNERS[1] + CORNERS[3] - near


def _hinge_arc(start_xy, end_xy, lift: float, count: int = 5) -> list[np.ndarray]:
    """(count,) world points on a half circle from ``start_xy`` over to ``end_xy``, as a flap turns on its fold.

    The radius is shrunk by ``lift`` so the flap is never pulled taut (which would drag the towel).
    """
    a, b = np.asarray(start_xy, float), np.asarray(end_xy, float)
    mid, half = (a + b) / 2, (a - b) / 2
    r = float(np.linalg.norm(half))
    out = []
    for th in np.linspace(np.pi / 4, np.pi, count):
        shrink = (r - lift) / r if th < np.pi else 1.0
        out.append(np.r_[mid + np.cos(th) * half * shrink, np.sin(th) * (r - lift) + 0.0])
    return out


def _ee_at(xy_fn, tip: float):
    """Target callable: the EE (pointing down) with its fingertips ``tip`` above the table over ``xy_fn(view)``."""
    z = scene.TABLE_HEIGHT + tip + FINGERTIP
    return lambda v: base_point(v, [*xy_fn(v), z])


def _pinch(frame: ArmFrame, towel: str, corner: int) -> list[Segment]:
    """Top-down pinch of a corner's tab, fingers closing across its faces, then a lift."""
    tab = tab_name(towel, corner)

    def xy(v: "SimView") -> np.ndarray:
        return v.body_pos(tab)[:2]

    def rot(v: "SimView") -> np.ndarray:
        r = v.body_rot(tab)
        yaw = float(np.arctan2(r[1, 0], r[0, 0]))
        at = base_point(v, v.body_pos(tab))
        return top_down_rot(grasp_yaw(yaw - v.base_yaw(), frame.yaw_at(at), np.pi / 2))

    return [
        Move(lambda v: _ee_at(xy, TIP)(v) + [0.0, 0.0, 0.08], rot, gripper=OPEN, speed=0.4, angular_speed=2.0),
        *pick(_ee_at(xy, TIP), None, GRASP),
    ]


def _tab_goal(layout: Layout, towel: str, corner: int) -> np.ndarray:
    """World xy where ``corner``'s tab rests when the towel lies spread at its start place."""
    p = layout.params["towels"][towel]
    flat = grid(p["origin"], p["yaw"])
    return flat[corner] + _outward(flat, corner) * TAB_OFFSET


def _turn_over(frame: ArmFrame, towel: str, corner: int, start_xy, end_xy, land: float = 0.0) -> list[Segment]:
    """Pinch ``corner``'s tab and turn its flap over on a hinge arc from ``start_xy`` to ``end_xy``; let go.

    ``land``: the tab comes down this much above the table (onto another tab).
    """
    segs = _pinch(frame, towel, corner)[:-1]  # no straight lift: the arc is the lift
    arc = _hinge_arc(start_xy, end_xy, 0.01)
    arc[-1] = arc[-1] + [0.0, 0.0, land]
    for n, q in enumerate(arc):
        last = n == len(arc) - 1  # the corner must land where it belongs; on the way, keep moving
        segs.append(
            Move(
                lambda v, q=q: _ee_at(lambda _: q[:2], TIP + q[2])(v),
                None,
                speed=0.12,
                tol=0.006 if last else 0.02,
                timeout=2.0 if last else 1.0,
            )
        )
    return [*segs, Grip(OPEN, 0.3), Move(lambda v: _ee_at(lambda _: end_xy, TIP + 0.07)(v), None, speed=0.25)]


def towel_segments(frame: ArmFrame, towel: str, layout: Layout) -> list[Segment]:
    """Turn the dog-ear back (pick up, spread), then fold that corner onto the opposite one."""
    near, far = fold_corners(layout, towel)
    p = layout.params["towels"][towel]
    flat = grid(p["origin"], p["yaw"])
    line = [flat[k] for k in range(N * N) if _on_crease(k, near)]
    goal = _tab_goal(layout, towel, near)
    # The held tab keeps its yaw as its corner turns over, so it lands offset from the corner as at the start.
    onto = flat[far] + _outward(flat, near) * TAB_OFFSET
    return [
        *_turn_over(frame, towel, near, reflect(goal, line[0], line[-1]), goal),
        *_turn_over(frame, towel, near, goal, onto, land=2 * TAB_HALF[2] + 0.002),
    ]


def _on_crease(k: int, corner: int) -> bool:
    i, j = divmod(k, N)
    return (j - i if corner == CORNERS[1] else i - j) == N - 3


ALTITUDE = (N - 1) * SPACING / np.sqrt(2)  # from the folded triangle's crease to its apex
CARRY = ALTITUDE + 0.05  # fingertips this high when carrying: the hanging towel clears the table


def place_segments(frame: ArmFrame, towel: str, layout: Layout, k: int) -> list[Segment]:
    """Pinch both folded corners' tabs (the apex), lift the towel hanging, and lay it on its half of the mat.

    ``goal`` is where the towel's middle should land; the apex lands :data:`ALTITUDE` * 2/3 beyond it.

    A limp triangle dragged by its apex narrows to a line, so it is carried instead: the apex is held
    over where the crease should land, then lowered while moving forward, which lays the towel out behind.
    """
    goal = mat_half_centre(layout, k)
    tabs = [tab_name(towel, c) for c in fold_corners(layout, towel)]
    cache: dict[str, np.ndarray] = {}

    def between(v: "SimView") -> np.ndarray:
        return (v.body_pos(tabs[0])[:2] + v.body_pos(tabs[1])[:2]) / 2

    def lift(v: "SimView") -> np.ndarray:
        verts = flex.vertices(v, towel)
        u = verts[fold_corners(layout, towel)[1], :2] - (verts[CORNERS[0], :2] + verts[CORNERS[2], :2]) / 2
        cache["u"] = u / np.linalg.norm(u)  # from the crease to the apex
        return _ee_at(between, CARRY)(v)

    def over_crease(v: "SimView") -> np.ndarray:
        return _ee_at(lambda _: goal - cache["u"] * ALTITUDE / 3, CARRY)(v)

    def lay(v: "SimView") -> np.ndarray:
        return _ee_at(lambda _: goal + cache["u"] * (2 * ALTITUDE / 3 + TAB_OFFSET), TIP + 0.004)(v)

    # The folded corners' tabs lie stacked; the pinch is meant to take both (it often takes only the lower one).
    return [
        *_pinch(frame, towel, fold_corners(layout, towel)[1])[:-1],
        Move(lift, None, speed=0.1),
        Move(over_crease, None, speed=0.1),
        Move(lay, None, speed=0.06),
        Grip(OPEN, 0.3),
        Move(lambda v: v.ee_pose_base(frame.arm)[0] + [0.0, 0.0, 0.07], None, speed=0.25),
    ]
