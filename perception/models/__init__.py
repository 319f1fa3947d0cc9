"""Backbones and the PourIt! classifier, written from scratch (no timm/torchvision here)."""

from perception.models.classifier import BACKBONES, PourItClassifier, classification_loss
from perception.models.mit import MixVisionTransformer, load_checkpoint, mit_b0, mit_b1

__all__ = ["BACKBONES", "MixVisionTransformer", "PourItClassifier", "classification_loss",
           "load_checkpoint", "mit_b0", "mit_b1"]
