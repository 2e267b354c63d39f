# Held-out (scale): every feature larger than in the curriculum, and mostly beyond
# train_mixed's scale member (pits 2.0-2.6 m, boulders 1.3-1.7, boxes 0.5-0.75, pillars
# 0.3-0.45): pits of 2.5-3.5 m radius, boulders of 1.6-2.2 m, boxes of 0.7-1.0 m half side and
# pillars of 0.4-0.6 m radius.
description: oversized pits, boulders, boxes and pillars (held out)
roughness: {amplitude: 0.1, scales: [8.0, 3.0, 1.2]}
boulders: {count: [1, 2], radius: [1.6, 2.2], height: [0.8, 1.2], sharpness: 6.0}
pits: {count: [1, 2], radius: [2.5, 3.5], depth: [0.8, 1.2], sharpness: 1.0}
pillars: {count: [1, 2], radius: [0.4, 0.6], height: [1.5, 2.5]}
boxes: {count: [1, 2], radius: [0.7, 1.0], height: [0.8, 1.4]}
placement: {mode: corridor, spread: 3.0, along: [0.2, 0.85]}
start_goal: {distance: [15.0, 25.0], heading_noise_deg: 30.0}
max_steps: 400
