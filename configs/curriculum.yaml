# The default CPU curriculum (Table II): four stages in order, each loading the modules it
# needs from the stages before it, in the same run directory. `python -m terranav_jax.train`
# with no arguments runs this file. Each stage also runs alone: configs/stage{1..4}_*.yaml.
#
# Warm start (our choice; Table II only loads encoders): each later stage also loads the
# `policy` module (LSTM + dueling heads) of the stage before it. The new modality's rows of
# the policy's input kernels start at zero (nets.load_modules), so a stage starts as the
# policy it builds on (drive to the goal; stage 4: drive + avoid obstacles) and learns to
# use the new features, instead of relearning goal seeking at batch 32. The policy is not
# frozen: it trains in every stage. Drop `policy:` from `load` to train it from scratch.
#
# Rough terrain (stages 3 and 4; our choice, against Table III's gamma = 0.9): gamma 0.97,
# 3-step returns and a -100 terminal overturn penalty. At 1 m/s and 0.1 s per step, gamma
# 0.9 is a ~10-step (1 m) horizon, while a pit or boulder (radius 0.8-2 m) must be steered
# around from 2-4 m away, which is what the 5 m point-cloud box sees. With gamma 0.9, stage 3
# reached 0.75 validation / 0.80 test success at best; with these three, 0.91 / 0.94 in the
# same standalone run, but 0.78 and 0.52 test for two other seeds (README: it varies by seed).
#
# Restarts (stage 3; our addition): because that spread is larger than any setting's effect,
# stage 3 trains twice from the same stage-1 modules with two training keys (restart 0 is the
# stage's own key) and keeps the restart with the better validation score; both use the same
# validation and test episodes.
#
# Validation every 250 iterations in stage 3 (500 elsewhere): its greedy success swings within
# 250 iterations (0.75 -> 0.04), so a finer grid finds the peaks. The same training (stage key)
# kept 0.55 validation / 0.52 test with evaluations every 500 iterations, and 0.80 / 0.81 with
# every 250; its two other keys gave 0.77 / 0.79 and 0.78 / 0.82 (README). The best came by
# iteration 4250 in all three, so stage 3 stops at 4500. Stage 2 stops at 1500, where its best
# validation came in every run (the run is deterministic: the same parameters are kept).
#
# Screens (stages 3 and 4; our addition): before each validation, 20 separate screening
# episodes; the 100-episode validation runs only when the screen's success is within 0.2 of
# the best validation so far. Most evaluations are far below the best (stage 3: 0.0-0.4
# against a best of 0.66-0.80), so about half of stage 3's validations are skipped: it took
# 17.4 min instead of 22.6, which pays for part of stage 4's second restart (~15 min; the
# whole curriculum took 52.1 min, runs/curriculum-20261215-082523). A skipped evaluation is
# one that scored 0.2 under the best on its screen; stages 3 and 4 kept the same parameters
# as without screens in that run (README). Stage 4's evaluations score near its best, so its
# screens skip little.
#
# Huber delta 10 (stages 3 and 4; our choice, 1 elsewhere): the learner sees rewards / 10, so
# the terminal events are TD errors of ~10-100 (overturn -100, collision -200, goal +1000)
# against ~0.5 per step. With delta 1 the loss is L1 on all of them, and a rare overturn
# counts no more than a routine step; delta 10 keeps them quadratic up to 10. Stage 3 with
# delta 10 on its two restart keys: validation 0.84 / 0.75, test 0.87 / 0.65, against 0.80 /
# 0.77 and 0.81 / 0.79 with delta 1: no better on average, the spread between keys is larger
# than the effect, but the better restart (kept on validation) is better (README). The whole
# curriculum with it: 97 / 90 / 87 / 83 % in 53.3 min (runs/curriculum-20261216-123141).
#
# Stage 4 stops at 4500 iterations (4000 before): in that run its restart 1 kept its last
# evaluation (0.87 at 4000); resumed exactly and run on, it reached 0.93 validation at 4500
# (0.87 at 5000), and those parameters scored 90 % on test (README).
name: curriculum
seed: 0
net_preset: cpu                 # terranav_jax.nets PRESETS['cpu'] (same topology as Table I)
defaults:
  num_envs: 32
  chunk_iterations: 250
  learning_starts: 5000
  target_period: 50             # hard target copy every 50 gradient steps
  reward_scale: 0.1             # the learner sees rewards / 10 (logs and evals are raw)
  eval_episodes: 100
  # Model selection (our choice): a greedy evaluation on 100 VALIDATION episodes every 500
  # iterations, and the best one's parameters become the stage's result (the checkpoint the
  # next stages load). The final evaluation runs on separate test episodes. Why: success
  # oscillates under DQN (an earlier stage 2: 0.90 of training episodes over 96k-112k env
  # steps, 0.74 over 112k-128k).
  eval_every: 500
  select_best: true
  checkpoint_every: 500
