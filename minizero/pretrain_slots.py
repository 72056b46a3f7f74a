"""Pretraining and scoring the slot models of slots.py (paper §4.1, appendices A and B).

`pretrain` trains SLATE or DINOSAUR on random-policy frames from envs.py's collector (a CSV log of losses and
held-out FG-ARI / mBO, atomic checkpoints with the config); `evaluate` scores a checkpoint on held-out frames
(FG-ARI, mBO, slot-order consistency with and without pre-initialisation) and draws its attention maps
(paper Fig. 3/4).

Run:
    python minizero/pretrain_slots.py pretrain --env ObjectReaching --model slate --minutes 45
    python minizero/pretrain_slots.py evaluate --checkpoint data/slots/ObjectReaching_slate.pt
"""
from __future__ import annotations

import csv
import io
import json
import math
import os
import time
from dataclasses import asdict, dataclass
from typing import Literal

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from minizero.common import atomic_savez, atomic_write_text, configure_cpu, pick_device
from minizero.slots import (DEFAULT_SLOTS, DINOSAUR, SLATE, DinosaurConfig, SlateConfig, SlotsExtractor,
                            best_overlaps, fg_ari, grid_masks, load_checkpoint, save_checkpoint, slot_consistency,
                            to_image)


@dataclass
class PretrainArgs:
    """Pretrain a slot model on random-policy frames (paper §4.1). Defaults are the CPU preset (see README)."""
    env: str = "ObjectReaching"
    """environment name for minizero.envs.make_env"""
    model: Literal["slate", "dinosaur"] = "slate"
    """which slot model"""
    frames: int = 20000
    """random-policy frames to collect (paper: 1M for SLATE, 300k for DINOSAUR)"""
    seed: int = 0
    """seed for collection and training"""
    num_slots: int = 0
    """K; 0 = the env's default (objects + robot + background)"""
    vocab_size: int = 128
    """SLATE dVAE vocabulary (paper 4096)"""
    encoder: str = "tokens"
    """SLATE Slot Attention input: 'tokens' or 'cnn' (see SlateConfig.encoder)"""
    slot_init: str = "sampled"
    """fresh slots: 'sampled' (paper) or 'learned' (BO-QSA: K learned starting slots; see slots.SlotAttention)"""
    backbone: str = "patch_ae"
    """DINOSAUR backbone: 'patch_ae', 'pixels' or 'vit' (see DinosaurConfig.backbone)"""
    backbone_weights: str = ""
    """DINOSAUR backbone 'vit': a local DINO / DINOv2 weights file (minizero/vit.py says where to get one)"""
    vit_image_size: int = 224
    """DINOSAUR backbone 'vit': the side frames are resized to for the ViT (paper: 224)"""
    patch_size: int = 2
    """DINOSAUR backbone 'pixels': patch side"""
    init_from: str = ""
    """warm start: copy every weight whose name and shape match from this checkpoint (e.g. a 'tokens' run's
    dVAE and decoder into a 'cnn' run); the step count starts at 0"""
    slot_dim: int = 64
    """D (paper 192 SLATE / 64 DINOSAUR)"""
    steps: int = 30000
    """maximum training steps"""
    minutes: float = 45.0
    """stop after this much wall time (0 = no limit)"""
    batch_size: int = 32
    """batch size (paper 32 SLATE); with seq_len > 1, sequences per batch"""
    seq_len: int = 1
    """frames per training sample: 1 = single images (paper); T > 1 = T consecutive frames of one episode, each
    frame's Slot Attention starting from the previous frame's slots (as SAVi and STEVE train, and as the agent's
    extractor runs), the loss averaged over the T frames"""
    lr_dvae: float = 3e-4
    """dVAE learning rate (paper 3e-4)"""
    lr_encoder: float = 1e-4
    """Slot Attention side learning rate (paper 1e-4; DINOSAUR peak 4e-4)"""
    lr_decoder: float = 3e-4
    """transformer / MLP decoder learning rate (paper 3e-4)"""
    warmup_steps: int = 2000
    """linear LR warm-up for encoder and decoder (paper 30k; shortened for a CPU budget)"""
    tau_steps: int = 5000
    """Gumbel temperature cosine 1.0 -> 0.1 over this many steps (paper 30k)"""
    half_life: int = 250000
    """exponential LR decay half-life (paper 250k)"""
    clip: float = 0.05
    """gradient clipping, inf-norm (paper 0.05)"""
    ae_steps: int = 3000
    """DINOSAUR with backbone patch_ae: steps to pretrain the stand-in backbone first"""
    out: str = ""
    """checkpoint path; '' = data/slots/<env>_<model>.pt (a CSV log goes next to it, and <name>_best.pt: the state
    with the highest held-out mBO so far among those whose slots are not all alike, since a run's masks can get worse
    while its loss still falls)"""
    frames_path: str = ""
    """npz of frames to reuse; '' = data/frames/<env>[-<scene>][_drcubes|_drfinger|_dr][_drscene]_<frames>_s<seed>.npz
    (collected if missing; <scene> is envs.SCENES')"""
    randomize_colors: Literal["none", "cubes", "cubes+finger", "all"] = "none"
    """ObjectReaching: collect the frames with domain-randomised colours: of the cubes, the cubes and the finger,
    or all (cubes, finger, floor; envs.ObjectReachingEnv), so that the blue cube (and the finger) is not the same in
    every frame"""
    randomize_scene: bool = False
    """BlockLifting: collect the frames with the cube placed anywhere in view and the arm started in varied poses,
    10 frames per episode (envs.BlockLiftingEnv), so that the scene is not nearly the same in every frame"""
    eval_every: int = 1000
    """steps between held-out FG-ARI evaluations and checkpoints"""
    device: str = "auto"
    """'auto' picks CUDA when present"""
    threads: int = 0
    """torch CPU threads; 0 = torch default (1 is faster on a CPU shared with other jobs)"""
    resume: str = ""
    """checkpoint to continue from (weights and step count; Adam restarts); the CSV log is appended to"""


