#!/usr/bin/env python3
"""Writes the importers' fixtures under tests/fixtures/.

`python scripts/make_import_fixtures.py internnav` (pyarrow, pillow, numpy) writes
tests/fixtures/internnav/; `... lerobot` in an environment with `pip install "lerobot==0.3.3"`
(which writes LeRobot v2.1) writes tests/fixtures/lerobot-v2.1/ (image features) and
tests/fixtures/lerobot-v2.1-video/ (the camera as a video feature), and in one with
`pip install "lerobot==0.4.2"` (v3.0) tests/fixtures/lerobot-v3.0/, lerobot-v3.0-video/ (AV1)
lerobot-v3.0-h264/ and lerobot-v3.0-depth/ (a float depth feature); each with `expected.json`. `... video-frames` (with PyAV, which both
environments have) then writes each video fixture's `frames.json`: the frames FFmpeg decodes.
`... video-clip` (lerobot 0.4.2) writes tests/fixtures/video/h264-motion.mp4, a moving pattern.
`... bench-video OUT [libsvtav1|h264]` writes a 640 × 480 video dataset outside the repository,
for timing `data import lerobot` (docs/real-world-data.md).

tests/fixtures/internnav/: a tiny InternData-N1 scene as InternNav's data is laid out,
written by pyarrow (the parquet writer the dataset's own tools use), PIL (JPEG frames, 16-bit
depth PNGs) and json, with `expected.json`, what an importer must read back, computed here
independently of the Rust code: the robot poses through InternNav's own conversion
(`internnav/dataset/internvla_n1_lerobot_dataset.py`, `get_trajectory_relative_to_frame`:
`robot = pose @ inv(A @ Rx(-pitch))`), the instructions split on <INSTRUCTION_SEP>.

    pip install pyarrow pillow numpy
    python scripts/make_import_fixtures.py internnav

The scene: 2 episodes (4 and 5 frames) of a camera 125 cm up, pitched 30° down, 32 × 24 pixels;
the columns and types of the real data (action int32, pose.125cm_30deg list<list<float32>> 4×4,
goal.125cm_30deg fixed_size_list<int32>[2], relative_goal_frame_id.125cm_30deg int32, timestamp
float32, frame_index / episode_index / index / task_index int64), snappy-compressed as pyarrow
writes by default. Depth is a floor 1.25 m below the camera, with a box in front in episode 1.
"""

import json
import math
import pathlib

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from PIL import Image

ROOT = pathlib.Path(__file__).resolve().parent.parent / "tests/fixtures/internnav"
SETTING = "125cm_30deg"
HEIGHT, PITCH = 1.25, math.radians(30.0)
W, H, HFOV = 32, 24, math.radians(79.0)
SEP = "<INSTRUCTION_SEP>"
# OpenCV optical axes in the body frame (x forward, y left, z up): InternNav's vln/utils.py.
A = np.array([[0, 0, 1], [-1, 0, 0], [0, -1, 0]], dtype=np.float64)


def rz(yaw):
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def ry(pitch):
    c, s = math.cos(pitch), math.sin(pitch)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def rx(angle):
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def camera_pose(x, y, yaw):
    """What InternNav's evaluator writes: [Rz(yaw) Ry(pitch) A | (x, y, height)]."""
    m = np.eye(4)
    m[:3, :3] = rz(yaw) @ ry(PITCH) @ A
    m[:3, 3] = [x, y, HEIGHT]
    return m.astype(np.float32)


def robot_pose(pose):
    """InternNav's conversion, on the float32 matrix as stored."""
    t_robot2camera = np.eye(4)
    t_robot2camera[:3, :3] = A @ rx(-PITCH)
    robot = pose.astype(np.float64) @ np.linalg.inv(t_robot2camera)
    # InternNav reads x, y = robot[:2, 3] and yaw = atan2(robot[1, 0], robot[0, 0]).
    return [float(robot[0, 3]), float(robot[1, 3]), math.atan2(robot[1, 0], robot[0, 0])]


