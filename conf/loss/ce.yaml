# Plain cross-entropy (the paper's "original" SegFormer loss), for the loss ablation.
alpha: 1.0
class_weights: none
epsilon: 1.0
