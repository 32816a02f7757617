"""Training of the robot autoencoder and UniContactNet (docs/learning.md).

Checkpoint (torch.save dict, written to a temporary file then renamed): ae / net state
dicts, their configs, the optimizer, step, the AE statistics, validation history. The
bundled weights file is the same dict without the optimizer. `train(..., resume=True)`
continues from the checkpoint at `out` (the AE is not retrained).
Batches (augmentation keeps a small set useful): a random 512-point subset of the cloud
that keeps the contacts, a random rotation of the object with
its wrench (the robot tokens are in the palm frame, so the label is unchanged), the
contacts in random order (the region set order), and, for grasp-set examples, half the
time new forces drawn in the same friction cones (a new wrench the same contacts
produce); a pipeline example keeps its task's wrench (pipeline_examples.py). With both
sources present, `pipeline_fraction` of every batch is pipeline examples (the smaller set
is not drowned by the larger one); validation reports each source.
"""

from __future__ import annotations

import os
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from scipy.spatial.transform import Rotation

from unicontact_perception.wrench import net_wrench

from .dataset import load_dataset
from .grasps import GraspConfig, sample_forces
from .model import UniContactNet, pad_tokens
from .robot_features import SCALE, PointCloudAE, robot_tokens, train_autoencoder


@dataclass
class TrainConfig:
    steps: int = 4000
    batch: int = 16
    lr: float = 1e-3
    dim: int = 64
    points: int = 512              # points per example (random subset, contacts kept)
    use_regions: bool = True
    seed: int = 0
    device: str = "cpu"
    val_objects: float = 0.08      # fraction of objects held out for validation
    ae_steps: int = 800
    ae_clouds_per_hand: int = 300
    max_minutes: float | None = None
    checkpoint_every: int = 250
    pipeline_fraction: float = 0.5  # share of each batch from pipeline examples (if any)
    pair_features: bool = True     # the selection sees pair features of the chosen points
    threads: int | None = None
    ae_from: str | None = None     # take the autoencoder from this checkpoint (no AE training)


class Batches:
    """Examples of a loaded dataset as model inputs, with per-object cached geometry."""

    def __init__(self, data: dict, tokens: dict[str, torch.Tensor], examples: np.ndarray,
                 points: int = 512):
        self.d, self.tokens, self.examples, self.points = data, tokens, examples, points
        self.cfg = GraspConfig()

    def make(self, idx: np.ndarray, rng: np.random.Generator, augment: bool, model):
        d = self.d
        xyz, nrm, lab, wr, toks, regs, tgts, masks, objs = [], [], [], [], [], [], [], [], []
        kmax = int(d["K"][idx].max())
        for e in idx:
            o, K = int(d["object"][e]), int(d["K"][e])
            p, n = d["points"][o].astype(np.float64), d["normals"][o].astype(np.float64)
            labels = d["labels"][o].astype(np.int64)
            cidx = d["contact_index"][e][:K].astype(np.int64)
            forces = d["forces"][e][:K].astype(np.float64)
            w = d["wrench"][e].astype(np.float64)
            # a random subset of the cloud that keeps the contacts (fixed for validation)
            sub = np.random.default_rng(int(e)) if not augment else rng
            rest = np.setdiff1d(np.arange(len(p)), cidx)
            keep = np.concatenate([cidx, sub.choice(rest, self.points - K, replace=False)])
            keep = keep[sub.permutation(len(keep))]
            where = np.empty(len(p), np.int64)
            where[keep] = np.arange(len(keep))
            p, n, labels, cidx = p[keep], n[keep], labels[keep], where[cidx]
            if augment:
                order = rng.permutation(K)
                cidx, forces = cidx[order], forces[order]
                if rng.random() < 0.5 and not d["pipeline"][e]:  # a task's wrench stays
                    forces = sample_forces(n[cidx], self.cfg, rng)
                    w = net_wrench(p[cidx], forces)
                R = Rotation.random(random_state=rng).as_matrix()
                p, n, w = p @ R.T, n @ R.T, np.concatenate([R @ w[:3], R @ w[3:]])
            regions = labels[cidx]
            xyz.append(SCALE * p)
            nrm.append(n)
            lab.append(labels)
            wr.append(w)
            toks.append(self.tokens[str(d["hand"][e])])
            regs.append(np.pad(regions, (0, kmax - K), constant_values=-1))
            tgts.append(np.pad(cidx, (0, kmax - K), constant_values=-1))
            masks.append(np.isin(labels, regions))
            objs.append(o)
        f = lambda a: torch.as_tensor(np.stack(a), dtype=torch.float32)  # noqa: E731
        i = lambda a: torch.as_tensor(np.stack(a), dtype=torch.long)  # noqa: E731
        xyz_t = f(xyz)
        tok, tok_mask = pad_tokens(toks)
        return dict(xyz=xyz_t, normals=f(nrm), wrench=f(wr), set_mask=torch.as_tensor(
            np.stack(masks)), robot_tokens=tok, token_mask=tok_mask), \
            dict(labels=i(lab), regions_seq=i(regs), targets=i(tgts))


