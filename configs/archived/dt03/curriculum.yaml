# FROZEN: the 0.3 s curriculum as configs/reproduce.yaml's Table VII rows were trained (row
# curriculum_dt03 and the rows that load it; docs/report/runs/): configs/curriculum.yaml at 09eb50e. A plan compares each archived run
# with its row's config and reports env-step budgets from it, so this file must not change;
# configs/curriculum.yaml is the default curriculum and may move on (tests/test_reproduce.py
# checks every archived run against its row).
#
# The default CPU curriculum (Table II): four stages in order, each loading the modules it needs
# from the stages before it, in the same run directory. `python -m terranav_jax.train` with no
# arguments runs this file; configs/stage{1..4}_*.yaml run one stage alone with the same settings.
# Why each choice, with the runs behind it: docs/experiments.md.
#
# Control period (our choice; the paper does not state one): every stage acts every 0.3 s
# (task.control_dt), each (v, w) arc held for 15 physics steps of 0.02 s. At 0.1 s the 27 arcs
# differ too little within one step for the Q head to rank them (the greedy policy's median gap
# between its best and second-best action was ~0.01 against values of ~10, and its success swung
# from one evaluation to the next); at 0.3 s every stage met its bar in a fraction of the env
# steps. Times stay those of 0.1 s steps: a scenario's max_steps (400: 40 s, 134 steps here) and
# the evaluation's stuck window. The frame stack keeps eq. 5's lags t-9, t-6, t-3, t in control
# steps (frames 0.9 s apart).
#
# Collection: one iteration = one env step of every env, then `updates_per_iteration` gradient
# steps of `batch_size`, so the replay ratio (samples per env step) is batch_size x
# updates_per_iteration / num_envs. Stages 1 and 2 step 256 / 128 envs; stages 3 and 4 step 32
# envs: the schedule that met their bars (a 128-env stage 3 at the same replay ratio learnt
# less; docs/experiments.md).
#
# Warm start (our choice; Table II loads only encoders): each later stage also loads the
# `policy` module (LSTM + dueling heads) of a stage before it; the new modality's rows of its
# input kernels start at zero (nets.load_modules), so a stage starts as the policy it builds on.
# Stage 4 reads two modalities that earlier stages added; both its restarts start from stage 3's
# policy (rough terrain, pits and its collisions), with their own training keys. (`policy` may
# list one source per restart, restart r from entry r: a restart started from stage 2's policy,
# obstacles on flat ground, was kept in 2 of 9 runs and never reached stage 4's bar on test.)
# The policy trains in every stage. Frozen encoders cost only their forward pass, once per frame.
#
# Rough terrain (stages 3 and 4; our choice against Table III's gamma = 0.9): gamma 0.97, 3-step
# returns, a -100 terminal overturn penalty and Huber delta 10 (the learner sees rewards / 10,
# so the terminal events are TD errors of 10-100; delta 1 would weigh them like a routine step).
# Stage 3's collisions (our choice against Table II's R3): every stage ends an episode when the
# depth camera's band reads < 0.8 m, which on rugged_open is a rise or a boulder ahead; R3 has
# no r_col, so such an end cost the agent only the progress it forwent. `R3+col` adds eq. 12's
# -200 on that step, as stages 2 and 4 have it (eq. 11's r_obs stays off).
#
# Model selection (select_best): a greedy evaluation on 100 validation episodes every
# `eval_every` iterations; the best one's parameters become the stage's result (the checkpoint
# later stages load); the final evaluation runs on separate test episodes. Screens, in stages
# 2-4: the validation's first 34 episodes first (34 = the evaluation program's env slots for
# 100 episodes, so a screen is one pass of the slots), and the other 66 only when the screen
# reaches screen_floor and is within screen_margin of the best; the last parameters are screened
# too (validated whole only when nothing was kept before them). The floor, 0.7, is well below every bar that follows it (0.85-0.90): parameters
# whose true success is 0.85 score under 0.7 on 34 episodes with probability 0.9 % (binomial),
# so it skips validations only of parameters that could not pass the stage. A screen or
# validation stops as soon as its outcome is decided (stop_decided, on by default: too few
# successes left possible to pass the screen or to reach the best), which keeps the same
# parameters. Restarts: K runs from the same start with their own training keys; the
# best on validation is kept. They train two at a time (selection.concurrent_restarts, in threads:
# a 32-env stage keeps about one of two CPU cores busy), with the results of one after another.
# Stages 2 and 3 load only stage 1, so they train side by side too (concurrent_stages, default 2).
# Stopping at a bar (stop_at = the stage's success bar + 0.03): a stage ends at its first
# validation with at least that success, and its restarts end with it at that iteration (the
# same iteration whatever the threads' timing). The 0.03 is headroom for the test: the best of
# many validations overestimates the kept parameters' test success.
name: curriculum
seed: 0
net_preset: cpu                 # terranav_jax.nets PRESETS['cpu'] (same topology as Table I)
defaults:
  task:
    control_dt: 0.3             # seconds an action is held (see the header)
    wheel_contact: mjx          # MJX's own 4 contacts a wheel, as this curriculum ran (mjx2 is today's default)
  collection:
    num_envs: 128
    chunk_iterations: 50        # iterations per jitted call (logs, checkpoints, evaluations between)
    checkpoint_every: 100
  learner:
    learning_starts: 5000       # env steps stored before the first update
    target_period: 50           # hard target copy every 50 gradient steps
    reward_scale: 0.1           # the learner sees rewards / 10 (logs and evals are raw)
  selection:
    eval_episodes: 100
    eval_every: 50
    select_best: true
    screen_episodes: 34         # a screen before each validation (see the header)
    screen_margin: 0.2          # validate when the screen is at least the best validation - 0.2
    screen_floor: 0.7           # ... and at least 0.7 (so a screen stops by its 11th failure)
    screen_in_validation: true  # a screen is the validation's first 34 episodes: a validation runs the other 66
