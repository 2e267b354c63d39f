# Table VII: the perception baselines, each trained on rugged_obstacle with the full reward R
# (r_goal 1000) and evaluated by the report on the test scenes (a)-(e). The base of
# laser_only, rgb_only, pose_image, pose_point and pose_image_point.yaml.
base: common.yaml
defaults:
  task: {scenario: rugged_obstacle, reward: R, r_goal: 1000}
