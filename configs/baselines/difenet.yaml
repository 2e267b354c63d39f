# Baseline DifeNet (ours): Pose+Image, DifeNet CNN + LSTM; Table VI (base/table_vi.yaml). No policy
# warm start (base/common.yaml), hence the report's DifeNet row is this run, not the curriculum's
# warm-started stage 2.
#   python -m terranav_jax.train --config configs/baselines/difenet.yaml
base: base/table_vi.yaml
name: baseline_difenet
stages:
  - name: baseline_difenet