stages:
  - name: stage1_pose           # Pose, flat_open, R1 (r_goal 500); nothing loaded
    task: {scenario: flat_open, modalities: [pose], reward: R1, r_goal: 500}
    collection: {num_envs: 256, iterations: 300}            # at most 77k env steps
    learner:
      batch_size: 1024          # Table III
      updates_per_iteration: 4  # replay ratio 4 x 1024 / 256 = 16
    replay: {buffer_size: 200000}
    selection:
      success_bar: 0.95
      stop_at: 0.98
      screen_episodes: 0        # no screens: here they cost more evaluation than they saved
  - name: stage2_image          # Pose + Image, flat_obstacle, R2; pose loaded and frozen
    task: {scenario: flat_obstacle, modalities: [pose, image], reward: R2, r_goal: 1000}
    transfer: {load: {pose: stage1_pose, policy: stage1_pose}, freeze: [pose]}
    collection: {iterations: 800}                           # at most 102k env steps
    learner:
      batch_size: 32            # Table III
      updates_per_iteration: 8  # replay ratio 8 x 32 / 128 = 2
    replay: {buffer_size: 50000}  # raw 50 x 50 float16 depth frames: ~5 kB per transition
    selection: {success_bar: 0.90, stop_at: 0.93}
  - name: stage3_point          # Pose + Point, rugged_open, R3 + r_col; pose loaded and frozen
    task: {scenario: rugged_open, modalities: [pose, point], reward: R3+col, r_goal: 1000,
           r_overturn: -100}    # rough terrain and its collisions (see the header)
    transfer: {load: {pose: stage1_pose, policy: stage1_pose}, freeze: [pose]}
    collection:
      num_envs: 32
      chunk_iterations: 75
      iterations: 3000          # at most 96k env steps (8.0 h of driving) per restart
      checkpoint_every: 150
    learner:
      batch_size: 32
      updates_per_iteration: 4  # replay ratio 4
      gamma: 0.97               # rough terrain (see the header)
      n_step: 3
      huber_delta: 10.0
    replay: {buffer_size: 100000}  # ~0.4 kB per transition (64 float16 points): 40 MB
    selection:
      restarts: 2               # two training keys, the better on validation kept
      eval_every: 75
      success_bar: 0.85
      stop_at: 0.88
  - name: stage4_full           # Pose + Image + Point, rugged_obstacle, R; encoders frozen
    base: "#stage3_point"       # stage 3's rough-terrain learner and collection, except:
    task: {scenario: rugged_obstacle, modalities: [pose, image, point], reward: R}
    transfer:
      load: {pose: stage1_pose, image: stage2_image, point: stage3_point,
             policy: stage3_point}  # both restarts from stage 3's policy (see the header)
      freeze: [pose, image, point]
    collection: {iterations: 1500}  # at most 48k env steps per restart
    learner: {lr: 3.0e-4}       # fine-tuning stage 3's policy (it starts at ~0.8 validation success)
    replay: {buffer_size: 100000}  # frozen encoders: the replay keeps their features (~0.7 kB per transition)
    selection: {eval_every: 150, success_bar: 0.90, stop_at: 0.93}
