# Baseline DifeNet without LSTM: newest frame only, MLP trunk.
# Table VI / Fig. 7 (flat_obstacle, R2 = r_dis + r_target + r_obs + r_col, r_goal 1000).
# Fairness: every Table VI network is trained exactly like the curriculum's stage 2 (its
# pose module loaded from the SAME stage-1 run and frozen, the same scene, reward, learner
# settings and budget); only the image encoder (or the LSTM) differs. That is the paper's
# setting ("the first layer of these three classical networks is standardised to match the
# first layer of our network", IV-D): the comparison isolates the depth-image module.
# The pose source defaults to the curriculum's stage 1; point it elsewhere with
#   load.pose=runs/<run>/stage1_pose
# No policy warm start here: the curriculum (configs/curriculum.yaml) now also loads each stage's
# `policy` from the stage before, but a no-LSTM network (difenet_no_lstm, laser_only, rgb_only)
# cannot take an LSTM policy, so for equal footing no baseline loads one; every baseline's
# policy trains from scratch. (Hence the report's DifeNet row is baseline_difenet, not the
# curriculum's warm-started stage 2.)
# Budgets are REDUCED against the paper (cpu net preset, 32 envs, a few thousand iterations
# on 2 CPU cores); the paper trains to convergence on a GPU with the Table I sizes.
#   python -m terranav_jax.train --config configs/baselines/difenet_no_lstm.yaml
name: baseline_difenet_no_lstm
seed: 0
net_preset: cpu
stages:
  - name: baseline_difenet_no_lstm
    scenario: flat_obstacle
    modalities: [pose, image]
    reward: R2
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
    buffer_size: 50000          # ~5 kB per transition (50 x 50 float16 depth): 0.25 GB
    eval_episodes: 100
    checkpoint_every: 500
