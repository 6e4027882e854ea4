# Equation (2): alpha * weighted CE (eq. 3, inverse-frequency weights eq. 4) + (1 - alpha) * Dice (eq. 5)
alpha: 0.7
class_weights: inverse_frequency
epsilon: 1.0              # Dice smoothing constant
