# Held-out (slope): hills of 0.8-1.2 m over 2.5-4 m radius, against 0.3-0.7 m over 3-6 m in
# the curriculum and 0.6-0.9 m over 3-5 m in train_mixed's slope member; steep enough that
# some must be driven around.
description: steep hills across the way (held out)
roughness: {amplitude: 0.12, scales: [8.0, 3.0, 1.2]}
slopes: {count: [3, 5], radius: [2.5, 4.0], height: [0.8, 1.2], sharpness: 0.0}
boulders: {count: [0, 2], radius: [0.8, 1.4], height: [0.5, 0.9], sharpness: 6.0}
placement: {mode: corridor, spread: 3.0, along: [0.2, 0.85]}
start_goal: {distance: [15.0, 25.0], heading_noise_deg: 30.0}
max_steps: 400
