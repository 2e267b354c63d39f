# FROZEN: the protocol of the reproduction plans' archived runs (configs/reproduce.yaml,
# configs/reproduce_mixed.yaml; docs/report/runs/, docs/report/mixed/runs/), as they were
# trained. A plan compares each archived run with its row's config and reports env-step budgets
# from it, so this file must not change; configs/curriculum.yaml is the default curriculum and
# may move on (tests/test_reproduce.py checks every archived run against its row).
# Table II, stage 2 (Pose + Image): flat ground with obstacles, R2 = r_dis + r_target + r_obs + r_col
# (r_goal 1000). The pose module is loaded from stage 1 and frozen; the image module and the
# policy train. Run configs/stage1_pose.yaml first, or point load.pose at any stage-1 directory:
#   python -m terranav_jax.train --config configs/archived/stage2_image.yaml load.pose=runs/<run>/stage1_pose
name: stage2_image
seed: 0
net_preset: cpu
stages:
  - base: curriculum.yaml#stage2_image   # the curriculum's stage, except:
    transfer: {load: {pose: runs/stage1_pose-latest/stage1_pose}}
