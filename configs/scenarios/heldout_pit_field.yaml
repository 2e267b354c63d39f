# Held-out (density): a field of six to eight small pits across the corridor with boulders
# between them, denser than any training scene (rugged_obstacle has one or two pits,
# train_mixed's density member three to five of 1.0-1.8 m radius).
description: a dense field of small pits with boulders between them (held out)
roughness: {amplitude: 0.1, scales: [8.0, 3.0, 1.2]}
boulders: {count: [2, 3], radius: [0.8, 1.2], height: [0.5, 0.8], sharpness: 6.0}
pits: {count: [6, 8], radius: [0.8, 1.4], depth: [0.5, 0.9], sharpness: 1.0}
placement: {mode: corridor, spread: 4.0, along: [0.15, 0.85]}
start_goal: {distance: [15.0, 25.0], heading_noise_deg: 30.0}
max_steps: 400
