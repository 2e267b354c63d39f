# Table II stage 3 (Pose + Point): rugged ground with slopes, boulders and pits, no solids.
description: rugged terrain with protruding slopes, boulders and pits
roughness: {amplitude: 0.12, scales: [8.0, 3.0, 1.2]}
slopes: {count: [2, 4], radius: [3.0, 6.0], height: [0.3, 0.7], sharpness: 0.0}
boulders: {count: [1, 3], radius: [0.8, 1.4], height: [0.5, 0.9], sharpness: 6.0}
pits: {count: [1, 3], radius: [1.0, 2.0], depth: [0.6, 1.0], sharpness: 1.0}
ponds: {count: [0, 1], radius: [1.5, 2.5], depth: [0.15, 0.3], sharpness: 10.0}
placement: {mode: corridor, spread: 3.0, along: [0.25, 0.8]}
start_goal: {distance: [15.0, 25.0], heading_noise_deg: 30.0}
max_steps: 400
