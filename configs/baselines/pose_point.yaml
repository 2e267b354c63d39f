# Baseline Pose+Point (local point cloud through PointNet); Table VII (base/table_vii.yaml).
#   python -m terranav_jax.train --config configs/baselines/pose_point.yaml
base: base/table_vii.yaml
name: baseline_pose_point
stages:
  - name: baseline_pose_point
    task: {modalities: [pose, point]}
    replay: {buffer_size: 100000}   # ~0.4 kB per transition: 40 MB
