# Held-out (goal distance): goals 30-33 m away (training: 15-25 m, the fifth stage up to 30 m) through rugged_obstacle's
# features, spread over the longer way; max_steps scaled with the distance (16 steps a metre).
description: rugged obstacles on the way to a goal 30-33 m away (held out)
roughness: {amplitude: 0.12, scales: [8.0, 3.0, 1.2]}
slopes: {count: [3, 5], radius: [3.0, 6.0], height: [0.3, 0.7], sharpness: 0.0}
boulders: {count: [2, 4], radius: [0.8, 1.4], height: [0.5, 0.9], sharpness: 6.0}
pits: {count: [2, 3], radius: [1.0, 2.0], depth: [0.6, 1.0], sharpness: 1.0}
ponds: {count: [0, 1], radius: [1.5, 2.5], depth: [0.15, 0.3], sharpness: 10.0}
pillars: {count: [1, 3], radius: [0.2, 0.4], height: [1.0, 2.0]}
trees: {count: [0, 2], radius: [0.15, 0.3], height: [2.0, 4.0]}
boxes: {count: [1, 3], radius: [0.3, 0.6], height: [0.6, 1.2]}
placement: {mode: corridor, spread: 3.0, along: [0.15, 0.85]}
start_goal: {distance: [30.0, 33.0], heading_noise_deg: 30.0}
max_steps: 530
