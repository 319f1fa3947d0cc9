"""A stage-2 method's teacher: a trained CAM model, frozen, whose label-gated CAM becomes pseudo labels.

A further self-training round takes the previous round's student (a model of the same stage-2 method) as its
teacher; its map is then the student's liquid probability, gated by the image-level label as a CAM is.

The teacher is loaded only when training starts (:meth:`perception.methods.base.LearnedMethod.prepare`), never when
a stage-2 checkpoint is loaded for inference: the student is self-contained, and a shipped student must load on a
machine that does not have its teacher's run folder. Every way a teacher can be wrong is an error that names it: a
missing file or config, a method that has no CAM, another stage-1 method than the student's row says, or another
backbone or input than the student's (its CAM would be read on images it never saw in that form).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import torch
from torch import Tensor, nn

from perception.cam.pipeline import generate_cam
from perception.methods.base import CamMethod, DenseMethod, LearnedMethod
from perception.methods.loader import make_method
from perception.models.mit import load_checkpoint
from perception.training.checkpoint_config import read_checkpoint_config
from perception.training.config import TrainConfig

__all__ = ["Teacher", "TEACHER_KEYS", "SCRATCH_FREE_KEYS", "load_teacher", "frozen_teacher", "init_from_teacher"]

# what a teacher must share with its student: the architecture and the input the CAM is read on
TEACHER_KEYS = ("backbone", "last_stride", "third_stride", "dilations", "image_size", "roi", "roi_margin")
# what a student that starts from scratch (student_init "scratch") may change: the CNN's dilations widen or narrow
# its receptive field without moving its maps' geometry (same backbone, same strides), so a narrow-field teacher
# (a CAM placed more often on the stream, but coarser) can teach a wide-field student (docs/experiments.md, "Why
# stage-1 seeds fail")
SCRATCH_FREE_KEYS = ("dilations",)


@dataclass
class Teacher:
    """The frozen teacher (eval mode, no gradients) and the method that reads its map: a stage-1 CAM method's, or
    a previous self-training round's dense student."""

    method: LearnedMethod
    model: nn.Module
    path: Path

    @torch.no_grad()
    def cam(self, images: Tensor, labels: Tensor) -> Tensor:
        """(B, H, W) map in [0, 1] of each image itself, gated by its image-level label: the CAM (flip-max'ed), or
        a dense teacher's liquid probability (flip-averaged)."""
        if isinstance(self.method, DenseMethod):
            prob = self.model.liquid_probability(images, flip=True)[0]
            return prob * (labels.reshape(-1) > 0.5).to(prob.dtype)[:, None, None]
        return generate_cam(self.model, images, flip=True, gate="label", labels=labels, cam_fn=self.method.cam_fn)[0]

    def to(self, device: torch.device | str) -> Teacher:
        self.model.to(device)
        return self


def load_teacher(cfg: TrainConfig, teacher_class: type[CamMethod] = CamMethod,
                 next_round_of: type[DenseMethod] | None = None) -> Teacher:
    """The teacher ``cfg.teacher_checkpoint`` names, checked against the student's config ``cfg``: a
    ``teacher_class`` model, or (a further round) a model of ``next_round_of``, the student's own method."""
    if cfg.teacher_checkpoint is None:
        raise ValueError(f"method {cfg.method!r} trains on a teacher's pseudo labels: set config teacher_checkpoint "
                         "to a stage-1 model.pt")
    path = Path(cfg.teacher_checkpoint)
    where = f"teacher_checkpoint {str(path)!r}"
    if not path.is_file():
        raise ValueError(f"{where} not found: train the stage-1 model first (`pourit train --method pourit` or "
                         "`--method cam`) and name its model.pt")
    tcfg = read_checkpoint_config(path, f"{where}:")
    method = make_method(tcfg)
    next_round = next_round_of is not None and type(method) is next_round_of
    if not (isinstance(method, teacher_class) or next_round):
        also = f" (or a {cfg.method!r} model of a previous round)" if next_round_of is not None else ""
        raise ValueError(f"{where} is a {tcfg.method!r} model ({type(method).__name__}); method {cfg.method!r} "
                         f"needs a {teacher_class.__name__} teacher{also}")
    shared = [k for k in TEACHER_KEYS if cfg.student_init == "teacher" or k not in SCRATCH_FREE_KEYS]
    bad = [f"{k} {getattr(tcfg, k)!r} there vs {getattr(cfg, k)!r} here" for k in shared
           if getattr(tcfg, k) != getattr(cfg, k)]
    if bad:
        raise ValueError(f"{where} does not fit this config: {'; '.join(bad)}")
    return frozen_teacher(method, path)


def frozen_teacher(method: LearnedMethod, path: Path) -> Teacher:
    """``method``'s model with the weights in ``path``, frozen (eval mode, no gradients), as a teacher."""
    with torch.random.fork_rng(devices=[]):  # building it must not move the student's random streams
        model = method.build_model()
    load_checkpoint(model, path)
    model.eval().requires_grad_(False)
    return Teacher(method, model, path)


def init_from_teacher(student: nn.Module, teacher: Teacher) -> None:
    """Start the student's encoder and classifier as the teacher's; only its extra heads (decoder...) start fresh."""
    own, theirs = student.state_dict(), teacher.model.state_dict()
    missing = set(own) - set(theirs)
    unexpected = set(theirs) - set(own)
    fresh = {k for k in missing if k.split(".")[0] in getattr(student, "extra_heads", ())}
    shapes = [k for k in set(own) & set(theirs) if own[k].shape != theirs[k].shape]
    if unexpected or missing - fresh or shapes:
        raise ValueError(f"teacher_checkpoint {str(teacher.path)!r} cannot start a {type(student).__name__}: "
                         f"missing {sorted(missing - fresh)}, unexpected {sorted(unexpected)}, shapes {sorted(shapes)} "
                         "(or set config student_init 'scratch')")
    student.load_state_dict({**own, **theirs}, strict=True)
