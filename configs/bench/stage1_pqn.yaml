# Stage 1 (configs/stage1_pose.yaml: pose, flat_open, 256 envs) with the PQN learner
# (train/pqn.py): rollouts of 10 iterations, 4 epochs of 8 minibatches (320 transitions each),
# LayerNorm in the policy. Trains as written (102k env steps, as stage 1); timed by
#   python -m terranav_jax.benchmark --sizes '' --train --train-config configs/bench/stage1_pqn.yaml
name: stage1_pqn
seed: 0
net_preset: cpu
net: {layer_norm: true}         # PQN's stabiliser in place of a target network
stages:
  - base: ../stage1_pose.yaml#stage1_pose   # stage 1 as shipped, except the learner:
    learner: {algorithm: pqn, rollout_length: 10, epochs: 4, minibatches: 8}
