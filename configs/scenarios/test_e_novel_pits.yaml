# Fig. 8 (e): pits of a kind never seen in training: elongated, flat-floored, steep-walled.
description: elongated steep-walled pits (not used in training)
roughness: {amplitude: 0.1}
pits: {count: [2, 3], radius: [1.2, 2.0], depth: [0.8, 1.2], sharpness: 25.0, aspect: [1.6, 2.2]}
placement: {mode: corridor, spread: 3.0, along: [0.2, 0.85]}
start_goal: {distance: [15.0, 25.0], heading_noise_deg: 0.0}
