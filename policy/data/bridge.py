"""Embodied bridge samples (report §3.2): question/answer pairs generated from recorded trajectories.

The sim scene of an episode is re-created from its annotation (robot, task, layout seed) and the
recorded ``observation.physics_state`` of the frame is set into it, so every object pose is ground
truth. Objects are projected into a camera with MuJoCo's camera pose and ``fovy``:

    p_cam = R_cam^T (p - c)        u = W/2 + f x / (-z)        v = H/2 - f y / (-z),   f = H / (2 tan(fovy/2))

(MuJoCo cameras look along their -z axis with +y up; image rows grow downwards.)

Coordinates follow Qwen2.5-VL: absolute pixel coordinates in the image as the model receives it
(after the sequence builder's resize and Qwen's ``smart_resize``), not a 0-1000 grid. Answers use
the report's text markup ``<point>[x,y]</point>`` / ``<box>[x1,y1,x2,y2]</box>``.

Question kinds: ``point`` (where is the red block?), ``box`` (its 2D box from the projected 3D
box corners of the object's geoms), ``which_object`` / ``where_place`` (from the current step-level
sub-instruction), ``progress`` (what has been done so far, from the rubric timeline) and
``next_step`` (the sub-instruction being executed).
"""

from __future__ import annotations

import re
from collections import OrderedDict
from dataclasses import dataclass

import mujoco  # noqa: E402
import numpy as np
from transformers.models.qwen2_vl.image_processing_qwen2_vl import smart_resize

import sim  # noqa: F401  (picks MuJoCo's headless EGL backend before mujoco is first imported)
from policy.config import WallOSSConfig
from policy.errors import PolicyError
from policy.grounding import format_box, format_point

KINDS = ("point", "box", "which_object", "where_place", "progress", "next_step")
_MAX_SCORE = 10.0


# -- geometry -------------------------------------------------------------------------------------


def model_image_size(height: int, width: int, config: WallOSSConfig) -> tuple[int, int]:
    """(H, W) of an image of this size after the sequence builder's resize + Qwen's smart_resize."""
    seq, vis = config.sequence, config.vision
    scale = seq.image_longest_side / max(height, width)
    h, w = max(1, round(height * scale)), max(1, round(width * scale))
    return smart_resize(
        h, w, factor=vis.patch_size * vis.spatial_merge_size, min_pixels=seq.min_pixels, max_pixels=seq.max_pixels
    )


def camera_id(model: mujoco.MjModel, camera: str) -> int:
    cid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera)
    if cid < 0:
        names = [model.camera(i).name for i in range(model.ncam)]
        raise PolicyError(f"unknown camera {camera!r}; valid cameras: {', '.join(names)}")
    if np.any(model.cam_sensorsize[cid] > 0):
        raise PolicyError(f"camera {camera!r} uses sensor-size intrinsics; only fovy cameras are supported")
    return cid


def project(
    points: np.ndarray, model: mujoco.MjModel, data: mujoco.MjData, camera: str, width: int, height: int
) -> tuple[np.ndarray, np.ndarray]:
    """World points (N, 3) -> pixel coordinates (N, 2) (x right, y down; pixel i spans [i, i+1)) and depth (N,)."""
    cid = camera_id(model, camera)
    rot = data.cam_xmat[cid].reshape(3, 3)
    local = (np.asarray(points, dtype=np.float64) - data.cam_xpos[cid]) @ rot  # (N, 3) = R^T (p - c)
    depth = -local[:, 2]
    f = 0.5 * height / np.tan(np.deg2rad(model.cam_fovy[cid]) / 2.0)
    safe = np.where(depth > 1e-9, depth, np.nan)
    uv = np.stack([width / 2.0 + f * local[:, 0] / safe, height / 2.0 - f * local[:, 1] / safe], axis=1)
    return uv, depth


def body_geoms(model: mujoco.MjModel, body: int) -> np.ndarray:
    """Geom ids of ``body`` and its descendants."""
    inside = np.zeros(model.nbody, dtype=bool)
    inside[body] = True
    for b in range(body + 1, model.nbody):  # bodies are numbered parents-first
        inside[b] = inside[model.body_parentid[b]]
    return np.flatnonzero(inside[model.geom_bodyid])