def depth_image(box):
    """Millimetres along the optical axis: the floor HEIGHT below the camera; a box 1.5 m ahead."""
    f = W / 2 / math.tan(HFOV / 2)
    out = np.zeros((H, W), dtype=np.uint16)
    for v in range(H):
        for u in range(W):
            # The ray of pixel (u, v) in the camera's level body frame.
            body = ry(PITCH) @ np.array([1.0, -(u + 0.5 - W / 2) / f, -(v + 0.5 - H / 2) / f])
            depth = 0.0
            if body[2] < -1e-6:
                depth = HEIGHT / -body[2]  # along the optical axis: the ray's forward part is 1
            if box and body[0] > 0 and abs(1.5 / body[0] * body[1]) < 0.3 and 1.5 / body[0] * body[2] > -HEIGHT:
                depth = min(depth or math.inf, 1.5 / body[0])
            out[v, u] = 0 if depth == 0 or depth > 8 else round(depth * 1000)
    return out


def internnav():
    episodes = [
        ("Walk ahead to the door." + SEP + "Go forward to the doorway.", [(0, 0, 0), (0.25, 0, 0), (0.5, 0, 0), (0.5, 0, 0.2618)], [-1, 1, 1, 2]),
        ("Turn right and stop by the box.", [(0, 0, 0), (0, 0, -0.2618), (0.2415, -0.0647, -0.2618), (0.4830, -0.1294, -0.2618), (0.4830, -0.1294, -0.2618)], [-1, 3, 1, 1, 0]),
    ]
    scene = ROOT / "scene_a"
    (scene / "meta").mkdir(parents=True, exist_ok=True)
    expected = {"setting": SETTING, "hfov_degrees": 79.0, "frame_size": [W, H], "episodes": []}
    lines, tasks, index = [], [], 0
    for e, (task, poses, actions) in enumerate(episodes):
        n = len(poses)
        matrices = [camera_pose(*p) for p in poses]
        table = pa.table(
            {
                "action": pa.array(actions, pa.int32()),
                f"pose.{SETTING}": pa.array([m.tolist() for m in matrices], pa.list_(pa.list_(pa.float32()))),
                f"goal.{SETTING}": pa.array([[-1, -1]] * n, pa.list_(pa.int32(), 2)),
                f"relative_goal_frame_id.{SETTING}": pa.array([-1] * n, pa.int32()),
                "timestamp": pa.array([k / 30 for k in range(n)], pa.float32()),
                "frame_index": pa.array(range(n), pa.int64()),
                "episode_index": pa.array([e] * n, pa.int64()),
                "index": pa.array(range(index, index + n), pa.int64()),
                "task_index": pa.array([e] * n, pa.int64()),
            }
        )
        data = scene / "data/chunk-000"
        data.mkdir(parents=True, exist_ok=True)
        pq.write_table(table, data / f"episode_{e:06d}.parquet")
        rgb = scene / f"videos/chunk-000/observation.images.rgb.{SETTING}"
        depth = scene / f"videos/chunk-000/observation.images.depth.{SETTING}"
        rgb.mkdir(parents=True, exist_ok=True)
        depth.mkdir(parents=True, exist_ok=True)
        for k in range(n):
            colour = np.zeros((H, W, 3), dtype=np.uint8)
            colour[..., 0] = np.linspace(0, 255, W, dtype=np.uint8)[None, :]
            colour[..., 1] = (40 * k) % 256
            colour[..., 2] = 30 * e
            Image.fromarray(colour).save(rgb / f"episode_{e:06d}_{k}.jpg", quality=90)
            Image.fromarray(depth_image(box=e == 1)).save(depth / f"episode_{e:06d}_{k}.png")
        robot = [robot_pose(m) for m in matrices]
        expected["episodes"].append(
            {"episode_index": e, "instructions": [t.strip() for t in task.split(SEP)], "robot_poses": robot, "actions": actions}
        )
        lines.append(json.dumps({"episode_index": e, "tasks": [task], "length": n}))
        tasks.append(json.dumps({"task_index": e, "task": task}))
        index += n
    (scene / "meta/episodes.jsonl").write_text("\n".join(lines) + "\n")
    (scene / "meta/tasks.jsonl").write_text("\n".join(tasks) + "\n")
    info = {
        "codebase_version": "v2.1", "total_episodes": len(episodes), "total_frames": index, "chunks_size": 1000,
        "fps": 30, "total_videos": 0, "data_path": "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet",
    }
    (scene / "meta/info.json").write_text(json.dumps(info, indent=2) + "\n")
    (ROOT / "expected.json").write_text(json.dumps(expected, indent=2) + "\n")
    size = sum(p.stat().st_size for p in ROOT.rglob("*") if p.is_file())
    print(f"wrote {ROOT}: {size} bytes")


