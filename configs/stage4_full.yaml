# Table II, stage 4 (Pose + Image + Point): rugged terrain with obstacles, R = all five terms
# (r_goal 1000). The pose, image and point encoders are loaded (stages 1, 2, 3) and frozen:
# only the policy module (LSTM and dueling heads) trains.
#   python -m terranav_jax.train --config configs/stage4_full.yaml \
#       load.pose=runs/<run>/stage1_pose load.image=runs/<run>/stage2_image load.point=runs/<run>/stage3_point
name: stage4_full
seed: 0
net_preset: cpu
stages:
  - name: stage4_full
    scenario: rugged_obstacle
    modalities: [pose, image, point]
    reward: R
    r_goal: 1000
    load:
      pose: runs/stage1_pose-latest/stage1_pose
      image: runs/stage2_image-latest/stage2_image
      point: runs/stage3_point-latest/stage3_point
    freeze: [pose, image, point]
    num_envs: 32
    iterations: 4500            # as configs/curriculum.yaml
    chunk_iterations: 250
    batch_size: 32
    updates_per_iteration: 2
    learning_starts: 5000
    target_period: 50
    gamma: 0.97                 # rough terrain: see configs/curriculum.yaml
    n_step: 3
    r_overturn: -100
    huber_delta: 10.0           # see configs/curriculum.yaml
    reward_scale: 0.1
    buffer_size: 100000         # frozen encoders: the replay keeps their features (~0.7 kB per transition)
    eval_episodes: 100
    checkpoint_every: 500
    eval_every: 500             # validation evaluations; select_best keeps the best
    select_best: true
    restarts: 2                 # two training keys, the better on validation kept (curriculum.yaml)
    screen_episodes: 20         # a screen before each validation (curriculum.yaml)
    screen_margin: 0.2
    success_bar: 0.90
