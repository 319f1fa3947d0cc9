"""Train the PourIt! classifier on image-level labels (paper Sec. 3.2–3.4).

    pourit train --method pourit --data data/pourit_sim --out runs/pourit
    pourit train --method cam    --data data/pourit_sim --out runs/cam      # plain CAM, no contrast
    pourit train --method pourit --no-pos ...                                # Tab. 4 ablations

One recipe for every method (same config, same budget): AdamW with a 10× faster
head, linear learning-rate warm-up then poly decay, cls-only warm-up before the
contrast terms start. Training reads only ``LiquidClassificationDataset``
(images + labels, never a mask); validation mIoU on a fixed subset of
``test_seen`` is logged for monitoring, never used for the loss. Deterministic
given the seed on one machine (fixed thread count, single-process loading,
seeded generators).
"""

from __future__ import annotations

import dataclasses
import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import DataLoader, Subset

from perception.cam import cam_from_features, gate_cam, generate_cam, normalise_cam
from perception.data import Augment, LiquidClassificationDataset, LiquidSegmentationDataset
from perception.losses import feature_contrast_loss, total_loss
from perception.metrics import ConfusionMeter
from perception.models.classifier import BACKBONES, PourItClassifier, classification_loss
from pourit_gym.scene_config import read_json_file

CONFIG_DIR = Path(__file__).parent / "configs"
METHODS = ("pourit", "cam")


@dataclass(frozen=True)
class TrainConfig:
    method: str = "pourit"
    backbone: str = "mit_b0"
    last_stride: int = 1
    image_size: int = 256
    batch_size: int = 8
    iterations: int = 1200
    warmup_iterations: int = 600  # cls-only iterations before the contrast terms start (the classifier must work first)
    lr_warmup_iterations: int = 50
    lr_backbone: float = 4e-4
    lr_head: float = 4e-3
    weight_decay: float = 0.01
    poly_power: float = 0.9
    contrast_eps: float = 0.7
    use_pos: bool = True
    use_neg: bool = True
    eval_every: int = 300
    eval_images: int = 96
    threads: int = 1
    paired_batches: bool = True
    seed: int = 0

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise ValueError(f"unknown method {self.method!r}; expected one of {METHODS}")
        if self.backbone not in BACKBONES:
            raise ValueError(f"unknown backbone {self.backbone!r}; expected one of {sorted(BACKBONES)}")
        for name in ("iterations", "batch_size", "image_size", "eval_every", "threads"):
            if getattr(self, name) < 1:
                raise ValueError(f"config {name} must be >= 1, got {getattr(self, name)!r}")
        if not 0.0 < self.contrast_eps <= 1.0:
            raise ValueError(f"config contrast_eps must be in (0, 1], got {self.contrast_eps!r}")

    @property
    def contrast(self) -> tuple[bool, bool]:
        """Which contrast terms are on: plain CAM has none."""
        if self.method == "cam":
            return False, False
        return self.use_pos, self.use_neg

    @classmethod
    def from_file(cls, path: str | Path, **overrides: Any) -> TrainConfig:
        raw = read_json_file(path, "config file")
        if not isinstance(raw, dict):
            raise ValueError(f"config file {str(path)!r} must hold a JSON object, got {type(raw).__name__}")
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = set(raw) - known
        if unknown:
            raise ValueError(f"config file {str(path)!r}: unknown key(s) {sorted(unknown)}")
        raw.update({k: v for k, v in overrides.items() if v is not None})
        return cls(**raw)


