# FROZEN: configs/stage4_full.yaml at 09eb50e on the frozen 0.3 s curriculum beside it, as
# configs/reproduce.yaml's Table VII rows train it (see curriculum.yaml here).
# Table II, stage 4 (Pose + Image + Point): rugged terrain with obstacles, R = all five terms
# (r_goal 1000). The pose, image and point encoders are loaded (stages 1, 2, 3) and frozen:
# only the policy module (LSTM and dueling heads) trains. Alone, this file starts the policy
# fresh; add "load.policy=runs/<run>/stage3_point" for the curriculum's warm start (both
# restarts from stage 3's policy).
#   python -m terranav_jax.train --config configs/stage4_full.yaml \
#       load.pose=runs/<run>/stage1_pose load.image=runs/<run>/stage2_image load.point=runs/<run>/stage3_point
name: stage4_full
seed: 0
net_preset: cpu
stages:
  - base: curriculum.yaml#stage4_full   # the curriculum's stage, except:
    transfer:
      load:
        pose: runs/stage1_pose-latest/stage1_pose
        image: runs/stage2_image-latest/stage2_image
        point: runs/stage3_point-latest/stage3_point