def _save(path: Path, state: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + f".tmp{os.getpid()}")
    torch.save(state, tmp)
    os.replace(tmp, path)


def split_examples(data: dict, val_fraction: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Train / validation example indices, split by object (no object in both)."""
    num_objects = len(data["points"])
    rng = np.random.default_rng(seed)
    val_objs = rng.permutation(num_objects)[:max(1, int(round(val_fraction * num_objects)))]
    is_val = np.isin(data["object"], val_objs)
    return np.flatnonzero(~is_val), np.flatnonzero(is_val)


def hand_tokens(ae: PointCloudAE, hands) -> dict[str, torch.Tensor]:
    from ..robots import load_robot

    return {h: robot_tokens(ae, load_robot(h)) for h in hands}


@torch.no_grad()
def validate(model, batches: Batches, idx: np.ndarray, batch: int = 32) -> dict:
    """Mean loss and hit rate (greedy pick within 1 cm of the true contact, teacher forced
    on earlier steps) on validation examples (no augmentation, fixed)."""
    model.eval()
    losses, hits, n = [], 0, 0
    rng = np.random.default_rng(0)
    for s in range(0, len(idx), batch):
        inp, tgt = batches.make(idx[s:s + batch], rng, False, model)
        h = model.encode(**inp)
        losses.append(float(model.loss(h, inp["xyz"], normals=inp["normals"], **tgt))
                      * len(idx[s:s + batch]))
        rows = torch.arange(len(h))
        r0 = tgt["regions_seq"][:, 0:1]
        mask = tgt["labels"] == r0 if model.use_regions else torch.ones_like(tgt["labels"], dtype=torch.bool)
        logits = model.step_logits(h, inp["xyz"], mask, torch.zeros_like(mask),
                                   torch.full_like(mask, 2.0, dtype=h.dtype))
        pick = logits.argmax(1)
        d = (inp["xyz"][rows, pick] - inp["xyz"][rows, tgt["targets"][:, 0]]).norm(dim=1)
        hits += int((d < 0.1).sum())
        n += len(h)
    model.train()
    return {"val_loss": sum(losses) / max(n, 1), "val_hit_1cm": hits / max(n, 1)}


def split_by_source(data: dict, idx: np.ndarray) -> dict[str, np.ndarray]:
    """Example indices of each data source present ("grasps", "pipeline")."""
    from_pipeline = data["pipeline"][idx]
    parts = {"grasps": idx[~from_pipeline], "pipeline": idx[from_pipeline]}
    return {source: part for source, part in parts.items() if len(part)}


def draw_batch(sources: dict[str, np.ndarray], config: TrainConfig,
               rng: np.random.Generator) -> np.ndarray:
    """config.batch example indices: round(pipeline_fraction * batch) pipeline examples when
    both sources exist (the smaller set is not drowned by the larger), else from the one."""
    if len(sources) == 1:
        (only,) = sources.values()
        return only[rng.integers(len(only), size=config.batch)]
    n_pipe = int(round(config.pipeline_fraction * config.batch))
    return np.concatenate([
        sources["pipeline"][rng.integers(len(sources["pipeline"]), size=n_pipe)],
        sources["grasps"][rng.integers(len(sources["grasps"]), size=config.batch - n_pipe)]])


def validate_sources(model, batches: Batches, val_sets: dict[str, np.ndarray]) -> dict:
    """validate() on each source's validation examples: keys val_loss, val_hit_1cm (grasps,
    or the only source) and pipeline_val_loss, pipeline_val_hit_1cm."""
    out = {}
    for source, idx in val_sets.items():
        prefix = "pipeline_" if source == "pipeline" and len(val_sets) > 1 else ""
        out.update({prefix + k: v for k, v in validate(model, batches, idx).items()})
    return out


def train(data_dir: str, out: str, config: TrainConfig = TrainConfig(), resume: bool = False,
          progress: bool = True) -> dict:
    from tqdm import tqdm

    if config.threads:
        torch.set_num_threads(int(config.threads))
    device = config.device
    if device == "cuda" and not torch.cuda.is_available():
        raise RuntimeError("--device cuda requested but CUDA is not available")
    start = time.perf_counter()
    out_path = Path(out)
    data = load_dataset(data_dir)
    torch.manual_seed(config.seed)
    rng = np.random.default_rng(config.seed)
    ckpt = torch.load(out_path, weights_only=False) if resume and out_path.exists() else None
    if ckpt is not None:
        ae = PointCloudAE()
        ae.load_state_dict(ckpt["ae"])
        ae_stats = ckpt["ae_stats"]
    elif config.ae_from:
        src = torch.load(config.ae_from, weights_only=False, map_location="cpu")
        ae = PointCloudAE()
        ae.load_state_dict(src["ae"])
        ae_stats = src["ae_stats"]
    else:
        ae, ae_stats = train_autoencoder(clouds_per_hand=config.ae_clouds_per_hand,
                                         steps=config.ae_steps, seed=config.seed,
                                         device=device, progress=progress)
    hands = sorted(set(str(h) for h in data["hand"]))
    tokens = hand_tokens(ae, hands)
    train_idx, val_idx = split_examples(data, config.val_objects, config.seed)
    model = UniContactNet(dim=config.dim, use_regions=config.use_regions,
                          pair_features=config.pair_features)
    opt = torch.optim.AdamW(model.parameters(), lr=config.lr, weight_decay=1e-4)
    warm = max(1, min(200, config.steps // 20))
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda s: min(1.0, (s + 1) / warm) * (
        0.05 + 0.95 * 0.5 * (1 + np.cos(np.pi * min(1.0, s / config.steps)))))
    step, history = 0, []
    if ckpt is not None:
        model.load_state_dict(ckpt["net"])
        opt.load_state_dict(ckpt["optimizer"])
        sched.load_state_dict(ckpt["scheduler"])
        step, history = int(ckpt["step"]), list(ckpt["history"])
        rng = np.random.default_rng([config.seed, step])
    model.to(device).train()
    batches = Batches(data, tokens, train_idx, config.points)
    val_sets = {source: part[np.random.default_rng(1).permutation(len(part))[:256]]
                for source, part in split_by_source(data, val_idx).items()}
    sources = split_by_source(data, train_idx)

    def state(final: bool) -> dict:
        s = {"ae": ae.state_dict(), "net": model.state_dict(), "net_config": model.config,
             "ae_stats": ae_stats, "step": step, "history": history,
             "train_config": asdict(config), "num_examples": int(len(data["K"])),
             "hands": hands}
        if not final:
            s.update(optimizer=opt.state_dict(), scheduler=sched.state_dict())
        return s

    bar = tqdm(total=config.steps, initial=step, desc="UniContactNet", disable=not progress)
    stopped_early = False
    while step < config.steps:
        if config.max_minutes is not None and time.perf_counter() - start > 60 * config.max_minutes:
            stopped_early = True
            break
        idx = draw_batch(sources, config, rng)
        inp, tgt = batches.make(idx, rng, True, model)
        inp = {k: (v.to(device) if torch.is_tensor(v) else v) for k, v in inp.items()}
        loss = model.loss(model.encode(**inp), inp["xyz"], normals=inp["normals"],
                          **{k: v.to(device) for k, v in tgt.items()})
        opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        opt.step()
        sched.step()
        step += 1
        bar.update(1)
        bar.set_postfix(loss=f"{loss.item():.3f}")
        if step % config.checkpoint_every == 0 or step == config.steps:
            history.append({"step": step, "train_loss": loss.item(),
                            **validate_sources(model, batches, val_sets)})
            _save(out_path, state(False))
    bar.close()
    if not history or history[-1]["step"] != step:
        history.append({"step": step, **validate_sources(model, batches, val_sets)})
    _save(out_path, state(False))
    return {"steps": step, "stopped_early": stopped_early, "examples": int(len(data["K"])),
            "train_examples": int(len(train_idx)), "val_examples": int(len(val_idx)),
            "seconds": time.perf_counter() - start, "ae": ae_stats, "last": history[-1]}


def export_weights(checkpoint: str, weights: str) -> None:
    """The bundled weights: the checkpoint without optimizer / scheduler state."""
    ckpt = torch.load(checkpoint, weights_only=False)
    for key in ("optimizer", "scheduler"):
        ckpt.pop(key, None)
    _save(Path(weights), ckpt)
