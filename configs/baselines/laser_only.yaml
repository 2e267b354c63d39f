# Baseline Laser-only (Tai et al. [8]): 10-beam laser scan + pose, no LSTM; Table VII
# (base/table_vii.yaml). Tai et al. train end to end; with the frozen, converged pose module of
# base/common.yaml every baseline starts from the same goal-seeking skill as ours.
#   python -m terranav_jax.train --config configs/baselines/laser_only.yaml
base: base/table_vii.yaml
name: baseline_laser_only
stages:
  - name: baseline_laser_only
    task: {modalities: [pose, laser]}
    net: {use_lstm: false}
    replay: {buffer_size: 100000}   # ~0.06 kB per transition
