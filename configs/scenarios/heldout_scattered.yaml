# Held-out (placement): features scattered over the whole field instead of along the
# start-goal corridor, at about twice the density of train_mixed's scattered member (four to
# six of each terrain feature, up to ten solids), so the way is blocked at random, from any side.
description: rugged features and solids scattered over the whole field (held out)
roughness: {amplitude: 0.12, scales: [8.0, 3.0, 1.2]}
slopes: {count: [4, 6], radius: [3.0, 6.0], height: [0.3, 0.7], sharpness: 0.0}
boulders: {count: [4, 6], radius: [0.8, 1.4], height: [0.5, 0.9], sharpness: 6.0}
pits: {count: [4, 6], radius: [1.0, 2.0], depth: [0.6, 1.0], sharpness: 1.0}
ponds: {count: [1, 2], radius: [1.5, 2.5], depth: [0.15, 0.3], sharpness: 10.0}
pillars: {count: [2, 3], radius: [0.2, 0.4], height: [1.0, 2.0]}
trees: {count: [2, 3], radius: [0.15, 0.3], height: [2.0, 4.0]}
boxes: {count: [3, 4], radius: [0.3, 0.6], height: [0.6, 1.2]}
placement: {mode: uniform}
start_goal: {distance: [15.0, 25.0], heading_noise_deg: 30.0}
max_steps: 400
