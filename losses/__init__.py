"""Segmentation losses of the paper (section 2.2.2, equations 2-5) and their class weights."""

from losses.class_weights import inverse_frequency_weights
from losses.segmentation import SegmentationLoss, dice_loss, weighted_cross_entropy

__all__ = ["SegmentationLoss", "dice_loss", "inverse_frequency_weights", "weighted_cross_entropy"]