def load_frames(env: str, frames: int, seed: int, path: str = "", randomize_colors: str = "none",
                need_state: bool = False, randomize_scene: bool = False) -> dict:
    """Random-policy frames from minizero.envs (cached as npz under data/frames/, which git ignores); need_state:
    a default-path cache without the objects' states (written before they were recorded) is collected again."""
    from minizero.envs import SCENES
    tag = {"none": "", "cubes": "_drcubes", "cubes+finger": "_drfinger", "all": "_dr"}[randomize_colors]
    tag += "_drscene" if randomize_scene else ""
    scene = f"-{SCENES[env]}" if env in SCENES else ""
    given = bool(path)
    path = path or os.path.join("data", "frames", f"{env}{scene}{tag}_{frames}_s{seed}.npz")
    if os.path.isfile(path):
        data = dict(np.load(path))
        if given or not need_state or "state" in data:
            return data
    from minizero.envs import collect_frames
    print(f"collecting {frames} random-policy frames of {env} (seed {seed}) -> {path}")
    data = collect_frames(env, frames, seed=seed, randomize_colors=randomize_colors, randomize_scene=randomize_scene)
    atomic_savez(path, data)
    return data


def window_starts(episode: torch.Tensor, T: int) -> torch.Tensor:
    """Indices i where frames i .. i+T-1 all belong to one episode (frames of an episode are consecutive)."""
    return torch.nonzero(episode[:len(episode) - T + 1] == episode[T - 1:]).flatten()


def build_model(args: PretrainArgs, image_size: int) -> nn.Module:
    k = args.num_slots or DEFAULT_SLOTS.get(args.env, 6)
    if args.model == "slate":
        return SLATE(SlateConfig(image_size=image_size, vocab_size=args.vocab_size, num_slots=k, slot_dim=args.slot_dim,
                                 encoder=args.encoder, slot_init=args.slot_init))
    return DINOSAUR(DinosaurConfig(image_size=image_size, num_slots=k, slot_dim=args.slot_dim, backbone=args.backbone,
                                   backbone_weights=args.backbone_weights, vit_image_size=args.vit_image_size,
                                   patch_size=args.patch_size, slot_init=args.slot_init))


