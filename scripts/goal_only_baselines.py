#!/usr/bin/env python3
"""How much of a dataset's trajectory labels the goal alone explains.

For the goal-conditioned tasks (point goal, urban) every prompt restates the goal in the robot's
frame (`model::span_nav::prompt`): distance, bearing and a bearing word. Two predictors that see
only that goal, fitted on the training split and scored on another split with `eval open-loop`'s
`L_act` (squared error over (x, y, theta), mean over the waypoints):

* `words`: the mean training label of the goal's bearing sector, the sectors the prompt's words
  name ("straight ahead", "ahead to your left", "to your left", "behind you to the left",
  "behind you", and the right-hand ones);
* `knn`: the mean label of the k training steps whose goals are nearest.

A model that reads the goal from its prompt should reach at least `words`; one that ignores its
inputs scores no better than the task's mean label (`mean`; `eval open-loop`'s mean trajectory is
the whole split's, so it is a little higher).

    python3 scripts/goal_only_baselines.py data/small --split val

Needs numpy.
"""

import argparse
import json
import math
from pathlib import Path

import numpy as np


def sector(x, y):
    """The bearing word's sector of a goal at (x, y) in the robot frame (`goal_update`)."""
    a = abs(math.degrees(math.atan2(y, x)))
    band = 0 if a < 20 else 1 if a < 70 else 2 if a < 110 else 3 if a < 160 else 4
    return band, (y >= 0) if band in (1, 2, 3) else None


def goal_rows(dataset):
    """Per (split, task): (goal x, goal y in the robot frame, label [M*3], step index) rows."""
    rows = {}
    with open(Path(dataset) / "episodes.jsonl") as lines:
        for line in lines:
            episode = json.loads(line)
            if episode["task"] == "vln" or episode.get("goal") is None:
                continue
            gx, gy = episode["goal"]
            for index, step in enumerate(episode["steps"]):
                x, y, yaw = step["pose"]
                c, s = math.cos(yaw), math.sin(yaw)
                dx, dy = gx - x, gy - y
                label = np.asarray(step["trajectory"], dtype=float).ravel()
                key = (episode["split"], episode["task"])
                rows.setdefault(key, []).append((c * dx + s * dy, -s * dx + c * dy, label, index))
    return rows


def l_act(plan, label):
    return float(((plan - label) ** 2).sum() / (len(label) / 3))


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("dataset")
    parser.add_argument("--split", default="val")
    parser.add_argument("--k", type=int, default=30)
    args = parser.parse_args()
    rows = goal_rows(args.dataset)
    # The last three columns: the episodes' first steps only (the robot at its random start heading).
    print(f"{'task':<10} {'steps':>6} {'mean':>7} {'words':>7} {'knn':>7} {'starts':>7} {'mean':>7} {'words':>7}")
    for task in ("pointgoal", "urban"):
        train, scored = rows.get(("train", task), []), rows.get((args.split, task), [])
        if not train or not scored:
            continue
        goals = np.array([[r[0], r[1]] for r in train])
        labels = np.array([r[2] for r in train])
        sectors = {}
        for (x, y, label, _) in train:
            sectors.setdefault(sector(x, y), []).append(label)
        by_sector = {k: np.mean(v, axis=0) for k, v in sectors.items()}
        fallback = labels.mean(axis=0)
        mean = np.mean([r[2] for r in scored], axis=0)
        first_mean = np.mean([r[2] for r in scored if r[3] == 0], axis=0)
        score = {"mean": [], "words": [], "knn": [], "first mean": [], "first words": []}
        for (x, y, label, index) in scored:
            words = by_sector.get(sector(x, y), fallback)
            nearest = np.argsort(((goals - [x, y]) ** 2).sum(axis=1))[: args.k]
            score["mean"].append(l_act(mean, label))
            score["words"].append(l_act(words, label))
            score["knn"].append(l_act(labels[nearest].mean(axis=0), label))
            if index == 0:
                score["first mean"].append(l_act(first_mean, label))
                score["first words"].append(l_act(words, label))
        m = {k: np.mean(v) for k, v in score.items()}
        print(
            f"{task:<10} {len(scored):>6} {m['mean']:>7.3f} {m['words']:>7.3f} {m['knn']:>7.3f}"
            f" {len(score['first mean']):>7} {m['first mean']:>7.3f} {m['first words']:>7.3f}"
        )


if __name__ == "__main__":
    main()
