#!/usr/bin/env python3
"""PyTorch timings of the two whole workloads of `falcon bench kernels`, same shapes as the Rust side:

1. `policy_train_step`: one training step of the shipped diffusion policy (policy/src/model, shipped_config():
   U-Net 32-64-128, step embedding 64, kernel 5, 8 groups; per camera a ResNet-style encoder 16-32-64-128 with
   GroupNorm, spatial softmax over 32 keypoints, 64 features; proprio MLP 10 -> 64 -> 64; two 56 px cameras,
   observation horizon 2, prediction horizon 16, action dim 10, batch 32): epsilon-prediction MSE at random
   timesteps of the squared-cosine schedule, backward, AdamW step.
2. `clip_vit_b32_3views`: CLIP ViT-B/32 image features (vision tower, post LayerNorm, visual projection) of three
   224 x 224 images, random weights, inference mode.

This is a port of our architecture, not LeRobot's: the parameter count is printed so it can be checked against
the Rust side (`falcon bench kernels` prints it too). Runs on `--threads` CPU threads (`falcon bench kernels`
passes the Rust kernels' count). Prints torch's version and its threads first, then one JSON line per workload:

    {"torch": "2.5.1", "threads": 2}
    {"workload": "policy_train_step", "torch_ms": 95.1, "params": 2420000}

Usage: python3 scripts/bench_workloads_torch.py --threads N [--runs 5] [--only WORKLOAD]

`falcon bench kernels` runs it once per round and workload (`--only`), alternating with its own timings, so
that a change of load on the machine between the two sides shows as spread across rounds, not as a ratio.
"""
import argparse
import json
import math
import statistics
import time

import torch
import torch.nn as nn
import torch.nn.functional as F

# ---------------------------------------------------------------- diffusion policy (policy/src/model)


class DownResBlock(nn.Module):
    def __init__(self, c_in, c_out, groups):
        super().__init__()
        self.conv0 = nn.Conv2d(c_in, c_out, 3, 2, 1)
        self.norm0 = nn.GroupNorm(groups, c_out)
        self.conv1 = nn.Conv2d(c_out, c_out, 3, 1, 1)
        self.norm1 = nn.GroupNorm(groups, c_out)
        self.shortcut = nn.Conv2d(c_in, c_out, 1, 2, 0, bias=False)
        self.norm_sc = nn.GroupNorm(groups, c_out)

    def forward(self, x):
        h = F.relu(self.norm0(self.conv0(x)))
        h = self.norm1(self.conv1(h))
        return F.relu(h + self.norm_sc(self.shortcut(x)))


def spatial_softmax(maps):
    n, k, h, w = maps.shape
    probs = torch.softmax(maps.reshape(n * k, h * w), dim=-1)
    xs = torch.linspace(-1, 1, w) if w > 1 else torch.zeros(1)
    ys = torch.linspace(-1, 1, h) if h > 1 else torch.zeros(1)
    gy, gx = torch.meshgrid(ys, xs, indexing="ij")
    pos = torch.stack([gx.reshape(-1), gy.reshape(-1)], dim=1)
    return (probs @ pos).reshape(n, 2 * k)


class VisionEncoder(nn.Module):
    def __init__(self, channels=(16, 32, 64, 128), groups=8, keypoints=32, feature_dim=64):
        super().__init__()
        self.stem = nn.Conv2d(3, channels[0], 3, 2, 1)
        self.stem_norm = nn.GroupNorm(groups, channels[0])
        self.blocks = nn.ModuleList(DownResBlock(a, b, groups) for a, b in zip(channels, channels[1:]))
        self.keypoints = nn.Conv2d(channels[-1], keypoints, 1)
        self.out = nn.Linear(2 * keypoints, feature_dim)

    def forward(self, images):
        x = F.relu(self.stem_norm(self.stem(images * 2.0 - 1.0)))
        for b in self.blocks:
            x = b(x)
        return F.relu(self.out(spatial_softmax(self.keypoints(x))))


class Mlp(nn.Module):
    def __init__(self, d_in, d_hidden, d_out):
        super().__init__()
        self.fc0 = nn.Linear(d_in, d_hidden)
        self.fc1 = nn.Linear(d_hidden, d_out)

    def forward(self, x):
        return self.fc1(F.mish(self.fc0(x)))


