# Table II, stage 1 (Pose): flat open field, R1 = r_dis + r_target (r_goal 500). Nothing loaded.
#   python -m terranav_jax.train --config configs/stage1_pose.yaml
# Output: runs/stage1_pose-<timestamp>/stage1_pose (and the link runs/stage1_pose-latest),
# which configs/stage2_image.yaml and configs/stage3_point.yaml load the pose module from.
name: stage1_pose
seed: 0
net_preset: cpu
stages:
  - base: curriculum.yaml#stage1_pose   # the curriculum's stage as it is
