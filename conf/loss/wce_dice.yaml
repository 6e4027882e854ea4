# Equation (2): alpha * weighted CE (eq. 3, inverse-frequency weights eq. 4) + (1 - alpha) * Dice (eq. 5)
alpha: 0.7                # eq. 2 mix: alpha * WCE + (1 - alpha) * Dice (1 = ce, 0 = dice)
class_weights: inverse_frequency   # eq. 4 from the training labels' pixel counts | sqrt_inverse_frequency | none
epsilon: 1.0              # Dice smoothing constant
