name: nonseparated-s2
seed: 2
out_dir: runs/reproduce-mixed
net_preset: cpu
net: {}
tensorboard: true
concurrent_stages: 2
stages:
- name: stage4_full
  task:
    scenario: train_mixed
    scenario_overrides: {}
    modalities:
    - pose
    - image
    - point
    reward: R
    r_goal: 1000.0
    r_overturn: -100.0
    wheel_contact: mjx
    lattice_reading: fastest_first
    goal_range: 0.0
  transfer:
    load: {}
    freeze: []
  collection:
    num_envs: 32
    resets_per_step: 0
    iterations: 12000
    chunk_iterations: 250
    checkpoint_every: 500
    eps_init: 0.6
    eps_min: 0.1
    eps_decay: 0.0001
  learner:
    algorithm: dqn
    batch_size: 32
    updates_per_iteration: 2
    update_every: 1
    learning_starts: 5000
    lr: 0.001
    lr_schedule: constant
    lr_end: 0.0001
    gamma: 0.97
    n_step: 3
    double_dqn: true
    huber_delta: 10.0
    max_grad_norm: 10.0
    reward_scale: 0.1
    target_update: period
    target_period: 50
    tau: 0.005
    rollout_length: 16
    td_lambda: 0.65
    epochs: 2
    minibatches: 4
  replay:
    buffer_size: 100000
    buffer_dtype: float16
  selection:
    eval_episodes: 100
    eval_every: 500
    select_best: true
    screen_episodes: 20
    screen_margin: 0.2
    screen_floor: 0.0
    stop_decided: true
    restarts: 2
    concurrent_restarts: 2
    success_bar: 0.9
  sensors:
    preset: cpu
    depth:
      height: 50
      width: 50
    points:
      n_points: 64
  net: {}
