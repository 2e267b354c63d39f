name: rgb_only-s1
seed: 1
out_dir: runs/reproduce
net_preset: cpu
net:
  use_lstm: false
tensorboard: true
concurrent_stages: 2
stages:
- name: stage4_full
  task:
    scenario: rugged_obstacle
    scenario_overrides: {}
    modalities:
    - pose
    - rgb
    reward: R
    r_goal: 1000.0
    r_overturn: -100.0
    r_pit: 0.0
    pit_far: 3.0
    wheel_contact: mjx
    lattice_reading: fastest_first
    goal_range: 0.0
    control_dt: 0.3
  transfer:
    load:
      pose: runs/reproduce/curriculum_dt03-s1/stage1_pose
    freeze:
    - pose
  collection:
    num_envs: 32
    resets_per_step: 0
    iterations: 1500
    chunk_iterations: 75
    checkpoint_every: 150
    eps_init: 0.6
    eps_min: 0.1
    eps_decay: 0.0001
  learner:
    algorithm: dqn
    batch_size: 32
    updates_per_iteration: 4
    update_every: 1
    learning_starts: 5000
    lr: 0.0003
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
    mirror: 0.0
    rollout_length: 16
    td_lambda: 0.65
    epochs: 2
    minibatches: 4
  replay:
    buffer_size: 30000
    buffer_dtype: float16
  selection:
    eval_episodes: 100
    eval_every: 150
    select_best: true
    screen_episodes: 34
    screen_margin: 0.2
    screen_floor: 0.7
    screen_in_validation: true
    stop_decided: true
    restarts: 2
    concurrent_restarts: 2
    success_bar: 0.9
    stop_at: 0.93
  sensors:
    preset: cpu
    rgb:
      height: 50
      width: 50
  net: {}