def cosine(step: int, total: int, start: float, end: float) -> float:
    return end + 0.5 * (start - end) * (1 + math.cos(math.pi * min(step / max(total, 1), 1.0)))


@torch.no_grad()
@torch.no_grad()
def tokens_used(model: SLATE, frames: np.ndarray, batch: int = 256) -> int:
    """How many of SLATE's dVAE tokens the frames' patches take (argmax): a codebook that has collapsed to a few
    tokens cannot tell small objects apart, and the transformer decoder's targets then do not show them."""
    device = next(model.parameters()).device
    seen = torch.zeros(model.cfg.vocab_size, dtype=torch.bool)
    for i in range(0, len(frames), batch):
        seen[model.dvae.encoder(to_image(frames[i:i + batch]).to(device)).argmax(1).unique().cpu()] = True
    return int(seen.sum())


def discovery_metrics(model: nn.Module, frames: np.ndarray, masks: np.ndarray, batch: int = 64) -> dict:
    """FG-ARI and mBO of the slot masks against ground-truth masks on the given frames, distinct slots per image, and
    per object id the mean best IoU over the frames it is in ("best_iou_by_id"; id 1 is the robot, e.g.
    ObjectReaching's finger: FG-ARI ignores the background, so a robot merged into the background slot still scores
    as one object). With one distinct slot (all K masks alike) the argmax masks, and so FG-ARI and IoU, are decided
    by rounding-level differences between identical slots, and can score well while the slots tell nothing apart."""
    was_training = model.training
    model.eval()
    device = next(model.parameters()).device
    aris, mbos, ious, distinct = [], [], {}, []
    for i in range(0, len(frames), batch):
        image = to_image(frames[i:i + batch]).to(device)
        pred = grid_masks(model.encode(image)[1], image.shape[-1]).cpu()
        true = torch.as_tensor(masks[i:i + batch])
        aris.append(fg_ari(true, pred))
        distinct.append(distinct_slots(pred) * len(true))
        best, present = best_overlaps(true, pred)                          # mBO of this batch, and per object id
        mbos.append(float(best[present].mean()) * len(true) if present.any() else float("nan"))
        for c in range(best.shape[1]):
            ious.setdefault(c + 1, []).extend(best[present[:, c], c].tolist())
    model.train(was_training)
    ari = torch.cat(aris)
    return {"fg_ari": float(ari[~ari.isnan()].mean()), "mbo": sum(mbos) / len(frames),
            "distinct_slots": sum(distinct) / len(frames),
            "best_iou_by_id": {c: round(float(np.mean(v)), 4) for c, v in sorted(ious.items()) if v}}


# Which object is in which slot, by what it is (ObjectReaching): the moving finger, a fixed finger, or a cube's colour.
def object_names(frame: np.ndarray, mask: np.ndarray) -> dict[int, str]:
    """Object id -> 'finger' (id 1, the moving finger), 'fixed finger' (6, 7) or, for a cube, the name of the COLORS
    entry nearest to the mean colour under its mask."""
    from minizero.envs import COLORS, SEG_FINGER, SEG_FIXED
    names = np.array(list(COLORS))
    ref = np.array(list(COLORS.values()))
    ref = ref / np.linalg.norm(ref, axis=1, keepdims=True)
    out = {}
    for i in np.unique(mask):
        if i == SEG_FINGER:
            out[int(i)] = "finger"
        elif i in SEG_FIXED.values():
            out[int(i)] = "fixed finger"
        elif i > 1:
            rgb = frame[mask == i].astype(float).mean(0)
            out[int(i)] = str(names[np.argmax(ref @ (rgb / (np.linalg.norm(rgb) + 1e-8)))])
    return out


