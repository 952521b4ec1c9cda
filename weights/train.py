"""Train X-Align-Tiny on synthesized frames (CPU, a fixed time budget).

  python3 weights/train.py --train DIR --val DIR --variant concat|all [--fuser concat|attention|sdta]
      [--minutes 50] [--steps N] --out weights/concat

Variants are the losses: `concat` = focal loss only; `all` = X-Align_all: focal, the X-FA cosine
loss and the X-SA PV losses. The fuser is separate (`--fuser`): BEVFusion's concat + conv, the
self-attention X-FF or the SDTA X-FF; by default concat for `concat` and attention for `all`. Writes OUT/model.pt,
OUT/train_log.jsonl (one line per evaluation) and OUT/eval.json.
"""
import argparse
import json
import math
import os
import pickle
import time

import numpy as np
import torch
import torch.nn.functional as F

import data as D
from model import XAlignTiny, lss

THRESHOLDS = [0.35, 0.40, 0.45, 0.50, 0.55, 0.60, 0.65]


def cache_frames(root, cache):
    """Loads (and caches) every frame of `root`."""
    if cache and os.path.exists(cache):
        with open(cache, "rb") as f:
            return pickle.load(f)
    dirs = D.frame_dirs(root)
    calib = D.load_calib(dirs[0])
    frames = [D.load_frame(d, calib) for d in dirs]
    out = {"calib": calib, "cells": D.frustum_cells(calib).astype(np.int64), "frames": frames}
    if cache:
        with open(cache, "wb") as f:
            pickle.dump(out, f, protocol=4)
    return out


def to_inputs(fr, noise=0.0, drop_camera=None, rng=None):
    x = D.normalize(fr["images"])
    if noise > 0:
        x = x + noise * rng.standard_normal(x.shape).astype(np.float32)
    if drop_camera is not None:
        x[drop_camera] = 0.0
    return (torch.from_numpy(x), torch.from_numpy(fr["pillar_feats"].astype(np.float32)),
            torch.from_numpy(fr["pillar_cell"].astype(np.int64)))


def focal_loss(logits, target, alpha=0.25, gamma=2.0):
    p = torch.sigmoid(logits)
    ce = F.binary_cross_entropy_with_logits(logits, target, reduction="none")
    pt = p * target + (1 - p) * (1 - target)
    w = alpha * target + (1 - alpha) * (1 - target)
    return (w * (1 - pt) ** gamma * ce).mean()


class IoU:
    """BEVFusion's map-segmentation metric: per class and threshold, IoU summed over frames."""

    def __init__(self):
        self.inter = np.zeros((6, len(THRESHOLDS)))
        self.union = np.zeros((6, len(THRESHOLDS)))

    def add(self, probs, gt):
        for k, t in enumerate(THRESHOLDS):
            pred = probs >= t
            g = gt > 0.5
            self.inter[:, k] += (pred & g).reshape(6, -1).sum(1)
            self.union[:, k] += (pred | g).reshape(6, -1).sum(1)

    def result(self):
        iou = self.inter / np.maximum(self.union, 1)
        best = iou.max(1)
        return {"miou": float(best.mean() * 100), "per_class": {c: float(v * 100) for c, v in zip(D.CLASSES, best)}}


