# Table VII row Pose+Image+Point (ours): the curriculum's final network at the Table VII baseline
# budget: it loads exactly what stage4_full loads (policy warm start from stage 2 included).
# Modal separation as in the paper: pose, image and point modules loaded from the curriculum's
# stages 1-3 and frozen; only the policy trains on rugged_obstacle (R). Without this
# run the report fills the row from the curriculum's own stage4_full (its budget differs).
# The encoders were trained on the earlier scenes, as the paper's method prescribes; the other
# Table VII rows train their encoder here from scratch with the same budget.
# Budgets are REDUCED against the paper (cpu net preset, 32 envs, a few thousand iterations
# on 2 CPU cores); the paper trains to convergence on a GPU with the Table I sizes.
#   python -m terranav_jax.train --config configs/baselines/pose_image_point.yaml
name: baseline_pose_image_point
seed: 0
net_preset: cpu
stages:
  - name: baseline_pose_image_point
    scenario: rugged_obstacle
    modalities: [pose, image, point]
    reward: R
    r_goal: 1000
    load:                       # as stage4_full loads them (scripts/train_baselines.sh sets CURRICULUM)
      pose: runs/curriculum-latest/stage1_pose
      image: runs/curriculum-latest/stage2_image
      point: runs/curriculum-latest/stage3_point
      policy: runs/curriculum-latest/stage2_image
    freeze: [pose, image, point]
    num_envs: 32
    iterations: 2000
    chunk_iterations: 250
    batch_size: 32              # Table III: 32 with the image and point modalities
    updates_per_iteration: 2
    learning_starts: 5000
    target_period: 50
    reward_scale: 0.1
    buffer_size: 50000          # ~5.4 kB per transition: 0.27 GB
    eval_episodes: 100
    checkpoint_every: 500
