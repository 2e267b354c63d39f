# Table VII at a 0.3 s control period: the default curriculum since 09eb50e (frozen as
# configs/archived/dt03/) and the other perceptions each trained as its stage 4 (its learner,
# collection, selection, restarts and budget; rugged_obstacle, reward R) on that seed's
# curriculum modules, 3 seeds, 100 fixed-seed episodes on each of the Fig. 8 scenes (a)-(e).
# The same rows as configs/reproduce.yaml's Table VII (see there for every key), every learned
# row at 0.3 s; not the 0.1 s archive's protocol, so the two plans' tables are not compared row
# by row. The non-learned rows (straight, random) are in configs/reproduce.yaml only: they act at
# 0.1 s. Tables IV-VI stay with the 0.1 s plan.
#   python -m terranav_jax.report.reproduce --plan configs/reproduce_dt03.yaml [--seeds 0] [--rows pose_point]
out: runs/reproduce-dt03
report: docs/report/dt03
archive: docs/report/dt03/runs
seeds: [0, 1, 2]
episodes_per_scene: 100
eval_seed: 0
rows:
  - name: curriculum
    config: configs/archived/dt03/curriculum.yaml
    results:
      - {table: VII, algorithm: pose_image_point, stage: stage4_full,
         note: "both stage-4 restarts start from stage 3's policy (Pose+Image: stage 2's; Pose+Point: stage 3's; Laser-, RGB-only: fresh)"}
  - name: pose_image            # through the curriculum with pose and image: stages 1, 2, then 4
    config: configs/archived/dt03/stage4_full.yaml
    overrides:
      - "modalities=[pose, image]"
      - "load={pose: '{curriculum}/stage1_pose', image: '{curriculum}/stage2_image', policy: '{curriculum}/stage2_image'}"
      - "freeze=[pose, image]"
    results: [{table: VII, algorithm: pose_image, reference: curriculum/stage4_full}]
  - name: pose_point            # through the curriculum with pose and point: stages 1, 3, then 4
    config: configs/archived/dt03/stage4_full.yaml
    overrides:
      - "modalities=[pose, point]"
      - "load={pose: '{curriculum}/stage1_pose', point: '{curriculum}/stage3_point', policy: '{curriculum}/stage3_point'}"
      - "freeze=[pose, point]"
    results: [{table: VII, algorithm: pose_point, reference: curriculum/stage4_full}]
  - name: laser_only            # Tai et al.: 10-beam laser + pose, no LSTM; the laser encoder trains
    config: configs/archived/dt03/stage4_full.yaml
    overrides:
      - "modalities=[pose, laser]"
      - "net.use_lstm=false"
      - "load={pose: '{curriculum}/stage1_pose'}"
      - "freeze=[pose]"
    results: [{table: VII, algorithm: laser_only, reference: curriculum/stage4_full}]
  - name: rgb_only              # Ma et al.: shaded RGB + pose, no LSTM; the image encoder trains
    config: configs/archived/dt03/stage4_full.yaml
    overrides:
      - "modalities=[pose, rgb]"
      - "net.use_lstm=false"
      - "load={pose: '{curriculum}/stage1_pose'}"
      - "freeze=[pose]"
      - "buffer_size=30000"     # raw 50 x 50 x 3 float16 frames, ~15 kB per transition: 0.45 GB
    results: [{table: VII, algorithm: rgb_only, reference: curriculum/stage4_full}]