class Conv1dBlock(nn.Module):
    def __init__(self, c_in, c_out, k, groups):
        super().__init__()
        self.conv = nn.Conv1d(c_in, c_out, k, padding=k // 2)
        self.norm = nn.GroupNorm(groups, c_out)

    def forward(self, x):
        return F.mish(self.norm(self.conv(x)))


class CondResBlock(nn.Module):
    def __init__(self, c_in, c_out, cond_dim, k, groups):
        super().__init__()
        self.block0 = Conv1dBlock(c_in, c_out, k, groups)
        self.block1 = Conv1dBlock(c_out, c_out, k, groups)
        self.film = nn.Linear(cond_dim, 2 * c_out)
        self.residual = nn.Conv1d(c_in, c_out, 1) if c_in != c_out else None
        self.c_out = c_out

    def forward(self, x, cond_act):
        h = self.block0(x)
        sb = self.film(cond_act)
        h = h * sb[:, : self.c_out, None] + sb[:, self.c_out :, None]
        h = self.block1(h)
        return h + (self.residual(x) if self.residual is not None else x)


def sinusoidal(t, dim):
    half = dim // 2
    scale = math.log(10000.0) / (half - 1)
    freqs = torch.exp(-torch.arange(half, dtype=torch.float32) * scale)
    args = t.float()[:, None] * freqs[None]
    return torch.cat([args.sin(), args.cos()], dim=1)


class Upsample1d(nn.Module):
    def __init__(self, c):
        super().__init__()
        self.conv = nn.Conv1d(c, c, 3, padding=1)

    def forward(self, x):
        return self.conv(x.repeat_interleave(2, dim=2))


class Unet(nn.Module):
    def __init__(self, action_dim, cond_global, down=(32, 64, 128), k=5, groups=8, dsed=64):
        super().__init__()
        self.dsed = dsed
        self.step_fc0 = nn.Linear(dsed, 4 * dsed)
        self.step_fc1 = nn.Linear(4 * dsed, dsed)
        cond = dsed + cond_global
        dims = [action_dim, *down]
        n = len(down)
        self.downs = nn.ModuleList()
        for i in range(n):
            m = nn.Module()
            m.res0 = CondResBlock(dims[i], dims[i + 1], cond, k, groups)
            m.res1 = CondResBlock(dims[i + 1], dims[i + 1], cond, k, groups)
            m.down = nn.Conv1d(dims[i + 1], dims[i + 1], 3, 2, 1) if i + 1 < n else None
            self.downs.append(m)
        self.mids = nn.ModuleList(CondResBlock(down[-1], down[-1], cond, k, groups) for _ in range(2))
        self.ups = nn.ModuleList()
        for i in reversed(range(1, n)):
            m = nn.Module()
            m.res0 = CondResBlock(2 * dims[i + 1], dims[i], cond, k, groups)
            m.res1 = CondResBlock(dims[i], dims[i], cond, k, groups)
            m.up = Upsample1d(dims[i])
            self.ups.append(m)
        self.final_block = Conv1dBlock(down[0], down[0], k, groups)
        self.final_conv = nn.Conv1d(down[0], action_dim, 1)

    def forward(self, sample, t, global_cond):
        emb = self.step_fc1(F.mish(self.step_fc0(sinusoidal(t, self.dsed))))
        cond_act = F.mish(torch.cat([emb, global_cond], dim=1))
        x = sample.transpose(1, 2)
        skips = []
        for m in self.downs:
            x = m.res1(m.res0(x, cond_act), cond_act)
            skips.append(x)
            if m.down is not None:
                x = m.down(x)
        for m in self.mids:
            x = m(x, cond_act)
        for m in self.ups:
            x = torch.cat([x, skips.pop()], dim=1)
            x = m.up(m.res1(m.res0(x, cond_act), cond_act))
        return self.final_conv(self.final_block(x)).transpose(1, 2)


class DiffusionPolicy(nn.Module):
    def __init__(self, cameras=2, action_dim=10, proprio_dim=10, obs_horizon=2, train_steps=100):
        super().__init__()
        self.cameras = nn.ModuleList(VisionEncoder() for _ in range(cameras))
        self.proprio = Mlp(proprio_dim, 64, 64)
        self.obs_horizon = obs_horizon
        cond = obs_horizon * (cameras * 64 + 64)
        self.unet = Unet(action_dim, cond)
        abar = lambda t: math.cos((t + 0.008) / 1.008 * math.pi / 2) ** 2
        betas = [min(1 - abar((i + 1) / train_steps) / abar(i / train_steps), 0.999) for i in range(train_steps)]
        self.register_buffer("alphas_cumprod", torch.cumprod(1 - torch.tensor(betas, dtype=torch.float64), 0).float())
        self.train_steps = train_steps

    def loss(self, images, proprio, actions):
        b, to = proprio.shape[:2]
        feats = [enc(img.reshape(b * to, *img.shape[2:])).reshape(b, to, -1) for enc, img in zip(self.cameras, images)]
        feats.append(self.proprio(proprio))
        cond = torch.cat(feats, dim=2).reshape(b, -1)
        noise = torch.randn_like(actions)
        t = torch.randint(0, self.train_steps, (b,))
        a = self.alphas_cumprod[t].sqrt()[:, None, None]
        s = (1 - self.alphas_cumprod[t]).sqrt()[:, None, None]
        pred = self.unet(a * actions + s * noise, t, cond)
        return F.mse_loss(pred, noise)


def policy_train_step(runs):
    torch.manual_seed(0)
    model = DiffusionPolicy()
    b, to, side = 32, 2, 56
    images = [torch.rand(b, to, 3, side, side) * 0.2 + 0.4 for _ in range(2)]
    proprio = torch.randn(b, to, 10)
    actions = torch.zeros(b, 16, 10)
    opt = torch.optim.AdamW(model.parameters(), lr=1e-5, betas=(0.95, 0.999), eps=1e-8, weight_decay=1e-6)

    def step():
        opt.zero_grad(set_to_none=True)
        model.loss(images, proprio, actions).backward()
        opt.step()

    params = sum(p.numel() for p in model.parameters())
    return median_ms(step, runs), params


# ---------------------------------------------------------------- CLIP ViT-B/32 vision tower (clip/src/vision.rs)


class ClipLayer(nn.Module):
    def __init__(self, d=768, heads=12, inter=3072):
        super().__init__()
        self.heads = heads
        self.ln1 = nn.LayerNorm(d)
        self.qkv = nn.Linear(d, 3 * d)
        self.out = nn.Linear(d, d)
        self.ln2 = nn.LayerNorm(d)
        self.fc1 = nn.Linear(d, inter)
        self.fc2 = nn.Linear(inter, d)

    def forward(self, x):
        b, n, d = x.shape
        q, k, v = self.qkv(self.ln1(x)).reshape(b, n, 3, self.heads, d // self.heads).permute(2, 0, 3, 1, 4)
        att = torch.softmax(q @ k.transpose(-1, -2) * (d // self.heads) ** -0.5, dim=-1) @ v
        x = x + self.out(att.transpose(1, 2).reshape(b, n, d))
        h = self.fc1(self.ln2(x))
        return x + self.fc2(h * torch.sigmoid(1.702 * h))  # quick GELU, as CLIP


class ClipVision(nn.Module):
    def __init__(self, d=768, layers=12, patch=32, image=224, proj=512):
        super().__init__()
        self.patch = nn.Conv2d(3, d, patch, patch, bias=False)
        self.cls = nn.Parameter(torch.randn(d))
        self.pos = nn.Parameter(torch.randn((image // patch) ** 2 + 1, d) * 0.02)
        self.pre = nn.LayerNorm(d)
        self.layers = nn.ModuleList(ClipLayer(d) for _ in range(layers))
        self.post = nn.LayerNorm(d)
        self.proj = nn.Linear(d, proj, bias=False)

    def forward(self, pixels):
        x = self.patch(pixels).flatten(2).transpose(1, 2)
        x = torch.cat([self.cls.expand(x.shape[0], 1, -1), x], dim=1) + self.pos
        x = self.pre(x)
        for layer in self.layers:
            x = layer(x)
        return self.proj(self.post(x[:, 0]))


def clip_forward(runs):
    torch.manual_seed(0)
    model = ClipVision().eval()
    pixels = torch.randn(3, 3, 224, 224)
    with torch.inference_mode():
        ms = median_ms(lambda: model(pixels), runs)
    return ms, sum(p.numel() for p in model.parameters())


def median_ms(f, runs):
    f()  # warm-up
    times = []
    for _ in range(max(runs, 1)):
        t = time.perf_counter()
        f()
        times.append((time.perf_counter() - t) * 1e3)
    return statistics.median(times)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--threads", type=int, required=True, help="torch.set_num_threads: the Rust kernels' thread count")
    workloads = {"policy_train_step": policy_train_step, "clip_vit_b32_3views": clip_forward}
    ap.add_argument("--only", choices=sorted(workloads), help="run this workload alone")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    # The threads torch actually takes, so the Rust side can check that both sides ran on as many.
    print(json.dumps({"torch": torch.__version__, "threads": torch.get_num_threads()}), flush=True)
    for name, f in workloads.items():
        if args.only and name != args.only:
            continue
        ms, params = f(args.runs)
        print(json.dumps({"workload": name, "torch_ms": round(ms, 3), "params": params}), flush=True)


if __name__ == "__main__":
    main()
