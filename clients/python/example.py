"""Drives a span-nav server with the frames of one recorded episode of a dataset, as a robot
would send its camera's frames, and prints each step's plan.

    cargo run --release -p serve -- --bundle bundle &
    python clients/python/example.py --dataset data/tiny --episode 0
"""

import argparse
import json
from pathlib import Path

from span_nav_client import SpanNavClient, unpack_occupancy


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--url", default="http://127.0.0.1:8700")
    parser.add_argument("--token-file", type=Path)
    parser.add_argument("--dataset", type=Path, default=Path("data/tiny"))
    parser.add_argument("--episode", type=int, default=0, help="the episode's line in episodes.jsonl")
    parser.add_argument("--steps", type=int, default=5)
    args = parser.parse_args()

    token = args.token_file.read_text().splitlines()[0].strip() if args.token_file else None
    client = SpanNavClient(args.url, token=token)
    info = client.info()
    cameras = [c["name"] for c in info["cameras"]]
    print(f"model: {info['model']}, cameras {cameras}, {info['waypoints']['count']} waypoints")

    with open(args.dataset / "episodes.jsonl") as lines:
        episode = json.loads(lines.readlines()[args.episode])
    task, instruction = episode["task"], episode["instruction"]
    print(f"episode {episode['episode_id']} ({task}): {instruction}")
    with client.open_session(task, instruction) as session:
        for k, step in enumerate(episode["steps"][: args.steps]):
            # The step's frames, one file per camera in the manifest's order.
            frames = {name: (args.dataset / path).read_bytes() for name, path in zip(cameras, step["frames"])}
            # A point-goal or urban robot sends its goal in its own frame at every step; the
            # dataset records the robot's pose [x, y, yaw] and the goal in the world frame.
            goal = None
            if task in info["goal_tasks"]:
                goal = robot_frame_goal(step["pose"], episode["goal"])
            plan = session.step(frames, goal=goal, occupancy=info["model"]["occupancy"])
            occupied = sum(map(sum, (row for layer in unpack_occupancy(plan) for row in layer))) if "occupancy" in plan else "-"
            first = plan["waypoints"][0]
            print(f"step {k}: first waypoint ({first[0]:+.2f}, {first[1]:+.2f}) m, stop {plan['stop']}, "
                  f"{occupied} occupied voxels, {plan['latency_ms']:.1f} ms")


def robot_frame_goal(pose: list, goal: list) -> list:
    import math

    x, y, yaw = pose
    dx, dy = goal[0] - x, goal[1] - y
    c, s = math.cos(yaw), math.sin(yaw)
    return [c * dx + s * dy, -s * dx + c * dy]


if __name__ == "__main__":
    main()