def lerobot():
    """Two episodes of a robot walking a curve, written by LeRobotDataset.create / add_frame /
    save_episode: observation.images.front (image, 24 × 32), observation.state [x, y, yaw],
    action [v, w]; with the camera as an image feature, and as a video feature: AV1 (LeRobot's
    default codec), and for v3.0 also H.264 (LeRobot's own `encode_video_frames` with
    `vcodec="h264"`, which PyAV's wheel encodes with libx264)."""
    import functools

    from lerobot.datasets import lerobot_dataset
    from lerobot.datasets.lerobot_dataset import CODEBASE_VERSION, LeRobotDataset

    walks = [
        ("Walk ahead along the corridor.", [(0.1 * k, 0.0, 0.0) for k in range(5)]),
        ("Curve left around the table.", [(0.25 * math.sin(0.3 * k) / 0.3, 0.25 * (1 - math.cos(0.3 * k)) / 0.3, 0.3 * k) for k in range(6)]),
    ]
    # (directory, camera as video, codec, depth feature)
    if CODEBASE_VERSION == "v3.0":
        runs = [
            ("lerobot-v3.0", False, None, False),
            ("lerobot-v3.0-video", True, None, False),
            ("lerobot-v3.0-h264", True, "h264", False),
            ("lerobot-v3.0-depth", False, None, True),
        ]
    else:
        runs = [("lerobot-v2.1", False, None, False), ("lerobot-v2.1-video", True, None, False)]
    default_encoder = lerobot_dataset.encode_video_frames
    for name, use_videos, vcodec, with_depth in runs:
        lerobot_dataset.encode_video_frames = functools.partial(default_encoder, vcodec=vcodec) if vcodec else default_encoder
        root = ROOT.parent / name
        if root.exists():
            import shutil

            shutil.rmtree(root)
        camera = "video" if use_videos else "image"
        features = {
            "observation.images.front": {"dtype": camera, "shape": (24, 32, 3), "names": ["height", "width", "channels"]},
            "observation.state": {"dtype": "float32", "shape": (3,), "names": ["x", "y", "yaw"]},
            "action": {"dtype": "float32", "shape": (2,), "names": ["v", "w"]},
        }
        if with_depth:
            # Metres along the optical axis, seen by the InternNav fixture's camera (1.25 m up,
            # 30° down, 79° across): the floor, and in episode 1 a box 1.5 m ahead.
            features["observation.depth"] = {"dtype": "float32", "shape": (24, 32), "names": ["height", "width"]}
        ds = LeRobotDataset.create("span-nav/fixture", fps=10, features=features, root=root, use_videos=use_videos)
        for e, (task, poses) in enumerate(walks):
            for k, pose in enumerate(poses):
                image = np.zeros((24, 32, 3), dtype=np.uint8)
                image[..., 0] = np.linspace(0, 255, 32, dtype=np.uint8)[None, :]
                image[..., 1] = 40 * k
                image[..., 2] = 100 * e
                state = np.array(pose, dtype=np.float32)
                frame = {"observation.images.front": image, "observation.state": state, "action": np.array([0.5, 0.0], dtype=np.float32)}
                if with_depth:
                    frame["observation.depth"] = (depth_image(box=e == 1) / 1000.0).astype(np.float32)
                if CODEBASE_VERSION == "v3.0":
                    ds.add_frame({**frame, "task": task})
                else:
                    ds.add_frame(frame, task=task)
            ds.save_episode()
        if CODEBASE_VERSION == "v3.0":
            ds.finalize()
        if not use_videos:
            # The frames live in the tables; the writer's own copies are not part of the format.
            import shutil

            shutil.rmtree(root / "images", ignore_errors=True)
        expected = {
            "episodes": [
                {"episode_index": e, "task": task, "poses": [[float(np.float32(v)) for v in p] for p in poses]}
                for e, (task, poses) in enumerate(walks)
            ]
        }
        (root / "expected.json").write_text(json.dumps(expected, indent=2) + "\n")
        size = sum(p.stat().st_size for p in root.rglob("*") if p.is_file())
        print(f"wrote {root}: {size} bytes")