def box_corners(model: mujoco.MjModel, data: mujoco.MjData, body: int) -> np.ndarray:
    """(8 G, 3) world corners of the local bounding boxes of a body's G geoms."""
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=np.float64)
    corners = []
    for g in body_geoms(model, body):
        center, half = model.geom_aabb[g, :3], model.geom_aabb[g, 3:]
        local = center + signs * half  # (8, 3) in the geom frame
        corners.append(data.geom_xpos[g] + local @ data.geom_xmat[g].reshape(3, 3).T)
    return np.concatenate(corners) if corners else np.zeros((0, 3))


# -- objects --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SceneObject:
    name: str  # MuJoCo body name, e.g. "block_3"
    body: int
    description: str  # e.g. "red block"
    movable: bool  # has a free joint (something to pick up), else a fixture (somewhere to place)


def _colour_name(rgba: np.ndarray) -> str | None:
    from sim.tasks.objects import COLORS

    best = min(COLORS, key=lambda c: float(np.abs(np.asarray(COLORS[c][:3]) - rgba[:3]).sum()))
    return best if np.abs(np.asarray(COLORS[best][:3]) - rgba[:3]).sum() < 0.05 else None


def scene_objects(model: mujoco.MjModel, exclude: tuple[str, ...] = ("table",)) -> list[SceneObject]:
    """Task props: world-level bodies whose geoms follow the ``{body}/...`` naming of ``sim.tasks.objects``."""
    from sim.tasks.objects import COLORS

    found = []
    for b in range(1, model.nbody):
        name = model.body(b).name
        if model.body_parentid[b] != 0 or not name or name in exclude:
            continue
        geoms = body_geoms(model, b)
        if not any(model.geom(int(g)).name.startswith(f"{name}/") for g in geoms):
            continue
        words = [w for w in re.split(r"[_\-\s]+", name) if w and not w.isdigit()]
        colour = next((w for w in words if w in COLORS), None) or _colour_name(model.geom_rgba[geoms[0]])
        kind = " ".join(w for w in words if w not in COLORS) or "object"
        found.append(SceneObject(name, b, f"{colour} {kind}" if colour else kind, bool(model.body_jntnum[b] > 0)))
    return found


def mentioned(objects: list[SceneObject], text: str) -> list[SceneObject]:
    """Objects whose description appears in ``text`` (in order of appearance)."""
    low = text.lower()
    hits = [(low.find(o.description), o) for o in objects if o.description in low]
    return [o for _, o in sorted(hits, key=lambda h: h[0])]


# -- the generator --------------------------------------------------------------------------------


@dataclass(frozen=True)
class BridgeQA:
    kind: str
    view: str
    question: str
    answer: str


