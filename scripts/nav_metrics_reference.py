#!/usr/bin/env python3
"""Independent reference for eval::metrics (habitat / VLN-CE formulas, MetaUrban Cost and SNS).

Writes tests/fixtures/nav-metrics.json: seeded random episodes in the `eval metrics` input format
and the metrics this script computes for each. Pure Python (no numpy), exact DTW by the textbook
recursion. Run: python3 scripts/nav_metrics_reference.py
"""
import json
import math
import random
from pathlib import Path

SUCCESS_DISTANCE = 3.0
NDTW_THRESHOLD = 3.0


def dist(a, b):
    return math.hypot(a[0] - b[0], a[1] - b[1])


def path_length(path):
    return sum(dist(path[i], path[i + 1]) for i in range(len(path) - 1))


def dtw(q, r):
    inf = float("inf")
    d = [[inf] * (len(r) + 1) for _ in range(len(q) + 1)]
    d[0][0] = 0.0
    for i in range(1, len(q) + 1):
        for j in range(1, len(r) + 1):
            d[i][j] = dist(q[i - 1], r[j - 1]) + min(d[i - 1][j], d[i][j - 1], d[i - 1][j - 1])
    return d[len(q)][len(r)]


def metrics(ep):
    ref, agent = ep["reference_path"], ep["agent_path"]
    goal = ref[-1]
    sd = ep.get("success_distance", SUCCESS_DISTANCE)
    ne = dist(agent[-1], goal)
    success = ep["stopped"] and ne < sd
    oracle = any(dist(p, goal) < sd for p in agent)
    l = ep.get("geodesic_start_distance", dist(agent[0], goal))
    p = path_length(agent)
    spl = l / max(l, p) if success else 0.0
    q = [agent[0]] + [agent[i] for i in range(1, len(agent)) if agent[i] != agent[i - 1]]
    ndtw = math.exp(-dtw(q, ref) / (len(ref) * NDTW_THRESHOLD))
    steps = max(len(agent) - 1, 1)
    return {
        "ne": ne,
        "sr": float(success),
        "os": float(oracle),
        "spl": spl,
        "ndtw": ndtw,
        "sdtw": float(success) * ndtw,
        "path_length": p,
        "cost": float(ep.get("collisions", 0)),
        "sns": 1.0 - min(ep.get("social_violations", 0) / steps, 1.0),
    }


def random_episode(rng, k):
    ref = [[0.0, 0.0]]
    for _ in range(rng.randint(1, 8)):
        ref.append([ref[-1][0] + rng.uniform(0.2, 2.0), ref[-1][1] + rng.uniform(-1.5, 1.5)])
    agent = [[rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5)]]
    for _ in range(rng.randint(0, 12)):
        if rng.random() < 0.15:
            agent.append(list(agent[-1]))  # standing still
        else:
            agent.append([agent[-1][0] + rng.uniform(-0.3, 1.8), agent[-1][1] + rng.uniform(-1.2, 1.2)])
    ep = {"episode_id": f"ep-{k:02d}", "reference_path": ref, "agent_path": agent, "stopped": rng.random() < 0.8}
    if rng.random() < 0.5:
        ep["geodesic_start_distance"] = path_length(ref) * rng.uniform(0.9, 1.1)
    if rng.random() < 0.5:
        ep["collisions"] = rng.randint(0, 4)
        ep["social_violations"] = rng.randint(0, 3)
    if rng.random() < 0.3:
        ep["success_distance"] = rng.choice([1.0, 1.5, 3.0])
    return ep


def main():
    rng = random.Random(20261212)
    episodes = [random_episode(rng, k) for k in range(40)]
    out = {"episodes": episodes, "expected": [metrics(e) for e in episodes]}
    path = Path(__file__).resolve().parent.parent / "tests" / "fixtures" / "nav-metrics.json"
    path.write_text(json.dumps(out, indent=1) + "\n")
    print(f"{path}: {len(episodes)} episodes, SR {sum(m['sr'] for m in out['expected']) / len(episodes):.2f}")


if __name__ == "__main__":
    main()
