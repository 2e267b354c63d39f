# Table II stage 2 (Pose + Image): flat ground, pillars, trunks and boxes between start and goal.
description: flat field with pillars, tree trunks and boxes in the start-goal corridor
roughness: {amplitude: 0.0}
pillars: {count: [1, 3], radius: [0.2, 0.4], height: [1.0, 2.0]}
trees: {count: [0, 2], radius: [0.15, 0.3], height: [2.0, 4.0]}
boxes: {count: [1, 3], radius: [0.3, 0.6], height: [0.6, 1.2]}
placement: {mode: corridor, spread: 2.0, along: [0.25, 0.8]}
start_goal: {distance: [10.0, 15.0], heading_noise_deg: 30.0}
max_steps: 400