@torch.no_grad()
def slot_owners(model, frames: np.ndarray, batch: int = 64) -> np.ndarray:
    """Each pixel's argmax slot (its hard mask) under a slot model: int [N, H, W]."""
    model.eval()
    return np.concatenate([grid_masks(model.encode(to_image(frames[i:i + batch]))[1], frames.shape[1]).argmax(1)
                           .numpy() for i in range(0, len(frames), batch)])


def iou_by_name(owners: np.ndarray, frames: np.ndarray, masks: np.ndarray) -> dict[str, tuple[float, int]]:
    """Mean best IoU and count per object name (finger, fixed finger, blue, ...) of the slots' hard masks `owners`."""
    best, present = best_overlaps(torch.as_tensor(masks), torch.as_tensor(owners))
    found: dict[str, list[float]] = {}
    for j in range(len(frames)):
        for obj, name in object_names(frames[j], masks[j]).items():
            if present[j, obj - 1]:
                found.setdefault(name, []).append(float(best[j, obj - 1]))
    return {name: (float(np.mean(v)), len(v)) for name, v in sorted(found.items())}


def background_shares(owners: np.ndarray, frames: np.ndarray, masks: np.ndarray) -> dict[str, float]:
    """Fraction of each part's pixels (stage, moving finger, fixed fingers, cubes) whose slot in `owners` is the
    frame's background slot: the one owning most of its stage pixels."""
    from minizero.envs import SEG_FINGER, SEG_FIXED
    slots = int(owners.max()) + 1
    stage_counts = np.stack([np.bincount(o[m == 0], minlength=slots) for o, m in zip(owners, masks)])
    in_background = owners == stage_counts.argmax(1)[:, None, None]                   # [N, H, W]
    fixed = np.isin(masks, list(SEG_FIXED.values()))
    parts = {"stage": masks == 0, "finger": masks == SEG_FINGER, "fixed fingers": fixed,
             "cubes": (masks >= 2) & ~fixed}
    return {k: float(in_background[sel].mean()) for k, sel in parts.items()}


def lr_of(opt, name: str) -> float:
    return next(g["lr"] for g in opt.param_groups if g["name"] == name)


def warm_start(model: nn.Module, path: str) -> int:
    """Copy every tensor whose name and shape match from a checkpoint of the same model family; returns how many."""
    source = load_checkpoint(path, expect="slate" if isinstance(model, SLATE) else "dinosaur")[0].state_dict()
    own = model.state_dict()
    copied = {k: v for k, v in source.items() if k in own and own[k].shape == v.shape}
    model.load_state_dict(copied, strict=False)
    return len(copied)


