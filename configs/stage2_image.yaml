# Table II, stage 2 (Pose + Image): flat ground with obstacles, R2 = r_dis + r_target + r_obs + r_col
# (r_goal 1000). The pose module is loaded from stage 1 and frozen; the image module and the
# policy train. Run configs/stage1_pose.yaml first, or point load.pose at any stage-1 directory:
#   python -m terranav_jax.train --config configs/stage2_image.yaml load.pose=runs/<run>/stage1_pose
name: stage2_image
seed: 0
net_preset: cpu
stages:
  - name: stage2_image
    scenario: flat_obstacle
    modalities: [pose, image]
    reward: R2
    r_goal: 1000
    load: {pose: runs/stage1_pose-latest/stage1_pose}
    freeze: [pose]
    num_envs: 128
    iterations: 600             # x 128 envs = 77k env steps (as configs/curriculum.yaml)
    chunk_iterations: 50
    batch_size: 32              # Table III: 32 with the image and point modalities
    updates_per_iteration: 8    # replay ratio 8 x 32 / 128 = 2
    learning_starts: 5000
    target_period: 50
    reward_scale: 0.1
    buffer_size: 50000          # ~5.0 kB per transition (50x50 float16 depth): 0.25 GB
    eval_episodes: 100
    eval_every: 50              # validation evaluations; select_best keeps the best (curriculum.yaml)
    select_best: true
    checkpoint_every: 100
    success_bar: 0.90
