# Polyak averaging after every update: target = tau * online + (1 - tau) * target
mode: soft
tau: 0.01
