#!/usr/bin/env python3
"""Writes a small LeRobotDataset with the `lerobot` package's own writer, for checking FALCON's import.

The dataset is deliberately unlike FALCON's export: other feature names, 30 fps, 48x64 images (not square),
separate arm and base state features, an extra feature FALCON ignores, two tasks. Values are smooth synthetic
signals. `docs/datasets.md` has the mapping file that trains FALCON's policies on it:

    .venv/bin/python scripts/make_lerobot_dataset.py /tmp/foreign
    falcon train-policy --side arm --data /tmp/foreign --lerobot-map scripts/foreign-map.toml --out /tmp/arm --steps 20
"""

import sys
from pathlib import Path

import numpy as np
from lerobot.datasets.lerobot_dataset import LeRobotDataset


def image(h, w, t, phase):
    y, x = np.mgrid[0:h, 0:w]
    r = (128 + 100 * np.sin(x / 7.0 + t + phase)).astype(np.uint8)
    g = (128 + 100 * np.cos(y / 5.0 - t)).astype(np.uint8)
    b = np.full((h, w), int(40 * phase) % 256, np.uint8)
    return np.stack([r, g, b], axis=-1)


def main(root):
    features = {
        "observation.images.gripper": {"dtype": "image", "shape": (48, 64, 3), "names": ["height", "width", "channels"]},
        "observation.images.front": {"dtype": "image", "shape": (48, 64, 3), "names": ["height", "width", "channels"]},
        "observation.images.top": {"dtype": "image", "shape": (48, 64, 3), "names": ["height", "width", "channels"]},
        "observation.arm_state": {"dtype": "float32", "shape": (10,), "names": [f"a{i}" for i in range(10)]},
        "observation.base_state": {"dtype": "float32", "shape": (8,), "names": [f"b{i}" for i in range(8)]},
        "observation.temperature": {"dtype": "float32", "shape": (1,), "names": None},
        "action": {"dtype": "float32", "shape": (15,), "names": [f"u{i}" for i in range(15)]},
    }
    ds = LeRobotDataset.create(
        repo_id="someone/foreign", fps=30, root=Path(root), features=features, use_videos=False, robot_type="other"
    )
    for episode, task in enumerate(["pick the cube", "open the drawer", "pick the cube"]):
        for k in range(45 + 10 * episode):
            t = k / 30.0
            ds.add_frame({
                "observation.images.gripper": image(48, 64, t, 0.0),
                "observation.images.front": image(48, 64, t, 1.0),
                "observation.images.top": image(48, 64, t, 2.0),
                "observation.arm_state": np.sin(t + np.arange(10) * 0.3).astype(np.float32),
                "observation.base_state": np.cos(t + np.arange(8) * 0.2).astype(np.float32),
                "observation.temperature": np.array([20.0 + t], np.float32),
                "action": np.sin(t + 0.1 + np.arange(15) * 0.25).astype(np.float32),
                "task": task,
            })
        ds.save_episode()
    ds.finalize()
    print(f"{root}: {ds.meta.total_episodes} episodes, {ds.meta.total_frames} frames, written by lerobot")


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit(__doc__)
    main(sys.argv[1])
