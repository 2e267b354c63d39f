# A fifth stage (not in the default curriculum): the full network (Pose + Image + Point, R) over
# a distribution of scenes, configs/scenarios/train_mixed.yaml (rugged_obstacle and five
# variations, drawn per episode), from a stage-4 result (by default the shipped model's, at 0.3 s).
# Measured at 0.1 s from the model shipped then (one-speed actions; docs/experiments.md, 2026-12-17
# evening): it gained on scattered obstacles and lost on pits, (a)-(e) pooled 0.83 against 0.86,
# so the default curriculum ends at stage 4. (Its selection is stage 4's, so it follows the
# curriculum's: that run had 20-episode screens and no screen floor.)
#   python -m terranav_jax.train --config configs/stage5_mixed.yaml [load.policy=runs/<run>/stage4_full ...]
name: stage5_mixed
seed: 0
net_preset: cpu
stages:
  - name: stage5_mixed
    base: curriculum.yaml#stage4_full   # stage 4's learner, collection and selection, except:
    task: {scenario: train_mixed}
    transfer:
      load:
        pose: models/curriculum-cpu/stage4_full
        image: models/curriculum-cpu/stage4_full
        point: models/curriculum-cpu/stage4_full
        policy: models/curriculum-cpu/stage4_full
      freeze: [pose, image, point]    # as in stage 4: only the policy (LSTM + dueling heads) trains
    collection:
      iterations: 750                 # 96k env steps of 0.3 s (128 envs)
      eps_init: 0.3                   # starts from a trained policy, not from scratch
    learner: {lr: 3.0e-4}             # fine-tuning, as stage 4 (lr 1e-3 gave the same validation at 0.1 s)
    selection: {restarts: 1, eval_every: 50, success_bar: 0.85}
