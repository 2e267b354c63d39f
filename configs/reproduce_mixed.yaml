# Tables VII and IV with stage 4 trained on `train_mixed` (configs/scenarios/train_mixed.yaml:
# rugged_obstacle, weight 2 of 7, and five variations of its placement, density, slope, scale and
# goal distance) instead of rugged_obstacle alone: every row of configs/reproduce.yaml that trains
# a stage-4 network, with that one change and nothing else (the same learner, budget, selection,
# restarts, termination rule and evaluation; tests/test_reproduce.py checks it). The curriculum's
# stages 1-3 are the same as in configs/reproduce.yaml. Not the paper's protocol (Table II trains
# stage 4 on one scene): our reading of "trained for rugged_obstacle" is trained on stage 4's scene
# distribution. The rows and keys are configs/reproduce.yaml's (see there).
#   python -m terranav_jax.report.reproduce --plan configs/reproduce_mixed.yaml [--seeds 0] [--rows pose_point]
out: runs/reproduce-mixed
report: docs/report/mixed
archive: docs/report/mixed/runs
seeds:
- 0
- 1
- 2
episodes_per_scene: 100
eval_seed: 0
rows:
- name: curriculum
  config: configs/archived/curriculum.yaml
  results:
  - table: VII
    algorithm: pose_image_point
    stage: stage4_full
    note: 'stage 4''s two restarts start from stage 2''s and stage 3''s policies (Pose+Image, Pose+Point: both from
      their one; Laser-, RGB-only: fresh); stage 4 trained on train_mixed, as every learned row here'
  - table: IV
    algorithm: separated
    stage: stage4_full
    reference: curriculum
    note: stage 4 trained on train_mixed, as every learned row here
  overrides:
  - stages.stage4_full.task.scenario=train_mixed
- name: pose_image
  config: configs/archived/stage4_full.yaml
  overrides:
  - modalities=[pose, image]
  - 'load={pose: ''{curriculum}/stage1_pose'', image: ''{curriculum}/stage2_image'', policy: ''{curriculum}/stage2_image''}'
  - freeze=[pose, image]
  - task.scenario=train_mixed
  results:
  - table: VII
    algorithm: pose_image
    reference: curriculum/stage4_full
    note: stage 4 trained on train_mixed, as every learned row here
- name: pose_point
  config: configs/archived/stage4_full.yaml
  overrides:
  - modalities=[pose, point]
  - 'load={pose: ''{curriculum}/stage1_pose'', point: ''{curriculum}/stage3_point'', policy: ''{curriculum}/stage3_point''}'
  - freeze=[pose, point]
  - task.scenario=train_mixed
  results:
  - table: VII
    algorithm: pose_point
    reference: curriculum/stage4_full
    note: stage 4 trained on train_mixed, as every learned row here
- name: laser_only
  config: configs/archived/stage4_full.yaml
  overrides:
  - modalities=[pose, laser]
  - net.use_lstm=false
  - 'load={pose: ''{curriculum}/stage1_pose''}'
  - freeze=[pose]
  - task.scenario=train_mixed
  results:
  - table: VII
    algorithm: laser_only
    reference: curriculum/stage4_full
    note: stage 4 trained on train_mixed, as every learned row here
- name: rgb_only
  config: configs/archived/stage4_full.yaml
  overrides:
  - modalities=[pose, rgb]
  - net.use_lstm=false
  - 'load={pose: ''{curriculum}/stage1_pose''}'
  - freeze=[pose]
  - buffer_size=30000
  - task.scenario=train_mixed
  results:
  - table: VII
    algorithm: rgb_only
    reference: curriculum/stage4_full
    note: stage 4 trained on train_mixed, as every learned row here
- name: nonseparated
  config: configs/archived/stage4_full.yaml
  overrides:
  - load={}
  - freeze=[]
  - iterations=12000
  - task.scenario=train_mixed
  results:
  - table: IV
    algorithm: non_separated
    reference: curriculum
    note: stage 4 trained on train_mixed, as every learned row here
- name: straight
  policy: straight
  results:
  - table: VII
    algorithm: straight
