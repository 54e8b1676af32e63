#!/usr/bin/env python3
"""Loads a dataset written by `falcon export lerobot` with the `lerobot` package and checks every frame.

Nothing of FALCON is imported. The dataset is opened as LeRobot's own training code opens it
(`LeRobotDataset(repo_id, root=...)`, local files only), every frame is read through a torch DataLoader, and
each is checked against the dataset's metadata: shapes and dtypes of every feature, images in [0, 1], frame and
episode indices consistent with meta/episodes, timestamps equal to frame_index / fps, and `delta_timestamps`
windows (as a diffusion policy asks for them) padded at episode edges. It also compares the mean of
`observation.state` and `action` over all frames with meta/stats.json. Exits non-zero on any mismatch.

    python3 -m venv .venv && .venv/bin/pip install lerobot
    .venv/bin/python scripts/check_lerobot.py /tmp/t2-lerobot
"""

import sys
from pathlib import Path

import numpy as np
import torch
from lerobot.datasets.lerobot_dataset import LeRobotDataset


def main(root):
    root = Path(root)
    ds = LeRobotDataset("falcon/export", root=root)
    meta = ds.meta
    fps = meta.fps
    print(f"{root}: lerobot {__import__('lerobot').__version__}, codebase {meta.info['codebase_version']}, "
          f"{ds.num_episodes} episodes, {ds.num_frames} frames at {fps} fps, robot {meta.robot_type}")
    print("features:", {k: (v["dtype"], tuple(v["shape"])) for k, v in meta.features.items()})
    print("tasks:", list(meta.tasks.index))
    assert all(isinstance(t, str) and t for t in meta.tasks.index), "tasks are not instruction strings"
    assert len(ds) == meta.total_frames, (len(ds), meta.total_frames)

    camera_keys = meta.camera_keys
    sums = {k: 0.0 for k in ("observation.state", "action")}
    frames = 0
    loader = torch.utils.data.DataLoader(ds, batch_size=64, shuffle=False, num_workers=0)
    for batch in loader:
        n = batch["index"].shape[0]
        for key in camera_keys:
            h, w, c = meta.features[key]["shape"]
            img = batch[key]
            assert img.shape == (n, c, h, w), (key, img.shape)
            assert img.dtype == torch.float32 and img.min() >= 0 and img.max() <= 1, key
        for key in sums:
            dim = meta.features[key]["shape"][0]
            assert batch[key].shape == (n, dim), (key, batch[key].shape)
            sums[key] = sums[key] + batch[key].double().sum(0)
        ts = batch["timestamp"].double()
        expected = batch["frame_index"].double() / fps
        assert torch.allclose(ts, expected, atol=1e-4), "timestamps are not frame_index / fps"
        for i, e in zip(batch["index"].tolist(), batch["episode_index"].tolist()):
            ep = meta.episodes[e]
            assert ep["dataset_from_index"] <= i < ep["dataset_to_index"], (i, e)
        assert all(ds.meta.tasks.index[t] == s for t, s in zip(batch["task_index"].tolist(), batch["task"]))
        frames += n
    assert frames == meta.total_frames
    for key, total in sums.items():
        mean = (total / frames).numpy()
        stats = np.asarray(meta.stats[key]["mean"])
        assert np.allclose(mean, stats, atol=1e-4), (key, mean, stats)
        print(f"{key}: mean over {frames} frames matches meta/stats.json ({len(mean)} values)")

    # Windows as a diffusion policy asks for them: 2 observations back, 16 actions ahead.
    period = 1.0 / fps
    windowed = LeRobotDataset(
        "falcon/export",
        root=root,
        delta_timestamps={
            "observation.state": [-period, 0.0],
            camera_keys[0]: [-period, 0.0],
            "action": [k * period for k in range(16)],
        },
    )
    first = meta.episodes[0]
    item = windowed[first["dataset_from_index"]]
    assert item["observation.state"].shape[0] == 2 and item["action"].shape[0] == 16
    assert item["observation.state_is_pad"].tolist() == [True, False], "window before the first frame is padded"
    last = windowed[first["dataset_to_index"] - 1]
    assert last["action_is_pad"][1:].all(), "window past the last frame is padded"
    print(f"delta_timestamps windows: state {tuple(item['observation.state'].shape)}, "
          f"{camera_keys[0]} {tuple(item[camera_keys[0]].shape)}, action {tuple(item['action'].shape)}, padded at edges")
    print(f"OK: {frames} frames, {len(camera_keys)} cameras")


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit(__doc__)
    main(sys.argv[1])
