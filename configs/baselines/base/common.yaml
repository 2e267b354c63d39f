# What every baseline run shares (each configs/baselines/*.yaml names this file, or
# table_vi.yaml / table_vii.yaml which name it, as its `base:`).
# Fairness: every row of a table is trained alike: the SAME frozen pose module (loaded from the
# curriculum's stage 1), the same learner, replay ratio and budget; only what the vehicle
# perceives (Table VII) or the image encoder / LSTM (Table VI) differs. The perception encoder
# and the policy train from scratch: a no-LSTM network (difenet_no_lstm, laser_only, rgb_only)
# cannot take the curriculum's LSTM policy, so for equal footing no baseline loads a policy
# (pose_image_point.yaml is the exception: it is the curriculum's own stage-4 network).
# Budgets are REDUCED against the paper (cpu net preset, 32 envs, 2,000 iterations on 2 CPU
# cores); the paper trains to convergence on a GPU with the Table I sizes.
seed: 0
net_preset: cpu
defaults:
  task:
    wheel_contact: mjx          # MJX's own 4 contacts a wheel, as the archived rows ran (mjx2 is today's default)
  transfer:
    load: {pose: runs/curriculum-latest/stage1_pose}   # point elsewhere: load.pose=runs/<run>/stage1_pose
    freeze: [pose]
  collection:
    num_envs: 32
    iterations: 2000
    chunk_iterations: 250
    checkpoint_every: 500
  learner:
    batch_size: 32              # Table III: 32 with the image and point modalities
    updates_per_iteration: 2    # replay ratio 2 x 32 / 32 = 2
    learning_starts: 5000
    target_period: 50
    reward_scale: 0.1
  selection:
    eval_episodes: 100
