# Table IV baseline: no modal separation and no curriculum. Pose + Image + Point train together,
# from scratch, on the hardest scene (rugged_obstacle, reward R). Same budget as stage 4.
#   python -m terranav_jax.train --config configs/nonseparated.yaml
name: nonseparated
seed: 0
net_preset: cpu
stages:
  - name: nonseparated
    task: {scenario: rugged_obstacle, modalities: [pose, image, point], reward: R, r_goal: 1000}
    collection: {num_envs: 32, iterations: 3000, chunk_iterations: 250, checkpoint_every: 500}
    learner: {batch_size: 32, updates_per_iteration: 2, learning_starts: 5000, target_period: 50,
              reward_scale: 0.1}
    replay: {buffer_size: 50000}
    selection: {eval_episodes: 100, success_bar: 0.90}
