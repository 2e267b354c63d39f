# Table VII row Pose+Image+Point (ours): the curriculum's final network at the Table VII
# baseline budget (base/table_vii.yaml). It loads exactly what stage4_full loads (the policy warm
# start from stage 2 included): pose, image and point modules from the curriculum's stages 1-3,
# frozen; only the policy trains on rugged_obstacle (R). Without this run the report fills the
# row from the curriculum's own stage4_full (its budget differs). The encoders were trained on
# the earlier scenes, as the paper's method prescribes; the other Table VII rows train their
# encoder here from scratch with the same budget.
#   python -m terranav_jax.train --config configs/baselines/pose_image_point.yaml
base: base/table_vii.yaml
name: baseline_pose_image_point
stages:
  - name: baseline_pose_image_point
    task: {modalities: [pose, image, point]}
    transfer:
      load:                     # as stage4_full loads them
        pose: runs/curriculum-latest/stage1_pose
        image: runs/curriculum-latest/stage2_image
        point: runs/curriculum-latest/stage3_point
        policy: runs/curriculum-latest/stage2_image
      freeze: [pose, image, point]
    replay: {buffer_size: 50000}    # ~5.4 kB per transition: 0.27 GB
