# Table II stage 1 (Pose): flat, open ground. The goal is all there is.
description: flat open field, no obstacles
roughness: {amplitude: 0.0}
start_goal: {distance: [8.0, 15.0], heading_noise_deg: 180.0}
max_steps: 400
