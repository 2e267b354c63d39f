# Stage 4 (configs/stage4_full.yaml) with 256 envs and the PQN learner (train/pqn.py): rollouts
# of 10 iterations, 2 epochs of 16 minibatches (160 transitions each), LayerNorm in the policy.
# As configs/stage4_full.yaml, the policy starts fresh and the encoders load and stay frozen
# (the curriculum's policies have no LayerNorm). The wide PQN schedule the benchmark times,
#   python -m terranav_jax.benchmark --sizes '' --train --train-config configs/bench/stage4_pqn_256.yaml
name: stage4_pqn_256
seed: 0
net_preset: cpu
net: {layer_norm: true}
stages:
  - base: ../stage4_full.yaml#stage4_full
    collection: {num_envs: 256, iterations: 600, chunk_iterations: 50, checkpoint_every: 100}
    learner: {algorithm: pqn, rollout_length: 10, epochs: 2, minibatches: 16}
    selection: {eval_every: 100}
