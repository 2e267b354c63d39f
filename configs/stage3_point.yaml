# Table II, stage 3 (Pose + Point): rugged open terrain, R3 = r_dis + r_target + r_rp (r_goal 1000).
# The pose module is loaded from stage 1 and frozen; the point module and the policy train.
#   python -m terranav_jax.train --config configs/stage3_point.yaml load.pose=runs/<run>/stage1_pose
name: stage3_point
seed: 0
net_preset: cpu
stages:
  - name: stage3_point
    scenario: rugged_open
    modalities: [pose, point]
    reward: R3
    r_goal: 1000
    load: {pose: runs/stage1_pose-latest/stage1_pose}
    freeze: [pose]
    num_envs: 32
    iterations: 4500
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
    buffer_size: 100000         # ~0.4 kB per transition (64 float16 points): 40 MB
    eval_episodes: 100
    checkpoint_every: 500
    eval_every: 250             # validation evaluations; select_best keeps the best (curriculum.yaml)
    select_best: true
    restarts: 2                 # two training keys, the better on validation kept (curriculum.yaml)
    screen_episodes: 20         # a screen before each validation (curriculum.yaml)
    screen_margin: 0.2
    success_bar: 0.85
