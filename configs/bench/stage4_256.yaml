# Stage 4 (configs/stage4_full.yaml) with 256 envs and the same replay ratio (16 updates of 32
# per iteration: 16 x 32 / 256 = 2): the wide schedule the benchmark times,
#   python -m terranav_jax.benchmark --sizes '' --train --train-config configs/bench/stage4_256.yaml
# It trains too (same loads as stage4_full.yaml), but the curriculum's stage 4 is 128 envs at replay ratio 4.
name: stage4_256
seed: 0
net_preset: cpu
stages:
  - base: ../stage4_full.yaml#stage4_full   # stage 4 as configs/stage4_full.yaml loads it, except:
    collection:
      num_envs: 256
      iterations: 800           # 205k env steps per restart
      chunk_iterations: 50
      checkpoint_every: 100
    learner: {updates_per_iteration: 16}   # replay ratio 16 x 32 / 256 = 2
    selection: {eval_every: 50}
