# FROZEN: the protocol of the reproduction plans' archived runs (configs/reproduce.yaml,
# configs/reproduce_mixed.yaml; docs/report/runs/, docs/report/mixed/runs/), as they were
# trained. A plan compares each archived run with its row's config and reports env-step budgets
# from it, so this file must not change; configs/curriculum.yaml is the default curriculum and
# may move on (tests/test_reproduce.py checks every archived run against its row).
#
# The CPU curriculum of the archive (Table II): four stages in order, each loading the modules it
# needs from the stages before it, in the same run directory; stage2_image.yaml and
# stage4_full.yaml here are its stages alone, as the plans' rows train them.
# Why each choice, with the runs behind it: docs/experiments.md.
#
# Collection: one iteration = one env step of every env, then `updates_per_iteration` gradient
# steps of `batch_size`, so the replay ratio (samples per env step) is batch_size x
# updates_per_iteration / num_envs. Stages 1 and 2 step 256 / 128 envs; stages 3 and 4 step 32
# envs: the schedule that met their bars (a 128-env stage 3 at the same replay ratio learnt far
# less; docs/experiments.md).
#
# Warm start (our choice; Table II loads only encoders): each later stage also loads the
# `policy` module (LSTM + dueling heads) of a stage before it; the new modality's rows of its
# input kernels start at zero (nets.load_modules), so a stage starts as the policy it builds on.
# Stage 4 reads two modalities that earlier stages added, and its two restarts start one from
# each of those stages' policies (`policy: [stage2_image, stage3_point]`, restart r from entry r):
# stage 2's has seen obstacles, stage 3's rough terrain and pits, and which start learns pits is
# a draw of the run; validation keeps the better restart.
# The policy trains in every stage. Frozen encoders cost only their forward pass, once per frame.
#
# Rough terrain (stages 3 and 4; our choice against Table III's gamma = 0.9): gamma 0.97, 3-step
# returns, a -100 terminal overturn penalty and Huber delta 10 (the learner sees rewards / 10,
# so the terminal events are TD errors of 10-100; delta 1 would weigh them like a routine step).
#
# Model selection (select_best): a greedy evaluation on 100 validation episodes every
# `eval_every` iterations; the best one's parameters become the stage's result (the checkpoint
# later stages load); the final evaluation runs on separate test episodes. Screens: a
# 20-episode screen first, and the validation only when the screen is within screen_margin of
# the best. A screen or validation stops as soon as its outcome is decided (stop_decided, on by
# default: too few successes left possible to pass the screen or to reach the best), which keeps
# the same parameters. Restarts: K runs from the same start with their own training keys; the
# best on validation is kept. They train two at a time (selection.concurrent_restarts, in threads:
# a 32-env stage keeps about one of two CPU cores busy), with the results of one after another.
# Stages 2 and 3 load only stage 1, so they train side by side too (concurrent_stages, default 2).
name: curriculum
seed: 0
net_preset: cpu                 # terranav_jax.nets PRESETS['cpu'] (same topology as Table I)
defaults:
  task:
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
stages:
  - name: stage1_pose           # Pose, flat_open, R1 (r_goal 500); nothing loaded
    task: {scenario: flat_open, modalities: [pose], reward: R1, r_goal: 500}
    collection: {num_envs: 256, iterations: 400}            # 102k env steps
    learner:
      batch_size: 1024          # Table III
      updates_per_iteration: 4  # replay ratio 4 x 1024 / 256 = 16
    replay: {buffer_size: 200000}
    selection: {success_bar: 0.95}
  - name: stage2_image          # Pose + Image, flat_obstacle, R2; pose loaded and frozen
    task: {scenario: flat_obstacle, modalities: [pose, image], reward: R2, r_goal: 1000}
    transfer: {load: {pose: stage1_pose, policy: stage1_pose}, freeze: [pose]}
    collection: {iterations: 600}                           # 77k env steps
    learner:
      batch_size: 32            # Table III
      updates_per_iteration: 8  # replay ratio 8 x 32 / 128 = 2
    replay: {buffer_size: 50000}  # raw 50 x 50 float16 depth frames: ~5 kB per transition
    selection: {success_bar: 0.90}
  - name: stage3_point          # Pose + Point, rugged_open, R3; pose loaded and frozen
    task: {scenario: rugged_open, modalities: [pose, point], reward: R3, r_goal: 1000,
           r_overturn: -100}    # rough terrain (see the header)
    transfer: {load: {pose: stage1_pose, policy: stage1_pose}, freeze: [pose]}
    collection:
      num_envs: 32
      chunk_iterations: 250
      iterations: 4500          # 144k env steps per restart
      checkpoint_every: 500
    learner:
      batch_size: 32
      updates_per_iteration: 2  # replay ratio 2
      gamma: 0.97               # rough terrain (see the header)
      n_step: 3
      huber_delta: 10.0
    replay: {buffer_size: 100000}  # ~0.4 kB per transition (64 float16 points): 40 MB
    selection:
      restarts: 2               # two training keys, the better on validation kept
      eval_every: 250
      screen_episodes: 20
      screen_margin: 0.2
      success_bar: 0.85
  - name: stage4_full           # Pose + Image + Point, rugged_obstacle, R; encoders frozen
    base: "#stage3_point"       # stage 3's rough-terrain learner and collection, except:
    task: {scenario: rugged_obstacle, modalities: [pose, image, point], reward: R}
    transfer:
      load: {pose: stage1_pose, image: stage2_image, point: stage3_point,
             policy: [stage2_image, stage3_point]}  # restart 0 from stage 2's policy, restart 1 from stage 3's
      freeze: [pose, image, point]
    replay: {buffer_size: 100000}  # frozen encoders: the replay keeps their features (~0.7 kB per transition)
    selection: {eval_every: 500, success_bar: 0.90}