class BridgeGenerator:
    """Re-creates episode scenes (a few cached envs) and writes grounded questions for one frame."""

    # A training set draws its episodes at random: with fewer cached scenes than layouts nearly every
    # draw rebuilds a scene (~0.3 s) and its segmentation renderer, which took half of a CPU step.
    # A cached scene is a few MB.
    def __init__(
        self, config: WallOSSConfig, max_envs: int = 64, max_episodes: int = 64, check_visibility: bool = True
    ) -> None:
        self.config = config
        self.check_visibility = check_visibility
        self._envs: OrderedDict[tuple, object] = OrderedDict()
        self._max_envs = max_envs
        self._physics: OrderedDict[tuple[int, int], np.ndarray] = OrderedDict()  # (T, P) per episode
        self._max_episodes = max_episodes
        self._seg: dict[int, mujoco.Renderer] = {}  # id(env) -> its segmentation renderer

    def __getstate__(self) -> dict:
        """Settings only: scenes and GL renderers stay in their process (DataLoader workers rebuild them)."""
        return {
            "config": self.config,
            "max_envs": self._max_envs,
            "max_episodes": self._max_episodes,
            "check_visibility": self.check_visibility,
        }

    def __setstate__(self, state: dict) -> None:
        self.__init__(**state)

    # -- scene ---------------------------------------------------------------------------------

    def env_at(self, source, episode: int, frame: int):
        """The sim env of ``source``'s episode with the recorded physics state of ``frame`` set."""
        from collection.replay import episode_physics_states
        from sim.env import make_env
        from sim.errors import SimError

        ann = source.episodes[episode].annotation
        if ann is None or ann.seed is None:
            raise PolicyError(
                f"episode {episode} of {source.name!r} has no studio annotation with a seed; "
                "bridge samples need the sim scene"
            )
        shapes = {tuple(source.dataset.meta.features[k]["shape"][:2]) for k in source.mapping.cameras.values()}
        if len(shapes) != 1:
            raise PolicyError(
                f"source {source.name!r} has cameras of different sizes {sorted(shapes)}; "
                "bridge samples re-render one size per scene"
            )
        h, w = shapes.pop()
        key = (ann.robot, ann.task, ann.seed, source.fps, (int(h), int(w)))
        env = self._envs.pop(key, None)  # one env per layout: rebuilding a scene costs ~0.3 s
        if env is None:
            try:
                env = make_env(ann.robot, ann.task, seed=ann.seed, fps=source.fps, image_size=(int(h), int(w)))
            except SimError as e:
                raise PolicyError(f"cannot re-create the scene of episode {episode} of {source.name!r}: {e}") from None
            while len(self._envs) >= self._max_envs:
                self._close(self._envs.popitem(last=False)[1])
        self._envs[key] = env
        pkey = (id(source), episode)
        states = self._physics.pop(pkey, None)
        if states is None:
            states = episode_physics_states(source.dataset, source.episodes[episode].index)
            while len(self._physics) >= self._max_episodes:
                self._physics.popitem(last=False)
        self._physics[pkey] = states
        try:
            env.set_physics_state(states[frame])
        except SimError as e:
            raise PolicyError(f"episode {episode} of {source.name!r} does not fit its re-created scene: {e}") from None
        return env

    def _close(self, env) -> None:
        renderer = self._seg.pop(id(env), None)
        if renderer is not None:
            renderer.close()
        env.close()

    def close(self) -> None:
        for env in self._envs.values():
            self._close(env)
        self._envs.clear()

    def segmentation(self, env, camera: str) -> np.ndarray:
        """(H, W) geom id rendered at each pixel of ``camera`` (-1 where no geom), at the env's image size."""
        if id(env) not in self._seg:
            h, w = env.image_size
            renderer = mujoco.Renderer(env.model, height=h, width=w)
            renderer.enable_segmentation_rendering()
            self._seg[id(env)] = renderer
        renderer = self._seg[id(env)]
        renderer.update_scene(env.data, camera=camera)
        seg = renderer.render()  # (H, W, 2): object id, object type
        return np.where(seg[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM), seg[..., 0], -1)

    # -- geometry in model pixels -----------------------------------------------------------------

    def _scale(self, height: int, width: int) -> np.ndarray:
        mh, mw = model_image_size(height, width, self.config)
        return np.array([mw / width, mh / height])

    def visible_pixel(self, env, obj: SceneObject, camera: str, seg: np.ndarray | None = None) -> np.ndarray | None:
        """Image-pixel (x, y) for the object: its projected centre, snapped to the nearest pixel
        that renders the object in ``seg`` (a segmentation of ``camera``), or None when it is not
        visible. Without ``seg`` only the projection is used (no occlusion check)."""
        h, w = env.image_size
        uv, depth = project(env.data.xpos[obj.body][None], env.model, env.data, camera, w, h)
        if not depth[0] > 0:
            return None
        if seg is None:
            return uv[0] if (0 <= uv[0, 0] < w and 0 <= uv[0, 1] < h) else None
        mine = np.isin(seg, body_geoms(env.model, obj.body))
        if not mine.any():
            return None
        col, row = np.floor(uv[0]).astype(int)
        if 0 <= row < h and 0 <= col < w and mine[row, col]:
            return uv[0]
        rows, cols = np.nonzero(mine)
        i = int(np.argmin((cols + 0.5 - uv[0, 0]) ** 2 + (rows + 0.5 - uv[0, 1]) ** 2))
        return np.array([cols[i] + 0.5, rows[i] + 0.5])

    def box(self, env, obj: SceneObject, camera: str) -> np.ndarray | None:
        """Image-pixel (x1, y1, x2, y2) of the projected 3D box corners, clipped to the image."""
        h, w = env.image_size
        uv, depth = project(box_corners(env.model, env.data, obj.body), env.model, env.data, camera, w, h)
        if len(uv) == 0 or np.any(depth <= 0):
            return None
        x1, y1 = np.clip(uv.min(axis=0), 0, [w, h])
        x2, y2 = np.clip(uv.max(axis=0), 0, [w, h])
        return None if x2 - x1 < 1 or y2 - y1 < 1 else np.array([x1, y1, x2, y2])

    # -- questions -------------------------------------------------------------------------------

    def candidates(self, source, episode: int, frame: int, view: str) -> list[BridgeQA]:
        """Every question this frame supports in ``view`` (the view must be a sim camera)."""
        info = source.episodes[episode]
        ann = info.annotation
        env = self.env_at(source, episode, frame)
        if view not in env.robot.cameras:
            raise PolicyError(f"view {view!r} is not a camera of robot {ann.robot!r}: {', '.join(env.robot.cameras)}")
        h, w = env.image_size
        s = self._scale(h, w)
        objects = scene_objects(env.model)
        counts: dict[str, int] = {}
        for o in objects:
            counts[o.description] = counts.get(o.description, 0) + 1
        out: list[BridgeQA] = []
        seg = self.segmentation(env, view) if self.check_visibility else None  # (H, W) geom ids

        def point_of(o: SceneObject) -> str | None:
            p = self.visible_pixel(env, o, view, seg)
            return None if p is None else format_point(*(np.minimum(p * s, s * [w, h] - 1)))

        for o in objects:
            if counts[o.description] != 1:
                continue  # "the red block" must name one object
            pt = point_of(o)
            if pt is not None:
                out.append(BridgeQA("point", view, f"Where is the {o.description}? Answer with a point.", pt))
                bx = self.box(env, o, view)
                if bx is not None:
                    out.append(
                        BridgeQA(
                            "box",
                            view,
                            f"Give the bounding box of the {o.description}.",
                            format_box(*(bx * np.tile(s, 2))),
                        )
                    )
        segs = sorted(ann.segments, key=lambda g: g.start)
        current = next((g for g in segs if g.start <= frame < g.end), None)
        if current is not None:
            named = mentioned(objects, current.text)
            moving = next((o for o in named if o.movable), None)
            place = next((o for o in reversed(named) if not o.movable), None)
            if moving is not None:
                pt = point_of(moving) if counts[moving.description] == 1 else None
                out.append(
                    BridgeQA(
                        "which_object",
                        view,
                        "Which object should the robot pick up now?",
                        f"The {moving.description}" + (f" {pt}" if pt else "."),
                    )
                )
            if moving is not None and place is not None:
                pt = point_of(place)
                if pt is not None:
                    out.append(
                        BridgeQA(
                            "where_place",
                            view,
                            f"Where should the {moving.description} be placed?",
                            f"In the {place.description} {pt}",
                        )
                    )
            out.append(BridgeQA("next_step", view, "What should the robot do next?", current.text))
        out.append(BridgeQA("progress", view, "What has been done so far?", _progress_answer(ann, segs, frame)))
        return out

    def generate(self, source, episode: int, frame: int, rng: np.random.Generator) -> BridgeQA:
        """One question for the frame: a view, then a question kind, each drawn uniformly."""
        env = self.env_at(source, episode, frame)
        views = [v for v in source.mapping.cameras if v in env.robot.cameras]
        if not views:
            raise PolicyError(
                f"source {source.name!r} maps no view that is a sim camera ({', '.join(env.robot.cameras)})"
            )
        qas = self.candidates(source, episode, frame, views[int(rng.integers(len(views)))])
        kinds = sorted({q.kind for q in qas}, key=KINDS.index)
        kind = kinds[int(rng.integers(len(kinds)))]
        pick = [q for q in qas if q.kind == kind]
        return pick[int(rng.integers(len(pick)))]


def _progress_answer(ann, segments, frame: int) -> str:
    """Completed sub-steps (segments that ended by ``frame``) + rubric progress scored by then."""
    done = [g.text.rstrip(".") for g in segments if g.end <= frame]
    points = sum(m.points for m in ann.rubric if m.frame <= frame)
    progress = f"Task progress: {100.0 * points / _MAX_SCORE:.0f}%."
    if not done:
        return f"Nothing has been completed yet. {progress}"
    return f"Done so far: {'; '.join(done)}. {progress}"
