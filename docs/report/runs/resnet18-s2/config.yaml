name: resnet18-s2
seed: 2
out_dir: runs/reproduce
net_preset: cpu
net:
  image_encoder: resnet18
tensorboard: true
stages:
- name: stage2_image
  task:
    scenario: flat_obstacle
    scenario_overrides: {}
    modalities:
    - pose
    - image
    reward: R2
    r_goal: 1000.0
    r_overturn: 0.0
    wheel_contact: mjx
    lattice_reading: fastest_first
    goal_range: 0.0
  transfer:
    load:
      pose: docs/report/runs/curriculum-s2/stage1_pose
      policy: docs/report/runs/curriculum-s2/stage1_pose
    freeze:
    - pose
  collection:
    num_envs: 128
    resets_per_step: 0
    iterations: 600
    chunk_iterations: 50
    checkpoint_every: 100
    eps_init: 0.6
    eps_min: 0.1
    eps_decay: 0.0001
  learner:
    algorithm: dqn
    batch_size: 32
    updates_per_iteration: 8
    update_every: 1
    learning_starts: 5000
    lr: 0.001
    lr_schedule: constant
    lr_end: 0.0001
    gamma: 0.9
    n_step: 1
    double_dqn: true
    huber_delta: 1.0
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
    buffer_size: 50000
    buffer_dtype: float16
  selection:
    eval_episodes: 100
    eval_every: 50
    select_best: true
    screen_episodes: 0
    screen_margin: 0.15
    stop_decided: true
    restarts: 1
    success_bar: 0.9
  sensors:
    preset: cpu
    depth:
      height: 50
      width: 50
  net: {}