class PairedBatchSampler(torch.utils.data.Sampler):
    """Batches of (positive, its empty-source partner) pairs, shuffled by a seeded generator.

    The collector keeps every positive with its negative twin (same trajectory and
    scene, no liquid). Putting both in one batch makes the only difference the
    classifier can use the liquid itself — the signal the paper's data pipeline is
    built to isolate — which is what lets a from-scratch model learn it on a CPU
    budget. Balanced by construction.
    """

    def __init__(self, records: list[dict], batch_size: int, generator: torch.Generator) -> None:
        if batch_size < 2 or batch_size % 2:
            raise ValueError(f"paired batches need an even batch_size >= 2, got {batch_size}")
        index = {r["file"]: i for i, r in enumerate(records)}
        self.pairs = []
        for i, r in enumerate(records):
            if r["label"] == 1:
                j = index.get(r.get("pair"))
                if j is None:
                    raise ValueError(f"positive {r['file']!r} has no partner in the manifest (pair={r.get('pair')!r})")
                self.pairs.append((i, j))
        self.batch_size = batch_size
        self.generator = generator

    def __iter__(self):
        order = torch.randperm(len(self.pairs), generator=self.generator).tolist()
        per = self.batch_size // 2
        for b in range(len(order) // per):
            yield [k for p in order[b * per : (b + 1) * per] for k in self.pairs[p]]

    def __len__(self) -> int:
        return len(self.pairs) // (self.batch_size // 2)


def learning_rate_factor(step: int, cfg: TrainConfig) -> float:
    """Linear warm-up, then poly decay to zero at the last iteration."""
    if step < cfg.lr_warmup_iterations:
        return (step + 1) / cfg.lr_warmup_iterations
    return (1.0 - step / cfg.iterations) ** cfg.poly_power


def evaluate_cams(model: PourItClassifier, dataset, batch_size: int = 8) -> dict:
    """mIoU (SPEC §3) of prediction-gated CAMs over ``dataset``."""
    model.eval()
    meter = ConfusionMeter()
    with torch.no_grad():
        for batch in DataLoader(dataset, batch_size=batch_size, shuffle=False):
            cam, _ = generate_cam(model, batch["image"], gate="pred")
            for c, m in zip(cam.numpy(), batch["mask"].numpy()):
                valid = m != 255
                meter.update(c[valid], m[valid] == 1)
    model.train()
    return meter.report()


def train(cfg: TrainConfig, data: str | Path, out: str | Path, progress: bool = True) -> Path:
    """Train and write ``out/model.pt`` (state dict), ``out/config.json`` and ``out/log.jsonl``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(cfg.seed)
    np.random.seed(cfg.seed)
    torch.set_num_threads(cfg.threads)
    torch.use_deterministic_algorithms(True, warn_only=True)
    gen = torch.Generator().manual_seed(cfg.seed)
    train_set = LiquidClassificationDataset(
        data, "train", augment=Augment(crop=cfg.image_size), generator=torch.Generator().manual_seed(cfg.seed + 1)
    )
    val_full = LiquidSegmentationDataset(data, "test_seen")
    pick = np.random.default_rng(cfg.seed).choice(len(val_full), min(cfg.eval_images, len(val_full)), replace=False)
    val_set = Subset(val_full, sorted(pick.tolist()))
    if cfg.paired_batches:
        loader = DataLoader(train_set, batch_sampler=PairedBatchSampler(train_set.records, cfg.batch_size, gen))
    else:
        loader = DataLoader(train_set, batch_size=cfg.batch_size, shuffle=True, drop_last=True, generator=gen)

    model = PourItClassifier(cfg.backbone, last_stride=cfg.last_stride)
    groups = model.param_groups(cfg.lr_backbone, cfg.lr_head, cfg.weight_decay)
    base_lrs = [g["lr"] for g in groups]
    optim = torch.optim.AdamW(groups)
    use_pos, use_neg = cfg.contrast
    contrast_gen = torch.Generator().manual_seed(cfg.seed + 2)
    (out / "config.json").write_text(json.dumps(dataclasses.asdict(cfg), indent=2))
    log = (out / "log.jsonl").open("w")
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=cfg.iterations, desc=f"train {cfg.method}", unit="it", dynamic_ncols=True)
    step, t0 = 0, time.perf_counter()
    model.train()
    while step < cfg.iterations:
        for batch in loader:
            if step >= cfg.iterations:
                break
            for g, lr in zip(optim.param_groups, base_lrs):
                g["lr"] = lr * learning_rate_factor(step, cfg)
            images, labels = batch["image"], batch["label"]
            logits, f4 = model(images)
            l_cls = classification_loss(logits, labels)
            l_pos = l_neg = torch.zeros(())
            if (use_pos or use_neg) and step >= cfg.warmup_iterations:
                with torch.no_grad():  # the CAM of this very forward pass, on the F4 grid, label-gated
                    cam = cam_from_features(f4.detach(), model.classifier.weight)
                    cam = gate_cam(normalise_cam(cam), labels > 0.5)
                l_pos, l_neg = feature_contrast_loss(f4, cam, cfg.contrast_eps, generator=contrast_gen)
            loss = total_loss(l_cls, l_pos, l_neg, step, cfg.warmup_iterations, use_pos, use_neg)
            optim.zero_grad(set_to_none=True)
            loss.backward()
            optim.step()
            acc = float(((logits.detach().reshape(-1) > 0) == (labels > 0.5)).float().mean())
            rec = {
                "step": step,
                "loss": float(loss.detach()),
                "l_cls": float(l_cls.detach()),
                "l_pos": float(l_pos.detach()),
                "l_neg": float(l_neg.detach()),
                "acc": acc,
                "lr_head": optim.param_groups[1]["lr"],
                "elapsed_s": time.perf_counter() - t0,
            }
            step += 1
            if step % cfg.eval_every == 0 or step == cfg.iterations:
                rec["val_mIoU"] = evaluate_cams(model, val_set)["mIoU"]
                torch.save(model.state_dict(), out / "model.pt")
            log.write(json.dumps(rec) + "\n")
            log.flush()
            if bar is not None:
                bar.update(1)
                shown = {"loss": f"{rec['loss']:.3f}", "acc": f"{acc:.2f}"}
                if "val_mIoU" in rec:
                    shown["val_mIoU"] = f"{rec['val_mIoU']:.1f}"
                bar.set_postfix(shown)
    if bar is not None:
        bar.close()
    log.close()
    torch.save(model.state_dict(), out / "model.pt")
    return out / "model.pt"
