# Baseline Laser-only (Tai et al. [8]): 10-beam laser scan + pose, no LSTM.
# Table VII (trained on rugged_obstacle with the full reward R, r_goal 1000; evaluated by the
# report on the test scenes (a)-(e)). Fairness: every Table VII network gets the same scene,
# reward, learner settings and budget, and the SAME frozen pose module (the curriculum's
# stage 1), so the rows differ only in what the vehicle perceives; the perception encoder and
# the policy train from scratch here. (Tai et al. [8] and Ma et al. [19] train end to end; with
# a frozen, converged pose module the baselines start from the same goal-seeking skill as ours.)
# No policy warm start here: the curriculum (configs/curriculum.yaml) now also loads each stage's
# `policy` from the stage before, but a no-LSTM network (difenet_no_lstm, laser_only, rgb_only)
# cannot take an LSTM policy, so for equal footing no baseline loads one; every baseline's
# policy trains from scratch. (Hence the report's DifeNet row is baseline_difenet, not the
# curriculum's warm-started stage 2.)
# Budgets are REDUCED against the paper (cpu net preset, 32 envs, a few thousand iterations
# on 2 CPU cores); the paper trains to convergence on a GPU with the Table I sizes.
#   python -m terranav_jax.train --config configs/baselines/laser_only.yaml
name: baseline_laser_only
seed: 0
net_preset: cpu
stages:
  - name: baseline_laser_only
    scenario: rugged_obstacle
    modalities: [pose, laser]
    reward: R
    r_goal: 1000
    net: {use_lstm: false}
    load: {pose: runs/curriculum-latest/stage1_pose}
    freeze: [pose]
    num_envs: 32
    iterations: 2000
    chunk_iterations: 250
    batch_size: 32              # Table III: 32 with the image and point modalities
    updates_per_iteration: 2
    learning_starts: 5000
    target_period: 50
    reward_scale: 0.1
    buffer_size: 100000         # ~0.06 kB per transition
    eval_episodes: 100
    checkpoint_every: 500