def pretrain(args: PretrainArgs) -> str:
    from tqdm import tqdm
    torch.manual_seed(args.seed)
    configure_cpu(args.threads)
    device = pick_device(args.device)
    data = load_frames(args.env, args.frames, args.seed, args.frames_path, args.randomize_colors,
                       randomize_scene=args.randomize_scene)
    episodes = data["episode"]
    val = episodes >= np.quantile(episodes, 0.95)                              # last 5% of episodes held out
    train_frames = torch.as_tensor(data["frames"][~val])
    train_episode = torch.as_tensor(data["episode"][~val])
    if args.seq_len < 1:
        raise ValueError(f"seq_len must be >= 1, got {args.seq_len}")
    T = args.seq_len
    starts = window_starts(train_episode, T)
    val_frames, val_masks = data["frames"][val][:512], data["masks"][val][:512]
    first, offset = 1, 0.0
    if args.resume:                                                            # continue a run: weights + step count
        model, old_meta = load_checkpoint(args.resume, expect=args.model, device=args.device)
        first, offset = old_meta.get("steps", 0) + 1, old_meta.get("seconds", 0)
        model.backbone.requires_grad_(False) if isinstance(model, DINOSAUR) else None
    else:
        model = build_model(args, int(train_frames.shape[1])).to(device)
    if args.init_from:
        print(f"warm start from {args.init_from}: copied {warm_start(model, args.init_from)} tensors")
    out = args.out or os.path.join("data", "slots", f"{args.env}_{args.model}.pt")
    log_path = out.removesuffix(".pt") + ".csv"
    os.makedirs(os.path.dirname(out) or ".", exist_ok=True)
    best_path = out.removesuffix(".pt") + "_best.pt"
    best_mbo = load_checkpoint(best_path)[1].get("val_mbo", -1.0) if args.resume and os.path.isfile(best_path) else -1.0
    start = time.time()
    gen = torch.Generator().manual_seed(args.seed + first - 1)                # a resumed run draws new batches
    batch = lambda: to_image(train_frames[torch.randint(len(train_frames), (args.batch_size,), generator=gen)]).to(device)

    def sequence_loss():                                                       # T frames, slots carried over
        idx = starts[torch.randint(len(starts), (args.batch_size,), generator=gen)]
        slots, outs = None, []
        for t in range(T):
            outs.append(model(to_image(train_frames[idx + t]).to(device), tau=tau, slots=slots))
            slots = outs[-1]["slots"]
        return {k: sum(o[k] for o in outs) / T for k in ("loss", "mse", "ce") if k in outs[0]}

    if isinstance(model, DINOSAUR) and model.cfg.backbone == "patch_ae" and not args.resume:     # stage 1: the stand-in backbone
        ae = model.backbone.requires_grad_(True).train()
        opt = torch.optim.Adam(ae.parameters(), lr=1e-3)
        for _ in tqdm(range(args.ae_steps), desc="patch autoencoder (not DINO)"):
            x = batch()
            loss = F.mse_loss(ae.decoder(ae.encoder(x)), x)
            opt.zero_grad(); loss.backward(); opt.step()
        ae.requires_grad_(False).eval()

    groups = {"dvae": [], "encoder": [], "decoder": []}
    for name, p in model.named_parameters():
        if p.requires_grad:
            key = "dvae" if name.startswith("dvae") else "encoder" if name.startswith(("slot_attention", "input_mlp", "cnn", "pixel_encoder", "input_pos")) else "decoder"
            groups[key].append(p)
    base = {"dvae": args.lr_dvae, "encoder": args.lr_encoder, "decoder": args.lr_decoder}
    opt = torch.optim.Adam([{"params": v, "lr": base[k], "name": k} for k, v in groups.items() if v])
    from minizero.envs import SCENES
    meta = {"env": args.env, "scene": SCENES.get(args.env, ""), "args": asdict(args),
            "dataset_frames": int(len(train_frames)), "steps": 0}
    fields = ["step", "seconds", "loss", "mse", "ce", "tau", "lr_encoder", "val_fg_ari", "val_mbo", "val_robot_iou",
              "val_distinct_slots"]
    if not (args.resume and os.path.isfile(log_path)):
        with open(log_path, "w", newline="") as f:
            csv.writer(f).writerow(fields)
    else:                                                                      # a log of an older layout: add the new columns, empty
        with open(log_path, newline="") as f:
            old_rows = list(csv.DictReader(f))
        if old_rows and list(old_rows[0]) != fields:
            text = io.StringIO()
            writer = csv.DictWriter(text, fields, extrasaction="ignore", restval="")
            writer.writeheader()
            writer.writerows(old_rows)
            atomic_write_text(text.getvalue(), log_path)
    model.train()
    bar = tqdm(range(first, args.steps + 1), desc=f"{args.model} {args.env}")
    for step in bar:
        tau = cosine(step, args.tau_steps, 1.0, 0.1)
        decay = 0.5 ** (step / args.half_life)
        for g in opt.param_groups:
            warm = 1.0 if g["name"] == "dvae" else min(1.0, step / max(args.warmup_steps, 1))
            g["lr"] = base[g["name"]] * warm * decay
        out_ = model(batch(), tau=tau) if T == 1 else sequence_loss()
        opt.zero_grad()
        out_["loss"].backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), args.clip, norm_type="inf")
        opt.step()
        elapsed = time.time() - start
        done = step == args.steps or (args.minutes > 0 and elapsed > 60 * args.minutes)
        if step % 50 == 0 or done or step % args.eval_every == 0:
            row = {"step": step, "seconds": round(offset + elapsed, 1), "loss": out_["loss"].item(), "mse": out_["mse"].item(),
                   "ce": float(out_.get("ce", torch.zeros(())).item()), "tau": round(tau, 4), "lr_encoder": lr_of(opt, "encoder"),
                   "val_fg_ari": "", "val_mbo": "", "val_robot_iou": "", "val_distinct_slots": ""}
            if step % args.eval_every == 0 or done:
                metrics = discovery_metrics(model, val_frames, val_masks)
                row["val_fg_ari"], row["val_mbo"] = round(metrics["fg_ari"], 4), round(metrics["mbo"], 4)
                row["val_robot_iou"] = metrics["best_iou_by_id"].get(1, "")
                row["val_distinct_slots"] = round(metrics["distinct_slots"], 3)
                meta.update(steps=step, seconds=round(offset + elapsed), **{f"val_{k}": v for k, v in metrics.items()})
                save_checkpoint(out, model, meta)
                if metrics["mbo"] > best_mbo and metrics["distinct_slots"] >= 1.5:       # not all slots alike
                    best_mbo = metrics["mbo"]
                    save_checkpoint(best_path, model, meta)
                bar.set_postfix(loss=f"{row['loss']:.1f}", fg_ari=row["val_fg_ari"])
            with open(log_path, "a", newline="") as f:
                csv.writer(f).writerow([row[k] for k in fields])
        if done:
            break
    print(f"saved {out} after {meta['steps']} steps, {meta.get('seconds', 0)} s; held-out FG-ARI {meta.get('val_fg_ari')}; "
          f"best held-out mBO {best_mbo:.4f} in {best_path}")
    return out


