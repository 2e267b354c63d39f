# The reproduction plan: every learned row of Tables IV-VII, each trained through the
# same learner as the curriculum stage it is compared with, with at least that stage's env-step
# budget (checked before anything trains), over every seed; then 100 fixed-seed episodes per
# scene for every row and seed (the same worlds for all), pooled into results.json and
# RESULTS.md with their spread over seeds (terranav_jax/report/plan.py, results.py).
#   python -m terranav_jax.report.reproduce [--seeds 0] [--rows pose_point] [--dry-run]
#
# Two curricula, two control periods, each table within one: Tables IV-VI are the archive's
# curriculum acting every 0.1 s (configs/archived/, row `curriculum`) and the rows compared with
# it; Table VII is the curriculum of 09eb50e acting every 0.3 s (configs/archived/dt03/, row
# `curriculum_dt03`) and every other perception trained as its stage 4, the straight policy at
# 0.3 s too. results.json and RESULTS.md give every row's control period (`control_dt`).
#
# Keys: out (run folders <out>/<row>-s<seed>/ and <out>/evaluations/), report (where results.json
# and RESULTS.md go), archive (where each finished row is kept in small form for a fresh checkout:
# its logs, evaluations and the parameters other rows load; report/archive.py), seeds, episodes_per_scene, eval_seed (the evaluation worlds' seed), scenes
# (default evaluation scenes: the test scenes (a)-(e)), rows. A row: name, config (a training
# config) or policy (straight / random: no training; control_dt: the seconds between its actions,
# EnvConfig's 0.1 s by default), overrides (key=value as on the train
# command line; {row} is that earlier row's run folder at the same seed), results (table IV / V /
# VI / VII, algorithm (the table's row key), stage (default: the run's last), note (how this row
# was trained differently from the rows it is compared with: shown in its table), scenes, protocol
# (fixed_seed, random or centreline; default fixed_seed), episodes (default episodes_per_scene;
# Table V's rows default to the paper's scene, protocol and episodes), reference: the run '<row>'
# or stage '<row>/<stage>' whose budget this one must reach).
out: runs/reproduce
report: docs/report
archive: docs/report/runs
seeds: [0, 1, 2]
episodes_per_scene: 100
eval_seed: 0
rows:
  # The archive's curriculum (Table II, every stage at 0.1 s): DifeNet of Table VI (its stage 2),
  # the separated row of Table IV, the stages of Table V.
  - name: curriculum
    config: configs/archived/curriculum.yaml
    results:
      - {table: VI, algorithm: pose_image, stage: stage2_image, scenes: [flat_obstacle]}
      - {table: IV, algorithm: separated, stage: stage4_full, reference: curriculum}  # the whole run's budget
      # Table V: each stage on the scene that adds its modality, beside the pose stage there
      # (scene, protocol and episodes default to the paper's for the row)
      - {table: V, algorithm: pose_flat_open, stage: stage1_pose}
      - {table: V, algorithm: pose_flat_obstacle, stage: stage1_pose}
      - {table: V, algorithm: pose_image_flat_obstacle, stage: stage2_image}
      - {table: V, algorithm: pose_rugged_open, stage: stage1_pose}
      - {table: V, algorithm: pose_point_rugged_open, stage: stage3_point}

  # Table VII, every row acting every 0.3 s: the 0.3 s curriculum (configs/curriculum.yaml at
  # 09eb50e, frozen as configs/archived/dt03/) as Pose+Image+Point, and the other perceptions each
  # as its stage 4 (its learner, collection, selection and restarts; rugged_obstacle, reward R) on
  # that seed's curriculum modules.
  - name: curriculum_dt03
    config: configs/archived/dt03/curriculum.yaml
    results:
      - {table: VII, algorithm: pose_image_point, stage: stage4_full,
         note: "both stage-4 restarts start from stage 3's policy (Pose+Image: stage 2's; Pose+Point: stage 3's; Laser-, RGB-only: fresh)"}
  - name: pose_image            # through the curriculum with pose and image: stages 1, 2, then 4
    config: configs/archived/dt03/stage4_full.yaml
    overrides:
      - "modalities=[pose, image]"
      - "load={pose: '{curriculum_dt03}/stage1_pose', image: '{curriculum_dt03}/stage2_image', policy: '{curriculum_dt03}/stage2_image'}"
      - "freeze=[pose, image]"
    results: [{table: VII, algorithm: pose_image, reference: curriculum_dt03/stage4_full}]
  - name: pose_point            # through the curriculum with pose and point: stages 1, 3, then 4
    config: configs/archived/dt03/stage4_full.yaml
    overrides:
      - "modalities=[pose, point]"
      - "load={pose: '{curriculum_dt03}/stage1_pose', point: '{curriculum_dt03}/stage3_point', policy: '{curriculum_dt03}/stage3_point'}"
      - "freeze=[pose, point]"
    results: [{table: VII, algorithm: pose_point, reference: curriculum_dt03/stage4_full}]
  - name: laser_only            # Tai et al.: 10-beam laser + pose, no LSTM; the laser encoder trains
    config: configs/archived/dt03/stage4_full.yaml
    overrides:
      - "modalities=[pose, laser]"
      - "net.use_lstm=false"
      - "load={pose: '{curriculum_dt03}/stage1_pose'}"
      - "freeze=[pose]"
    results: [{table: VII, algorithm: laser_only, reference: curriculum_dt03/stage4_full}]
  - name: rgb_only              # Ma et al.: shaded RGB + pose, no LSTM; the image encoder trains
    config: configs/archived/dt03/stage4_full.yaml
    overrides:
      - "modalities=[pose, rgb]"
      - "net.use_lstm=false"
      - "load={pose: '{curriculum_dt03}/stage1_pose'}"
      - "freeze=[pose]"
      - "buffer_size=30000"     # raw 50 x 50 x 3 float16 frames, ~15 kB per transition: 0.45 GB
    results: [{table: VII, algorithm: rgb_only, reference: curriculum_dt03/stage4_full}]

  # Table VI: the image encoders, each as the curriculum's stage 2 (flat_obstacle, R2) on that
  # seed's stage-1 pose module (and, with an LSTM, its policy, as stage 2 loads it).
  - name: vgg16
    config: configs/archived/stage2_image.yaml
    overrides: ["net.image_encoder=vgg16", "load={pose: '{curriculum}/stage1_pose', policy: '{curriculum}/stage1_pose'}"]
    results: [{table: VI, algorithm: vgg16, scenes: [flat_obstacle], reference: curriculum/stage2_image}]
  - name: resnet18
    config: configs/archived/stage2_image.yaml
    overrides: ["net.image_encoder=resnet18", "load={pose: '{curriculum}/stage1_pose', policy: '{curriculum}/stage1_pose'}"]
    results: [{table: VI, algorithm: resnet18, scenes: [flat_obstacle], reference: curriculum/stage2_image}]
  - name: resnet50
    config: configs/archived/stage2_image.yaml
    overrides: ["net.image_encoder=resnet50", "load={pose: '{curriculum}/stage1_pose', policy: '{curriculum}/stage1_pose'}"]
    results: [{table: VI, algorithm: resnet50, scenes: [flat_obstacle], reference: curriculum/stage2_image}]
  - name: difenet_no_lstm       # no LSTM: the curriculum's policy cannot be loaded
    config: configs/archived/stage2_image.yaml
    overrides: ["net.use_lstm=false", "load={pose: '{curriculum}/stage1_pose'}"]
    results: [{table: VI, algorithm: difenet_no_lstm, scenes: [flat_obstacle], reference: curriculum/stage2_image}]

  # Table IV: no modal separation and no curriculum: the full network from scratch on
  # rugged_obstacle with stage 4's learner and the whole curriculum's budget (2 restarts x 12,000 x 32 = 768k env steps; the curriculum: 755k).
  - name: nonseparated
    config: configs/archived/stage4_full.yaml
    overrides: ["load={}", "freeze=[]", "iterations=12000"]
    results: [{table: IV, algorithm: non_separated, reference: curriculum}]

  # No training: drives straight at the goal (a floor for Table VII), at Table VII's 0.3 s.
  - name: straight
    policy: straight
    control_dt: 0.3
    results: [{table: VII, algorithm: straight}]
