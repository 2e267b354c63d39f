# Fig. 8 (b): boulders plus randomly placed boxes; tests obstacle avoidance.
description: boulders and random boxes
roughness: {amplitude: 0.1}
boulders: {count: [3, 5], radius: [0.9, 1.5], height: [0.6, 1.0], sharpness: 6.0}
boxes: {count: [2, 4], radius: [0.3, 0.6], height: [0.6, 1.2]}
pillars: {count: [1, 2], radius: [0.2, 0.4], height: [1.0, 2.0]}
placement: {mode: corridor, spread: 3.0, along: [0.2, 0.85]}
start_goal: {distance: [15.0, 25.0], heading_noise_deg: 0.0}
