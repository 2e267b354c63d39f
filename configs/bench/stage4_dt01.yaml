# Stage 4 (configs/stage4_full.yaml: 128 envs, 16 updates of 32 an iteration) acting every 0.1 s
# instead of 0.3 s: the unit of the benchmark's older stage-4 figures (an env step of 0.1 s is 5
# physics steps, of 0.3 s 15). For timing the loop, not for training: the curriculum acts at 0.3 s.
#   python -m terranav_jax.benchmark --sizes '' --train --train-config configs/bench/stage4_dt01.yaml
name: stage4_dt01
seed: 0
net_preset: cpu
stages:
  - base: ../stage4_full.yaml#stage4_full   # stage 4 as configs/stage4_full.yaml loads it, except:
    task: {control_dt: 0.1}
