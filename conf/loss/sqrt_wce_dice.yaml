# Equation (2) with square-root inverse-frequency weights: 0.7 * WCE + 0.3 * Dice, each eq.-(4)
# weight raised to 0.5. The CPU default (conf/experiment/cpu.yaml): from random weights in a
# few hundred steps the full eq.-(4) weights (furrow 4.1, planting bed 0.53) make the net paint
# bed pixels next to furrows as furrow, and no weights let it give up on furrows;
# measured in docs/training.md ("CPU defaults").
alpha: 0.7
class_weights: sqrt_inverse_frequency
epsilon: 1.0
