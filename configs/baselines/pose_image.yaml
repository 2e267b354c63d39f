# Baseline Pose+Image (depth images through DifeNet + LSTM); Table VII (base/table_vii.yaml).
#   python -m terranav_jax.train --config configs/baselines/pose_image.yaml
base: base/table_vii.yaml
name: baseline_pose_image
stages:
  - name: baseline_pose_image
    task: {modalities: [pose, image]}
    replay: {buffer_size: 50000}    # ~5 kB per transition: 0.25 GB
