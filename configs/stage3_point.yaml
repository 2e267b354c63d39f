# Table II, stage 3 (Pose + Point): rugged open terrain, R3 = r_dis + r_target + r_rp (r_goal 1000),
# plus r_col on the step the depth camera ends an episode (the curriculum's choice, see its header).
# The pose module is loaded from stage 1 and frozen; the point module and the policy train.
#   python -m terranav_jax.train --config configs/stage3_point.yaml load.pose=runs/<run>/stage1_pose
name: stage3_point
seed: 0
net_preset: cpu
stages:
  - base: curriculum.yaml#stage3_point   # the curriculum's stage, except:
    transfer: {load: {pose: runs/stage1_pose-latest/stage1_pose}}