@dataclass
class EvaluateArgs:
    """Object-discovery metrics of a checkpoint on held-out random-policy frames, plus an attention-map figure."""
    checkpoint: str
    """checkpoint written by `pretrain`"""
    frames: int = 2000
    """held-out frames to collect (a seed never used for training)"""
    seed: int = 12345
    """held-out collection seed"""
    frames_path: str = ""
    """npz of held-out frames to reuse; '' = data/frames/<env>_<frames>_s<seed>.npz (collected if missing)"""
    episodes: int = 8
    """episodes (from the held-out frames) for slot-order consistency"""
    figure: str = ""
    """PNG path for the attention maps; '' = next to the checkpoint"""
    device: str = "auto"
    """'auto' picks CUDA when present"""


def consistency(extractor: SlotsExtractor, frames: np.ndarray, masks: np.ndarray, episode: np.ndarray,
                episodes: int, preinit: bool) -> float:
    """Fraction of steps in which each object keeps its first slot, with pre-initialisation or fresh slots."""
    extractor = SlotsExtractor(extractor.model, str(extractor.device), preinit=preinit)
    same = total = 0
    for e in np.unique(episode)[:episodes]:
        idx = np.flatnonzero(episode == e)
        extractor.reset()
        seq = [extractor.step(frames[t:t + 1], return_masks=True)[1][0].cpu() for t in idx]
        s, n = slot_consistency(torch.stack(seq), torch.as_tensor(masks[idx]))
        same, total = same + s, total + n
    return same / max(total, 1)


def distinct_slots(masks: torch.Tensor, same: float = 0.95) -> float:
    """Mean number of distinct slots per image, masks [B, K, ...] (each slot's soft mask): slot k counts unless an
    earlier slot's mask has cosine similarity above `same` with its own (duplicates split one region between them,
    e.g. the background, and leave fewer slots for the objects)."""
    m = F.normalize(masks.flatten(2), dim=-1)
    cos = (m @ m.transpose(1, 2)).tril(-1)                                     # [B, K, K], earlier slots only
    return float((cos.max(dim=2).values <= same).float().sum(1).mean())


