"""Data pipeline (issue #5): LeRobot sources -> chunk targets, stats, filtering, sampling, bridge samples."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

import sim
from collection import EpisodeAnnotation, Recorder, RubricMark, Segment
from collection.from_env import observe, schema_from_env
from policy.config import WallOSSConfig
from policy.data.bridge import BridgeGenerator, body_geoms, model_image_size, project, scene_objects
from policy.data.chunks import action_chunk, chunk_to_absolute, frame_actions, hold_chunk
from policy.data.mapping import SourceMapping, wall_studio_mapping
from policy.data.normalize import load_stats, normalize, unnormalize
from policy.data.pipeline import (
    ACTION_CLIP,
    ACTION_STATS,
    PipelineConfig,
    TrainingSet,
    WallDataset,
    action_bounds,
    make_loader,
)
from policy.data.source import LeRobotSource
from policy.errors import PolicyError
from policy.grounding import parse_groundings
from policy.sequence import SequenceBuilder
from sim import action_space as A
from sim.action_space import ACTION_DIM, ARM_SLICES, ARMS
from sim.rotations import axis_angle_to_matrix

FPS = 10
SEED = 3
PAUSE = (8, 14)  # frames of episode 0 during which the commanded target holds still


def _targets(env, n: int, pause: tuple[int, int] | None) -> list[A.WholeBodyTarget]:
    """Absolute targets: the left EE moves forward/up and turns (holding still in ``pause``); right holds."""
    start = {arm: env.view.ee_pose_base(arm) for arm in A.ARMS}
    out, step = [], 0
    for k in range(n):
        if pause is None or not pause[0] <= k < pause[1]:
            step += 1
        lp, lr = start["left"]
        rot = axis_angle_to_matrix(np.array([0.0, 0.0, 1.0]), 0.02 * step) @ lr
        out.append(
            A.WholeBodyTarget(
                arms={
                    "left": A.EETarget(lp + np.array([0.006, 0.0, 0.004]) * step, rot, 1.0),
                    "right": A.EETarget(start["right"][0], start["right"][1], 0.8),
                },
                base_vel=np.zeros(3),
                lift=0.0,
                head=np.zeros(2),
            )
        )
    return out


@pytest.fixture(scope="module")
def ours(tmp_path_factory):
    """Two recorded episodes (24 frames with a pause, and a 7-frame one) + the targets they commanded."""
    root = tmp_path_factory.mktemp("datasets") / "ours"
    env = sim.make_env("aloha", "block_sorting", seed=SEED, fps=FPS, image_size=(64, 64))
    commanded = []
    with Recorder(root, schema_from_env(env), vcodec="h264", write_mcap=False) as rec:
        for n, pause in ((24, PAUSE), (7, None)):
            env.reset()
            rec.start_episode(env.instruction.goal)
            targets = _targets(env, n, pause)
            for target in targets:
                obs = observe(env)
                cur = {arm: env.view.ee_pose_base(arm) for arm in A.ARMS}
                action = A.target_to_action(target, cur, env.robot.dof_mask).astype(np.float32)
                env.step(action)
                obs.action, obs.joint_targets = action, env.joint_targets()
                rec.add_frame(obs)
            half = n // 2
            steps = env.instruction.steps
            rec.save_episode(
                EpisodeAnnotation(
                    task="block_sorting",
                    robot="aloha",
                    source="teleop",
                    instruction=env.instruction.goal,
                    seed=SEED,
                    paraphrases=env.instruction.paraphrases,
                    segments=(Segment(steps[0], 0, half), Segment(steps[1], half, n)),
                    rubric=(RubricMark("place_0", 2.0, half, half / FPS),),
                    num_frames=n,
                )
            )
            commanded.append(targets)
    env.close()
    return root, commanded


@pytest.fixture(scope="module")
def foreign(tmp_path_factory):
    """Someone else's LeRobot dataset: other key names, absolute EE poses with Euler angles, gripper in metres."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root = tmp_path_factory.mktemp("datasets") / "other_lab"
    names = [f"{a}_{c}" for a in ("l", "r") for c in ("x", "y", "z", "roll", "pitch", "yaw", "grip")]
    feats = {
        "observation.images.top": {"dtype": "image", "shape": (32, 32, 3), "names": ["height", "width", "channels"]},
        "observation.eef": {"dtype": "float32", "shape": (14,), "names": names},
        "action": {"dtype": "float32", "shape": (14,), "names": names},
    }
    ds = LeRobotDataset.create("lab/other", fps=5, features=feats, root=root, robot_type="other", use_videos=False)
    rng = np.random.default_rng(0)
    poses = []
    for _ in range(2):
        t = np.arange(9)[:, None]
        pose = np.concatenate(
            [0.3 + 0.01 * t, 0.1 + 0.0 * t, 0.2 + 0.005 * t, 0.05 * t, -0.03 * t, 2.9 + 0.1 * t, 0.04 + 0.0 * t], axis=1
        )  # yaw crosses +-pi: continuous in 6D, not in Euler
        pose = np.concatenate([pose, pose + [0, -0.2, 0, 0, 0, 0, 0]], axis=1).astype(np.float32)  # (9, 14)
        act = np.roll(pose, -1, axis=0)
        act[-1] = pose[-1]
        for k in range(len(pose)):
            ds.add_frame(
                {
                    "observation.images.top": rng.integers(0, 255, (32, 32, 3), dtype=np.uint8),
                    "observation.eef": pose[k],
                    "action": act[k],
                    "task": "stack the cups",
                }
            )
        ds.save_episode()
        poses.append((pose, act))
    ds.finalize()
    return root, poses


