# Baseline RGB-only (Ma et al. [19]): shaded RGB image + pose, no LSTM; Table VII (base/table_vii.yaml).
#   python -m terranav_jax.train --config configs/baselines/rgb_only.yaml
base: base/table_vii.yaml
name: baseline_rgb_only
stages:
  - name: baseline_rgb_only
    task: {modalities: [pose, rgb]}
    net: {use_lstm: false}
    replay: {buffer_size: 30000}    # ~15 kB per transition (50 x 50 x 3 float16 RGB): 0.45 GB