def carried_slots(extractor: SlotsExtractor, frames: np.ndarray, episode: np.ndarray) -> np.ndarray:
    """The agent's view of every frame: slots [N, K, D], each episode's slots carried from step to step."""
    out = []
    for e in np.unique(episode):
        extractor.reset()
        out += [extractor.step(frames[t:t + 1])[0].cpu().numpy() for t in np.flatnonzero(episode == e)]
    return np.stack(out)


def linear_probe(x: np.ndarray, y: np.ndarray, train: np.ndarray, ridge=(1e-4, 1e-3, 1e-2, 1e-1, 1.0, 10.0)) -> np.ndarray:
    """Ridge regression from features x [N, F] to targets y [N, T], fitted on the rows where train [N] holds (its
    penalty chosen on the last fifth of them), refitted on all of them; returns the predictions for every row."""
    mu, sd = x[train].mean(0), x[train].std(0) + 1e-6
    z = np.c_[(x - mu) / sd, np.ones(len(x))]
    fit_rows = np.flatnonzero(train)

    def solve(rows, lam):
        a = z[rows].T @ z[rows] + lam * len(rows) * np.eye(z.shape[1])
        return np.linalg.solve(a, z[rows].T @ y[rows])

    cut = int(0.8 * len(fit_rows))
    err = [np.abs(z[fit_rows[cut:]] @ solve(fit_rows[:cut], lam) - y[fit_rows[cut:]]).mean() for lam in ridge]
    return z @ solve(fit_rows, ridge[int(np.argmin(err))])


def probe_points(state: np.ndarray, size: int) -> dict[str, np.ndarray]:
    """ObjectReaching: the moving finger's tip and the target (blue) cube's centre in the image, [N, 2] pixels
    (column, row) each, from the object states that collect_frames records."""
    from minizero.envs import COLORS, TARGET_COLOR, camera_pixels
    target = np.abs(state[:, 1:, 5:8] - np.asarray(COLORS[TARGET_COLOR])).sum(-1).argmin(1)  # the blue cube's row
    points = {"fingertip": state[:, 0, 2:5], "target": state[np.arange(len(state)), 1 + target, 2:5]}  # in dm
    return {name: camera_pixels(pos / 10.0, size) for name, pos in points.items()}


def position_probes(extractor: SlotsExtractor, frames: np.ndarray, state: np.ndarray, episode: np.ndarray) -> dict:
    """How well a linear map of the agent's slots (carried through each episode) finds the moving finger's tip and
    the target (blue) cube in the image: mean distance in pixels on the last quarter of the episodes, fitted on the
    rest; beside each, the distance of always guessing the mean position."""
    n = len(frames)
    x = carried_slots(extractor, frames, episode).reshape(n, -1)
    train = episode < np.quantile(np.unique(episode), 0.75)
    out = {}
    for name, px in probe_points(state, frames.shape[1]).items():
        pred = linear_probe(x, px, train)
        dist = lambda p: float(np.linalg.norm(p - px[~train], axis=1).mean())
        out[f"{name}_px"], out[f"{name}_px_mean_guess"] = round(dist(pred[~train]), 3), round(dist(px[train].mean(0)), 3)
    return out