FOREIGN_MAPPING = {
    "name": "other_lab",
    "action_kind": "absolute_ee",
    "cameras": {"head": "observation.images.top"},
    "state_key": "observation.eef",
    "arms": {
        arm: {
            "state": {"key": "observation.eef", "pos": o, "rot": o + 3, "rotation": "euler:xyz"},
            "action": {
                "key": "action",
                "pos": o,
                "rot": o + 3,
                "rotation": "euler:xyz",
                "gripper": o + 6,
                "gripper_range": [0.0, 0.08],
            },
        }
        for arm, o in (("left", 0), ("right", 7))
    },
}


@pytest.fixture(scope="module")
def config():
    return WallOSSConfig.preset("debug")


@pytest.fixture(scope="module")
def source(ours):
    return LeRobotSource(ours[0], wall_studio_mapping("ours"))


@pytest.fixture(scope="module")
def training_set(source, config):
    return TrainingSet([source], config, PipelineConfig(seed=1))


def test_chunk_targets_match_commanded_absolute_targets(source, ours):
    _, commanded = ours
    h = FPS
    for ep, targets in enumerate(commanded):
        traj = source.trajectory(ep)
        n = len(targets)
        assert len(traj) == n
        for t in (0, n // 2, n - 1):
            chunk, valid = action_chunk(traj, t, h)
            assert valid.tolist() == [t + k < n for k in range(h)]
            pos, rot = chunk_to_absolute(chunk, traj.ee_pos[t], traj.ee_rot[t])
            for k in np.flatnonzero(valid):
                want = targets[t + k].arms
                for i, arm in enumerate(A.ARMS):
                    np.testing.assert_allclose(pos[k, i], want[arm].pos, atol=2e-5)
                    np.testing.assert_allclose(rot[k, i], want[arm].rot, atol=2e-5)
                assert chunk[k, A.LEFT_GRIP] == pytest.approx(1.0) and chunk[k, A.RIGHT_GRIP] == pytest.approx(0.8)
            if not valid.all():  # padding repeats the last target
                np.testing.assert_allclose(chunk[~valid], np.repeat(chunk[valid][-1:], (~valid).sum(), 0))
            assert np.all(chunk[:, ~traj.dof_mask] == 0)  # aloha: base, lift, head masked
        np.testing.assert_allclose(frame_actions(traj), source.column("action", ep) * traj.dof_mask, atol=1e-6)


def test_hold_chunk_aims_every_row_at_the_last_target_from_any_pose(source):
    import dataclasses

    # Unmask the base and give it a last velocity, so the hold's zero base velocity is checked (aloha's
    # own mask would zero it whatever hold_chunk did).
    traj = source.trajectory(0)
    traj = dataclasses.replace(
        traj, dof_mask=np.ones_like(traj.dof_mask), base_velocity=np.full_like(traj.base_velocity, 0.2)
    )
    pose_pos = traj.ee_pos[0] + np.array([0.03, -0.02, 0.01])  # anywhere but the last frame's pose
    pose_rot = traj.ee_rot[0]
    chunk = hold_chunk(traj, pose_pos, pose_rot, 7)
    assert chunk.shape == (7, A.ACTION_DIM) and np.all(chunk == chunk[:1])
    pos, rot = chunk_to_absolute(chunk, pose_pos, pose_rot)
    np.testing.assert_allclose(pos, np.broadcast_to(traj.target_pos[-1], pos.shape), atol=1e-6)
    np.testing.assert_allclose(rot, np.broadcast_to(traj.target_rot[-1], rot.shape), atol=1e-6)
    assert np.all(chunk[:, A.BASE_VEL] == 0)
    masked = source.trajectory(0)  # aloha: base, lift and head masked
    assert np.all(hold_chunk(masked, pose_pos, pose_rot, 7)[:, ~masked.dof_mask] == 0)


def test_normalisation_round_trip_and_saved_stats(training_set, tmp_path):
    chunk, valid, mask = training_set.chunk(0, 3)
    z = normalize(chunk, training_set.stats[ACTION_STATS], clip=None)
    assert np.all(z[:, ~mask] == 0)
    back = training_set.denormalize(z)
    np.testing.assert_allclose(back[:, mask], chunk[:, mask], atol=1e-9)
    path = training_set.save_stats(tmp_path)
    loaded = load_stats(path)
    assert loaded == training_set.stats
    again = TrainingSet(training_set.sources, training_set.model_config, training_set.config, stats=loaded)
    np.testing.assert_array_equal(again.normalized_chunk(0, 3)[0], training_set.normalized_chunk(0, 3)[0])
    back = unnormalize(again.normalized_chunk(0, 3)[0], loaded[ACTION_STATS])
    np.testing.assert_allclose(back[valid][:, mask], chunk[valid][:, mask], atol=1e-5)


@pytest.mark.parametrize("kind", ["rows", "pooled"])
def test_training_chunks_are_clamped_at_their_rows_quantiles(source, config, training_set, kind):
    """Action quantiles are pooled over the chunk rows by default (per row on request): a training
    target is its chunk's normalisation clamped to [-1.5, 1.5] (ACTION_CLIP), and wherever it is not
    clamped it unnormalises back to the recorded chunk. Per row, row 0 spans less than the last row."""
    row_stats = kind == "rows"
    tset = TrainingSet([source], config, PipelineConfig(seed=1, action_stats=kind)) if row_stats else training_set
    stats = tset.stats[ACTION_STATS]
    assert ACTION_CLIP == 1.5 and PipelineConfig().action_stats == "pooled"
    assert stats.rows == (tset.horizon(source) if row_stats else 1)
    if row_stats:
        q01, q99 = stats.bounds()
        moving = np.array(stats.valid) & (q99[-1] - q01[-1] > 1e-2)
        assert moving.any() and np.all((q99 - q01)[0, moving] < (q99 - q01)[-1, moving])
    beyond = 0
    for e in range(len(tset.episodes)):
        for t in range(len(tset.trajectory(e))):
            chunk, valid, mask = tset.chunk(e, t)
            normed = tset.normalized_chunk(e, t)[0]
            raw = normalize(chunk, stats, clip=None)[valid][:, mask]
            beyond += int((np.abs(raw) > 1.0 + 1e-6).sum())
            np.testing.assert_allclose(normed[valid][:, mask], np.clip(raw, -ACTION_CLIP, ACTION_CLIP), atol=1e-6)
            inside = np.abs(raw) <= ACTION_CLIP
            back = tset.denormalize(normed)[valid][:, mask]
            np.testing.assert_allclose(back[inside], chunk[valid][:, mask][inside], atol=1e-5)
    assert beyond > 0  # the fixture's episodes move beyond their own q01/q99, and keep that motion
    chunk, valid, mask = tset.chunk(0, 0)
    with pytest.MonkeyPatch.context() as mp:  # a motion five times the recorded one is clamped
        mp.setattr(tset, "chunk", lambda e, t: (5 * chunk, valid, mask))
        fast = tset.normalized_chunk(0, 0)[0][valid][:, mask]
    assert np.abs(fast).max() == pytest.approx(ACTION_CLIP)


def test_rotation_targets_take_their_own_clamp(source, config, training_set):
    """``rotation_clip`` bounds both arms' 6D rotation targets alone; every other target keeps
    ``action_clip``, and an unset one clamps nothing more than the default does."""
    bounds = action_bounds(1.5, 1.0)  # (26,)
    rot = np.zeros(ACTION_DIM, bool)
    for arm in ARMS:
        rot[ARM_SLICES[arm][1]] = True
    assert rot.sum() == 12 and np.all(bounds[rot] == 1.0) and np.all(bounds[~rot] == 1.5)
    np.testing.assert_array_equal(action_bounds(), np.full(ACTION_DIM, ACTION_CLIP))
    tset = TrainingSet([source], config, PipelineConfig(seed=1, rotation_clip=1.0), training_set.stats)
    chunk, valid, mask = tset.chunk(0, 0)
    for ts in (tset, training_set):  # a motion five times the recorded one overshoots every bound
        with pytest.MonkeyPatch.context() as mp:
            mp.setattr(ts, "chunk", lambda e, t: (5 * chunk, valid, mask))
            normed = ts.normalized_chunk(0, 0)[0]
        raw = normalize(5 * chunk, ts.stats[ACTION_STATS], clip=None)
        limit = ts.action_bounds
        np.testing.assert_allclose(normed, np.clip(raw, -limit, limit), atol=1e-6)
    moved = mask.astype(bool) & (np.abs(raw) > 1.5).any(0)
    assert (moved & rot).any() and (moved & ~rot).any()  # both kinds of dims are cut, each at its bound
    with pytest.raises(PolicyError, match="action_clip must be a positive bound"):
        PipelineConfig(action_clip=True)


def test_stationary_filter_drops_the_pause(training_set):
    report = training_set.summary()
    dropped = report["stationary"]["ours"]["dropped"]
    assert report["stationary"]["ours"]["frames"] == 31
    kept0 = set(training_set.kept[0].tolist())
    # The target holds from frame PAUSE[0] - 1 to PAUSE[1] - 1: those repeats go, motion frames stay.
    assert not kept0 & set(range(PAUSE[0], PAUSE[1]))
    assert set(range(PAUSE[1], 24)) <= kept0 and set(range(0, PAUSE[0])) <= kept0
    assert dropped == PAUSE[1] - PAUSE[0]
    assert len(training_set.kept[1]) == 7
    assert f"ours: {dropped} of 31 frames (2 episodes) dropped as stationary" in training_set.report()


def test_power_sampling_groups_and_counts(source, foreign, config):
    other = LeRobotSource(foreign[0], SourceMapping.from_json(FOREIGN_MAPPING))
    ts = TrainingSet([source, other], config, PipelineConfig(epoch_trajectories=10, group_cap=6))
    assert ts.counts == {("ours", "block_sorting"): 5, ("other_lab", "stack the cups"): 5}  # sqrt(2) each
    rows = {(g["source"], g["task"]): g for g in ts.summary()["groups"]}
    assert rows[("ours", "block_sorting")]["trajectories"] == 2 and rows[("ours", "block_sorting")]["draws"] == 5
    draws = list(ts.sampler())
    assert len(draws) == 10
    assert all(d.frame in set(ts.kept[d.episode].tolist()) for d in draws)


def test_action_samples_collate_with_codes_and_instructions(training_set, config):
    from policy.tokenizer import make_action_tokenizer

    chunks = np.stack([training_set.normalized_chunk(e, t)[0] for e in (0, 1) for t in range(0, 7)])
    masks = np.stack([training_set.chunk(0, 0)[2]] * len(chunks))
    fast = make_action_tokenizer("fast", actions=chunks, dof_mask=masks, vocab_size=256, scale=4.0)
    config = config.with_action_tokenizer(fast)
    data = WallDataset(training_set, SequenceBuilder(config), tokenizer=fast)
    rng = np.random.default_rng(0)
    sample = data.action_sample(0, 20, rng)
    h = training_set.horizon(training_set.sources[0])
    assert sample.action_mask.sum() == 4 and h == FPS  # 24 frames: 20..23 valid, the rest padding
    expected_codes = fast.encode(
        torch.from_numpy(training_set.normalized_chunk(0, 20)[0][None]), torch.from_numpy(masks[:1])
    )[0]
    ar = sample.input_ids[sample.token_types == 3] - config.action_token_offset
    assert ar.tolist() == [c for c in expected_codes.tolist() if c >= 0] and len(ar) > 0
    np.testing.assert_allclose(sample.actions[:4], training_set.normalized_chunk(0, 20)[0][:4])
    batch = data.builder.collate([sample, data.action_sample(1, 0, rng)])
    assert batch.actions.shape == (2, config.action.horizon, 26) and batch.action_mask.sum() == 4 + 7

    instructions = {training_set.instruction(0, 2, np.random.default_rng(i)) for i in range(60)}
    ann = training_set.sources[0].episodes[0].annotation
    assert ann.segments[0].text in instructions and ann.instruction in instructions
    assert set(ann.paraphrases) <= instructions and ann.segments[1].text not in instructions


def test_rvq_codes_with_state_conditioning(training_set, config):
    from policy.tokenizer import make_action_tokenizer

    state_dim = training_set.sources[0].state(0).shape[1]
    rvq = make_action_tokenizer("rvq", preset="tiny", horizon=FPS, state_dim=state_dim)
    config = config.with_action_tokenizer(rvq)
    data = WallDataset(training_set, SequenceBuilder(config), tokenizer=rvq, tokenizer_state=True)
    sample = data.action_sample(0, 5, np.random.default_rng(0))
    chunk, _, mask = training_set.normalized_chunk(0, 5)
    state = torch.from_numpy(training_set.sources[0].state(0)[5][None].astype(np.float32))
    want = rvq.encode(torch.from_numpy(chunk[None]), torch.from_numpy(mask[None]), state)[0]
    got = sample.input_ids[sample.token_types == 3] - config.action_token_offset
    assert got.tolist() == want.tolist() and len(got) == rvq.num_tokens


def test_bridge_point_lies_on_the_object(source, config):
    gen = BridgeGenerator(config)
    env = gen.env_at(source, 0, 5)
    hits = 0
    for camera in env.robot.cameras:
        seg = gen.segmentation(env, camera)
        image = env.render(camera)
        for obj in scene_objects(env.model):
            p = gen.visible_pixel(env, obj, camera, seg)
            if p is None:
                continue
            col, row = np.floor(p).astype(int)
            assert seg[row, col] in body_geoms(env.model, obj.body)
            rgba = env.model.geom_rgba[body_geoms(env.model, obj.body)[0]]
            hue = np.argmax(rgba[:3])
            assert np.argmax(image[row, col]) == hue  # shaded, but the dominant channel is the object's
            uv, _ = project(env.data.xpos[obj.body][None], env.model, env.data, camera, 64, 64)
            hits += np.allclose(uv[0], p)  # the projected centre itself, when it is not occluded
    assert hits >= 5
    qas = gen.candidates(source, 0, 5, "head")
    kinds = {q.kind for q in qas}
    assert {"point", "box", "next_step", "progress", "which_object"} <= kinds
    mh, mw = model_image_size(64, 64, config)
    points = {
        q.question.split(" the ")[1].split("?")[0]: parse_groundings(q.answer)[0].coords
        for q in qas
        if q.kind == "point"
    }
    boxes = {
        q.question.split(" of the ")[1].rstrip("."): parse_groundings(q.answer)[0].coords
        for q in qas
        if q.kind == "box"
    }
    assert boxes and set(boxes) <= set(points)
    for name, (x1, y1, x2, y2) in boxes.items():  # the object's point lies inside its projected 3D box
        x, y = points[name]
        assert x1 - 1 <= x <= x2 + 1 and y1 - 1 <= y <= y2 + 1
    for q in qas:
        for g in parse_groundings(q.answer):
            xs, ys = g.coords[0::2], g.coords[1::2]
            assert all(0 <= x <= mw for x in xs) and all(0 <= y <= mh for y in ys)
    late = {q.kind: q.answer for q in gen.candidates(source, 0, 20, "head")}
    assert "20%" in late["progress"] and late["next_step"] == source.episodes[0].annotation.segments[1].text
    gen.close()


def test_multimodal_mix_is_nine_to_one(training_set, config):
    data = WallDataset(training_set, SequenceBuilder(config), bridge=BridgeGenerator(config))
    kinds = [data.kind(data.draw_rng(0, i)) for i in range(4000)]
    share = kinds.count("multimodal") / len(kinds)
    assert abs(share - 0.1) < 0.015
    per_epoch = len(data.sampler)
    it = iter(data)
    for i in range(12):  # the stream runs epoch after epoch; each draw's kind comes from (epoch, position)
        sample = next(it)
        expected = data.kind(data.draw_rng(i // per_epoch, i % per_epoch))
        assert (expected == "multimodal") == (not sample.action_mask.any())
    epoch = next(e for e in range(1000) if data.kind(data.draw_rng(e, 0)) == "multimodal")
    draw = next(iter(training_set.sampler()))
    sample = data.sample(draw.episode, draw.frame, data.draw_rng(epoch, 0))
    assert not sample.action_mask.any() and (sample.labels != -100).any()
    assert data.fallbacks == 0


def test_restored_sampler_resumes_the_same_stream(training_set, config):
    """A dataset whose sampler is restored mid-epoch yields exactly the draws the uninterrupted run had."""
    full = [s for s, _ in zip(WallDataset(training_set, SequenceBuilder(config)), range(5))]
    first = WallDataset(training_set, SequenceBuilder(config))
    it = iter(first)
    for _ in range(2):
        next(it)
    resumed = WallDataset(training_set, SequenceBuilder(config))
    resumed.sampler.load_state_dict(first.sampler.state_dict())
    rest = [s for s, _ in zip(resumed, range(3))]
    for a, b in zip(full[2:], rest, strict=True):
        np.testing.assert_array_equal(a.input_ids, b.input_ids)
        np.testing.assert_array_equal(np.asarray(a.actions), np.asarray(b.actions))


def test_rank_without_draws_fails_clearly(source, config):
    one_episode = TrainingSet([source], config, PipelineConfig(epoch_trajectories=1))
    data = WallDataset(one_episode, SequenceBuilder(config), rank=1, world_size=2)
    with pytest.raises(PolicyError, match="no draws"):
        next(iter(data))


def test_loader_workers_shard_the_same_stream(training_set, config):
    single = [s for s, _ in zip(WallDataset(training_set, SequenceBuilder(config)), range(4))]
    loader = make_loader(WallDataset(training_set, SequenceBuilder(config)), batch_size=1, num_workers=2, seed=5)
    # Worker w serves draws w, w + 2, ...; the loader interleaves workers, so the stream is unchanged.
    batches = [b for b, _ in zip(loader, range(4))]
    for s, b in zip(single, batches, strict=True):
        assert b.batch_size == 1
        np.testing.assert_array_equal(b.input_ids[0, : len(s.input_ids)].numpy(), s.input_ids)
        np.testing.assert_array_equal(b.actions[0].numpy(), s.actions)


def test_spawned_worker_rebuilds_bridge_scenes(source, config):
    ts = TrainingSet([source], config, PipelineConfig(seed=4, multimodal_ratio=0.5))
    single = [s for s, _ in zip(WallDataset(ts, SequenceBuilder(config), bridge=BridgeGenerator(config)), range(3))]
    assert {bool(s.action_mask.any()) for s in single} == {True, False}  # both kinds in the stream
    data = WallDataset(ts, SequenceBuilder(config), bridge=BridgeGenerator(config))
    batches = [b for b, _ in zip(make_loader(data, batch_size=1, num_workers=1, seed=5), range(3))]
    for s, b in zip(single, batches, strict=True):
        np.testing.assert_array_equal(b.input_ids[0, : len(s.input_ids)].numpy(), s.input_ids)
        np.testing.assert_array_equal(b.labels[0, : len(s.labels)].numpy(), s.labels)


def test_foreign_dataset_maps_euler_absolute_poses(foreign, tmp_path):
    from scipy.spatial.transform import Rotation

    path = tmp_path / "mapping.json"
    path.write_text(json.dumps(FOREIGN_MAPPING))
    src = LeRobotSource(foreign[0], SourceMapping.load(path))
    pose, act = foreign[1][0]
    traj = src.trajectory(0)
    assert traj.dof_mask.tolist() == [True] * 20 + [False] * 6
    chunk, valid = action_chunk(traj, 2, 5)
    assert valid.all()
    for k in range(5):
        for i, (arm, o) in enumerate((("left", 0), ("right", 7))):
            pos_s, rot_s, grip_i = A.ARM_SLICES[arm]
            np.testing.assert_allclose(chunk[k, pos_s], act[2 + k, o : o + 3] - pose[2, o : o + 3], atol=1e-6)
            r_t = Rotation.from_euler("xyz", act[2 + k, o + 3 : o + 6].astype(np.float64)).as_matrix()
            r_c = Rotation.from_euler("xyz", pose[2, o + 3 : o + 6].astype(np.float64)).as_matrix()
            np.testing.assert_allclose(
                chunk[k, rot_s], np.concatenate([(r_t @ r_c.T)[:, 0], (r_t @ r_c.T)[:, 1]]), atol=1e-6
            )
            assert chunk[k, grip_i] == pytest.approx(0.5)  # 0.04 m of an 0.08 m stroke
    assert np.all(np.abs(np.diff(chunk[:, 3:9], axis=0)) < 0.2)  # continuous through the yaw wrap
    assert src.images(0, 0)["head"].shape == (32, 32, 3)


def test_frame_and_tool_conventions(foreign):
    quarter = (0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0)  # source x is our y: rotate +90 deg about z
    arms = {
        arm: {side: dict(f, frame=list(quarter), tool=list(quarter)) for side, f in fields.items()}
        for arm, fields in FOREIGN_MAPPING["arms"].items()
    }
    src = LeRobotSource(foreign[0], SourceMapping.from_json({**FOREIGN_MAPPING, "arms": arms}))
    plain = LeRobotSource(foreign[0], SourceMapping.from_json(FOREIGN_MAPPING))
    f = np.reshape(quarter, (3, 3))
    a, b = src.trajectory(0), plain.trajectory(0)
    np.testing.assert_allclose(a.ee_pos, b.ee_pos @ f.T, atol=1e-12)
    np.testing.assert_allclose(a.target_rot, f @ b.target_rot @ f, atol=1e-12)
    with pytest.raises(PolicyError, match="rotation matrix"):
        SourceMapping.from_json(
            {
                **FOREIGN_MAPPING,
                "arms": {
                    "left": {
                        "state": {
                            "key": "observation.eef",
                            "pos": 0,
                            "rot": 3,
                            "rotation": "euler:xyz",
                            "frame": [1, 0, 0],
                        }
                    }
                },
            }
        )


def test_bad_mappings_name_the_problem(foreign):
    bad = dict(FOREIGN_MAPPING, cameras={"head": "observation.images.side"})
    with pytest.raises(PolicyError, match="observation.images.top"):
        LeRobotSource(foreign[0], SourceMapping.from_json(bad))
    with pytest.raises(PolicyError, match="euler"):
        SourceMapping.from_json(
            {
                **FOREIGN_MAPPING,
                "arms": {"left": {"state": {"key": "observation.eef", "pos": 0, "rot": 3, "rotation": "euler"}}},
            }
        )
    with pytest.raises(PolicyError, match="valid"):
        SourceMapping.from_json({**FOREIGN_MAPPING, "colour": 1})


def test_a_batch_of_draws_builds_what_each_draw_builds_alone(training_set, config):
    """BatchStream's path (:meth:`WallDataset.samples`, the action codes encoded in one call) gives the
    samples that :meth:`WallDataset.sample` gives draw by draw, multimodal draws included."""
    from policy.tokenizer import make_action_tokenizer

    state_dim = training_set.sources[0].state(0).shape[1]
    rvq = make_action_tokenizer("rvq", preset="tiny", horizon=FPS, state_dim=state_dim)
    config = config.with_action_tokenizer(rvq)
    bridge = BridgeGenerator(config)
    data = WallDataset(training_set, SequenceBuilder(config), tokenizer=rvq, bridge=bridge, tokenizer_state=True)
    mm = [p for p in range(400) if data.kind(data.draw_rng(0, p)) == "multimodal"][:2]
    positions = [0, 1, 2, *mm, 3, 4, 5]
    frames = [(i % 2, (3 * i) % 7) for i in range(len(positions))]  # episode 1 has 7 frames
    calls = []
    encode = rvq.encode
    rvq.encode = lambda *a, **k: calls.append(a[0].shape[0]) or encode(*a, **k)
    try:
        together = data.samples([(e, f, data.draw_rng(0, p)) for (e, f), p in zip(frames, positions, strict=True)])
        assert calls == [len(positions) - len(mm)]  # one call for every action draw of the batch
        alone = [data.sample(e, f, data.draw_rng(0, p)) for (e, f), p in zip(frames, positions, strict=True)]
    finally:
        rvq.encode = encode
        bridge.close()
    assert sum(not s.action_mask.any() for s in together) == len(mm)
    for a, b in zip(together, alone, strict=True):
        for name in ("input_ids", "token_types", "labels", "position_ids", "actions", "action_mask", "dof_mask"):
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
        assert torch.equal(a.pixel_values, b.pixel_values)