def video_clip():
    """tests/fixtures/video/h264-motion.mp4: 20 frames of a pattern moving across 64 × 48, encoded
    by LeRobot's own `encode_video_frames` with `vcodec="h264"` (libx264, a keyframe every 2
    frames): P-frames that OpenH264 holds back, which the walks' still frames do not have."""
    import tempfile

    from lerobot.datasets.video_utils import encode_video_frames

    out = ROOT.parent / "video"
    out.mkdir(exist_ok=True)
    with tempfile.TemporaryDirectory() as frames:
        for k in range(20):
            yy, xx = np.mgrid[0:48, 0:64]
            image = np.stack([(xx + 7 * k) % 256, (yy + 5 * k) % 256, ((xx + yy) // 4) % 256], -1).astype(np.uint8)
            Image.fromarray(image).save(pathlib.Path(frames) / f"frame-{k:06d}.png")
        encode_video_frames(frames, out / "h264-motion.mp4", 10, vcodec="h264", overwrite=True)
    print(f"wrote {out / 'h264-motion.mp4'}")


def bench_video(out, vcodec):
    """A LeRobot v3.0 dataset for timing video imports, not a fixture: 4 episodes of 50 frames at
    640 × 480 (a moving pattern with noise), the camera a video feature of `vcodec` (libsvtav1,
    LeRobot's default, or h264), written by lerobot 0.4.2 to `out`."""
    import functools
    import shutil

    from lerobot.datasets import lerobot_dataset
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root = pathlib.Path(out)
    shutil.rmtree(root, ignore_errors=True)
    lerobot_dataset.encode_video_frames = functools.partial(lerobot_dataset.encode_video_frames, vcodec=vcodec)
    features = {
        "observation.images.front": {"dtype": "video", "shape": (480, 640, 3), "names": ["height", "width", "channels"]},
        "observation.state": {"dtype": "float32", "shape": (3,), "names": ["x", "y", "yaw"]},
    }
    ds = LeRobotDataset.create("span-nav/bench", fps=10, features=features, root=root, use_videos=True)
    rng = np.random.default_rng(0)
    yy, xx = np.mgrid[0:480, 0:640]
    for e in range(4):
        for k in range(50):
            image = np.stack([(xx + 7 * k) % 256, (yy + 5 * k) % 256, ((xx + yy) // 4 + 40 * e) % 256], -1)
            image = np.clip(image + rng.integers(-8, 8, image.shape), 0, 255).astype(np.uint8)
            state = np.array([0.1 * k, 0.0, 0.0], np.float32)
            ds.add_frame({"observation.images.front": image, "observation.state": state, "task": "Walk ahead."})
        ds.save_episode()
    ds.finalize()
    print(f"wrote {root}")


def video_frames():
    """For every video fixture, the frames FFmpeg decodes (PyAV, the library LeRobot's loaders
    use, converted to rgb24 by swscale): `frames.json` with each frame's presentation time and
    channel means, and every pixel of the middle frame. The importer's own decoders are checked
    against them."""
    import av

    for root in sorted(ROOT.parent.glob("lerobot-*")) + [ROOT.parent / "video"]:
        videos = sorted(root.glob("videos/**/*.mp4")) or sorted(root.glob("*.mp4"))
        if not videos:
            continue
        files = []
        for path in videos:
            with av.open(str(path)) as container:
                stream = container.streams.video[0]
                frames = [(float(f.pts * stream.time_base), f.to_ndarray(format="rgb24")) for f in container.decode(stream)]
            middle = frames[len(frames) // 2]
            files.append({
                "file": str(path.relative_to(root)),
                "codec": stream.codec_context.name,
                "times": [t for t, _ in frames],
                "means": [[round(float(rgb[..., c].mean()), 3) for c in range(3)] for _, rgb in frames],
                "middle": {"time": middle[0], "pixels": middle[1].tolist()},
            })
        (root / "frames.json").write_text(json.dumps({"files": files}) + "\n")
        print(f"wrote {root / 'frames.json'}")


if __name__ == "__main__":
    import sys

    if len(sys.argv) > 1 and sys.argv[1] == "bench-video":
        bench_video(sys.argv[2], sys.argv[3] if len(sys.argv) > 3 else "libsvtav1")
    else:
        commands = {"internnav": internnav, "lerobot": lerobot, "video-clip": video_clip, "video-frames": video_frames}
        commands[sys.argv[1] if len(sys.argv) > 1 else "internnav"]()