def attention_figure(path: str, frames: np.ndarray, masks: torch.Tensor, title: str = "") -> None:
    """Paper Fig. 3/4 style: each row an observation, then each slot's mask over the image."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    n, K = masks.shape[:2]
    fig, axes = plt.subplots(n, K + 1, figsize=(1.4 * (K + 1), 1.4 * n), squeeze=False)
    for i in range(n):
        axes[i, 0].imshow(frames[i])
        for k in range(K):
            m = masks[i, k, ..., None].numpy()
            axes[i, k + 1].imshow((frames[i] * m + 255 * (1 - m)).astype(np.uint8))   # what slot k keeps; rest white
            if i == 0:
                axes[i, k + 1].set_title(f"slot {k}", fontsize=8)
    axes[0, 0].set_title("image", fontsize=8)
    for ax in axes.flat:
        ax.axis("off")
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def evaluate(args: EvaluateArgs) -> dict:
    torch.manual_seed(args.seed)                                               # fixed slot samples: repeatable numbers
    model, meta = load_checkpoint(args.checkpoint, device=args.device)
    env = meta.get("env", "ObjectReaching")
    data = load_frames(env, args.frames, args.seed, args.frames_path, need_state=env == "ObjectReaching")
    metrics = discovery_metrics(model, data["frames"], data["masks"])
    if env == "ObjectReaching":                                                # what the agent needs, by object
        owners = slot_owners(model, data["frames"])
        metrics["best_iou_by_name"] = {k: round(v, 4) for k, (v, _) in iou_by_name(owners, data["frames"],
                                                                                  data["masks"]).items()}
        metrics["background_share"] = {k: round(v, 4) for k, v in background_shares(owners, data["frames"],
                                                                                    data["masks"]).items()}
    if isinstance(model, SLATE):
        metrics["tokens_used"] = tokens_used(model, data["frames"])
    extractor = SlotsExtractor(model, args.device)
    if "state" in data:                                                        # ObjectReaching: the fingertip
        metrics.update(position_probes(extractor, data["frames"], data["state"], data["episode"]))
    for preinit in (True, False):
        key = "consistency_preinit" if preinit else "consistency_fresh"
        metrics[key] = consistency(extractor, data["frames"], data["masks"], data["episode"], args.episodes, preinit)
    extractor.reset()
    pick = np.linspace(0, len(data["frames"]) - 1, 4).astype(int)
    _, masks = extractor.step(data["frames"][pick], return_masks=True)
    figure = args.figure or args.checkpoint.removesuffix(".pt") + "_attention.png"
    attention_figure(figure, data["frames"][pick], masks.cpu(), f"{env} {os.path.basename(args.checkpoint)}: "
                     f"FG-ARI {metrics['fg_ari']:.3f}")
    print("| checkpoint | held-out frames | FG-ARI | mBO | consistency (pre-init) | consistency (fresh) |")
    print(f"| {args.checkpoint} | {len(data['frames'])} | {metrics['fg_ari']:.3f} | {metrics['mbo']:.3f} | "
          f"{metrics['consistency_preinit']:.3f} | {metrics['consistency_fresh']:.3f} |")
    print(f"distinct slots per image (the rest duplicate one of them): {metrics['distinct_slots']:.2f} of "
          f"{model.cfg.num_slots}")
    if "tokens_used" in metrics:
        print(f"dVAE tokens the held-out frames take: {metrics['tokens_used']} of {model.cfg.vocab_size}")
    print("best IoU per object id (1 = the robot):", metrics["best_iou_by_id"])
    if "best_iou_by_name" in metrics:
        print("best IoU by object (the blue cube is the target):", metrics["best_iou_by_name"])
        print("share of each part's pixels in the background's slot:", metrics["background_share"])
    for name in ("fingertip", "target"):
        if f"{name}_px" in metrics:
            print(f"{name} from a linear probe of the slots: {metrics[name + '_px']:.2f} px off "
                  f"(the mean position: {metrics[name + '_px_mean_guess']:.2f} px)")
    print(f"figure: {figure}")
    metrics.update(checkpoint=args.checkpoint, env=env, heldout_frames=len(data["frames"]), heldout_seed=args.seed,
                   train_steps=meta.get("steps"), train_seconds=meta.get("seconds"), train_frames=meta.get("dataset_frames"))
    atomic_write_text(json.dumps(metrics, indent=1), args.checkpoint.removesuffix(".pt") + "_metrics.json")
    return metrics


def main(argv: list[str] | None = None):
    import tyro
    cli = tyro.extras.subcommand_cli_from_dict({"pretrain": PretrainArgs, "evaluate": EvaluateArgs}, args=argv)
    pretrain(cli) if isinstance(cli, PretrainArgs) else evaluate(cli)


if __name__ == "__main__":
    main()