stages:
  - name: stage1_pose           # Pose, flat_open, R1 (r_goal 500); nothing loaded
    scenario: flat_open
    modalities: [pose]
    reward: R1
    r_goal: 500
    iterations: 1500            # 48k env steps
    batch_size: 1024            # Table III
    buffer_size: 200000
    success_bar: 0.95
  - name: stage2_image          # Pose + Image, flat_obstacle, R2; pose loaded and frozen
    scenario: flat_obstacle
    modalities: [pose, image]
    reward: R2
    r_goal: 1000
    load: {pose: stage1_pose, policy: stage1_pose}   # policy: warm start (see the header)
    freeze: [pose]
    iterations: 1500            # 48k env steps (its best validation came at 1500 in every run)
    batch_size: 32              # Table III
    updates_per_iteration: 2    # replay ratio 2 x 32 / 32 = 2
    buffer_size: 50000          # ~5 kB per transition (50 x 50 float16 depth): 0.25 GB
    success_bar: 0.90
  - name: stage3_point          # Pose + Point, rugged_open, R3; pose loaded and frozen
    scenario: rugged_open
    modalities: [pose, point]
    reward: R3
    r_goal: 1000
    load: {pose: stage1_pose, policy: stage1_pose}
    freeze: [pose]
    iterations: 4500            # 144k env steps per restart: this stage is cheap (no camera)
    restarts: 2                 # two runs, the better on validation kept (see the header)
    eval_every: 250             # the greedy policy swings faster than every 500 (see the header)
    screen_episodes: 20         # a 20-episode screen first; validation only near the best (header)
    screen_margin: 0.2
    batch_size: 32
    updates_per_iteration: 2
    gamma: 0.97                 # rough terrain: a 33-step horizon, not 10 (see the header)
    n_step: 3
    r_overturn: -100
    huber_delta: 10.0           # rare large TD errors (overturns, the goal) keep their weight (header)
    buffer_size: 100000         # ~0.4 kB per transition (64 float16 points): 40 MB
    success_bar: 0.85
  - name: stage4_full           # Pose + Image + Point, rugged_obstacle, R; encoders frozen
    scenario: rugged_obstacle
    modalities: [pose, image, point]
    reward: R
    r_goal: 1000
    load: {pose: stage1_pose, image: stage2_image, point: stage3_point, policy: stage2_image}
    freeze: [pose, image, point]
    iterations: 4500            # 144k env steps per restart (restart 1 peaked at 4500: README)
    restarts: 2                 # as stage 3; affordable with the screens
    screen_episodes: 20
    screen_margin: 0.2
    batch_size: 32
    updates_per_iteration: 2
    gamma: 0.97                 # as stage 3
    n_step: 3
    r_overturn: -100
    huber_delta: 10.0           # as stage 3
    buffer_size: 50000          # ~5.4 kB per transition: 0.27 GB
    success_bar: 0.90
