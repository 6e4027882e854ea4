# Plain Dice loss, for the loss ablation.
alpha: 0.0
class_weights: none
epsilon: 1.0