def evaluate(model, ds, cells, limit=None):
    model.eval()
    m = IoU()
    with torch.no_grad():
        for fr in ds["frames"][:limit]:
            logits = model(*to_inputs(fr), cells)
            m.add(torch.sigmoid(logits)[0].numpy(), fr["gt"].astype(np.float32))
    model.train()
    return m.result()


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--train", required=True)
    ap.add_argument("--val", required=True)
    ap.add_argument("--variant", choices=["concat", "all"], default="concat",
                    help="the losses: concat = focal only; all = focal + X-FA + X-SA")
    ap.add_argument("--fuser", choices=["concat", "attention", "sdta"], default=None,
                    help="the BEV fuser (default: concat for --variant concat, attention for all)")
    ap.add_argument("--steps", type=int, default=None,
                    help="stop after this many steps (and within --minutes)")
    ap.add_argument("--minutes", type=float, default=50)
    ap.add_argument("--lr", type=float, default=2e-3)
    ap.add_argument("--out", required=True)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    os.makedirs(args.out, exist_ok=True)
    t0 = time.time()
    train = cache_frames(args.train, args.train.rstrip("/") + ".cache.pkl")
    val = cache_frames(args.val, args.val.rstrip("/") + ".cache.pkl")
    print(f"loaded {len(train['frames'])} train / {len(val['frames'])} val frames in {time.time() - t0:.0f} s", flush=True)
    cells = torch.from_numpy(train["cells"])
    fuser = args.fuser or ("attention" if args.variant == "all" else "concat")
    model = XAlignTiny(fuser)
    extras = args.variant == "all"
    opt = torch.optim.AdamW(model.parameters(), lr=args.lr, weight_decay=1e-4)
    budget = args.minutes * 60
    rng = np.random.default_rng(args.seed)
    log = open(os.path.join(args.out, "train_log.jsonl"), "w")
    start = time.time()
    step, epoch = 0, 0
    ones = None
    while time.time() - start < budget and (args.steps is None or step < args.steps):
        epoch += 1
        for i in rng.permutation(len(train["frames"])):
            elapsed = time.time() - start
            if elapsed >= budget or (args.steps is not None and step >= args.steps):
                break
            # Cosine schedule over the time budget (or the step budget, when it ends first), with a
            # short warm-up.
            frac = elapsed / budget
            if args.steps is not None:
                frac = max(frac, step / args.steps)
            lr = args.lr * min(1.0, (step + 1) / 200) * 0.5 * (1 + math.cos(math.pi * frac))
            for g in opt.param_groups:
                g["lr"] = lr
            fr = train["frames"][i]
            images, pf, pc = to_inputs(fr)
            gt = torch.from_numpy(fr["gt"].astype(np.float32))[None]
            parts = {}
            if extras:
                logits, c, l, depth, pv_logits = model(images, pf, pc, cells, train_extras=True)
                parts["focal"] = focal_loss(logits, gt)
                # X-FA: align camera and LiDAR BEV features (cosine similarity, weight 0.002).
                parts["xfa"] = 0.002 * (1 - F.cosine_similarity(c, l, dim=1).mean())
                # X-SA: PV segmentation on PV labels, and its LSS splat against BEV ground truth.
                pv = torch.from_numpy(fr["pv"].astype(np.float32))
                parts["pv"] = 0.1 * F.binary_cross_entropy_with_logits(pv_logits, pv)
                if ones is None:
                    ones = torch.ones(depth.shape[0], 1, *depth.shape[2:])
                splat = lss(depth, torch.sigmoid(pv_logits), cells, model.nx, model.ny)
                occ = lss(depth, ones, cells, model.nx, model.ny)
                mask = (occ > 1e-2).float()
                prob = (splat / occ.clamp_min(1e-2)).clamp(1e-4, 1 - 1e-4)
                target = F.avg_pool2d(gt, 2)
                bce = F.binary_cross_entropy(prob, target, reduction="none") * mask
                parts["pv2bev"] = 0.1 * bce.sum() / (mask.sum() * 6 + 1)
            else:
                logits = model(images, pf, pc, cells)
                parts["focal"] = focal_loss(logits, gt)
            loss = sum(parts.values())
            opt.zero_grad()
            loss.backward()
            opt.step()
            step += 1
            if step % 50 == 0:
                print(f"step {step} epoch {epoch} {elapsed / 60:.1f} min lr {lr:.2e} " +
                      " ".join(f"{k} {v.item():.4f}" for k, v in parts.items()), flush=True)
            if step % 500 == 0:
                r = evaluate(model, val, cells, limit=30)
                r.update(step=step, epoch=epoch, minutes=(time.time() - start) / 60)
                log.write(json.dumps(r) + "\n")
                log.flush()
                print("eval", json.dumps(r), flush=True)
    r = evaluate(model, val, cells)
    r.update(step=step, epoch=epoch, minutes=(time.time() - start) / 60, variant=args.variant, frames=len(train["frames"]))
    log.write(json.dumps(r) + "\n")
    log.close()
    with open(os.path.join(args.out, "eval.json"), "w") as f:
        json.dump(r, f, indent=2)
    torch.save({"variant": args.variant, "fuser": fuser, "state": model.state_dict()},
               os.path.join(args.out, "model.pt"))
    print("final", json.dumps(r), flush=True)


if __name__ == "__main__":
    main()
