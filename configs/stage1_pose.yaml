# Table II, stage 1 (Pose): flat open field, R1 = r_dis + r_target (r_goal 500). Nothing loaded.
#   python -m terranav_jax.train --config configs/stage1_pose.yaml
# Output: runs/stage1_pose-<timestamp>/stage1_pose (and the link runs/stage1_pose-latest),
# which configs/stage2_image.yaml and configs/stage3_point.yaml load the pose module from.
name: stage1_pose
seed: 0
net_preset: cpu
stages:
  - name: stage1_pose
    scenario: flat_open
    modalities: [pose]
    reward: R1
    r_goal: 500
    num_envs: 256
    iterations: 400             # x 256 envs = 102k env steps
    chunk_iterations: 50
    batch_size: 1024            # Table III: 1024 with the pose modality
    updates_per_iteration: 4    # replay ratio 4 x 1024 / 256 = 16 samples per env step
    target_period: 50           # hard target copy every 50 gradient steps
    reward_scale: 0.1           # learner sees rewards / 10 (Q ~ a few units; logs are raw)
    learning_starts: 5000
    buffer_size: 200000         # 28 B per transition (replay.py): 5.6 MB
    eval_episodes: 100
    checkpoint_every: 500
    success_bar: 0.95
