"""PourIt! perception: segmentation models, training and 3D geometry."""
