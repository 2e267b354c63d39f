# Fig. 8 (d): pits and random obstacles together.
description: pits plus pillars and boxes
roughness: {amplitude: 0.1}
pits: {count: [2, 3], radius: [1.2, 2.0], depth: [0.6, 1.0], sharpness: 1.0}
pillars: {count: [1, 2], radius: [0.2, 0.4], height: [1.0, 2.0]}
boxes: {count: [1, 2], radius: [0.3, 0.6], height: [0.6, 1.2]}
placement: {mode: corridor, spread: 3.0, along: [0.2, 0.85]}
start_goal: {distance: [15.0, 25.0], heading_noise_deg: 0.0}
