# The fifth curriculum stage's distribution (issue 21): the stage-4 scene and five variations
# of it, each drawn per episode by weight. Every member stays inside limits that the held-out
# suite (heldout_*.yaml) goes beyond: features scattered at lower density, at most five pits,
# slopes up to 0.9 m, features up to 2.6 m radius, goals up to 30 m.
description: rugged_obstacle and five variations of placement, density, slope, scale and goal distance
mixture:
  - {scenario: rugged_obstacle, weight: 2}
  - scenario: rugged_obstacle             # placement: anywhere on the field
    weight: 1
    overrides:
      placement.mode: uniform
      slopes.count: [3, 5]
      boulders.count: [2, 4]
      pits.count: [2, 4]
      pillars.count: [1, 3]
      trees.count: [1, 2]
      boxes.count: [2, 3]
  - scenario: rugged_obstacle             # density: pits and boulders across the corridor
    weight: 1
    overrides:
      pits.count: [3, 5]
      pits.radius: [1.0, 1.8]
      boulders.count: [2, 3]
      placement.spread: [3.0, 4.0]
      placement.along: [0.15, 0.85]
  - scenario: rugged_obstacle             # slope: higher hills
    weight: 1
    overrides:
      slopes.count: [3, 5]
      slopes.radius: [3.0, 5.0]
      slopes.height: [0.6, 0.9]
  - scenario: rugged_obstacle             # scale: larger features (pits deeper in proportion:
    weight: 1                             # a wide shallow bowl is drivable and teaches the
    overrides:                            # policy to drive into pits)
      pits.radius: [2.0, 2.6]
      pits.depth: [0.9, 1.4]
      boulders.radius: [1.3, 1.7]
      boulders.height: [0.7, 1.0]
      pillars.radius: [0.3, 0.45]
      boxes.radius: [0.5, 0.75]
  - scenario: rugged_obstacle             # goal distance: farther goals, time in proportion
    weight: 1
    overrides:
      start_goal.distance: [22.0, 30.0]
      placement.along: [0.15, 0.85]
      max_steps: 480                      # 16 steps a metre, as 400 for 25 m
