# Stage 4 (configs/stage4_full.yaml) with 256 envs and the same replay ratio (16 updates of 32
# per iteration: 16 x 32 / 256 = 2): the wide schedule the benchmark times,
#   python -m terranav_jax.benchmark --sizes '' --train --train-config configs/bench/stage4_256.yaml
# It trains too (same loads as stage4_full.yaml), but the shipped curriculum's stage 4 is 32 envs.
name: stage4_256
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
    num_envs: 256
    iterations: 800             # 205k env steps per restart
    chunk_iterations: 50
    batch_size: 32
    updates_per_iteration: 16   # replay ratio 16 x 32 / 256 = 2
    learning_starts: 5000
    target_period: 50
    gamma: 0.97                 # rough terrain: see configs/curriculum.yaml
    n_step: 3
    r_overturn: -100
    huber_delta: 10.0           # see configs/curriculum.yaml
    reward_scale: 0.1
    buffer_size: 100000         # frozen encoders: the replay keeps their features (~0.7 kB per transition)
    eval_episodes: 100
    checkpoint_every: 100
    eval_every: 50
    select_best: true
    restarts: 2                 # two training keys, the better on validation kept (curriculum.yaml)
    screen_episodes: 20         # a screen before each validation (curriculum.yaml)
    screen_margin: 0.2
    success_bar: 0.90
