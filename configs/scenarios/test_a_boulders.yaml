# Fig. 8 (a): impassable boulders only; tests path smoothness.
description: rugged ground with boulders only
roughness: {amplitude: 0.1}
boulders: {count: [4, 6], radius: [0.9, 1.5], height: [0.6, 1.0], sharpness: 6.0}
placement: {mode: corridor, spread: 3.0, along: [0.2, 0.85]}
start_goal: {distance: [15.0, 25.0], heading_noise_deg: 0.0}
