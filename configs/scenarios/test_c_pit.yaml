# Fig. 8 (c): a single pit across the way.
description: one deep pit between start and goal
roughness: {amplitude: 0.1}
pits: {count: [1, 1], radius: [2.0, 2.5], depth: [0.8, 1.2], sharpness: 1.0}
placement: {mode: corridor, spread: 1.0, along: [0.4, 0.6]}
start_goal: {distance: [15.0, 25.0], heading_noise_deg: 0.0}
