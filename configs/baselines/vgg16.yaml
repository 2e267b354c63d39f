# Baseline VGG16 image encoder (first layer = DifeNet's); Table VI (base/table_vi.yaml).
#   python -m terranav_jax.train --config configs/baselines/vgg16.yaml
base: base/table_vi.yaml
name: baseline_vgg16
stages:
  - name: baseline_vgg16
    net: {image_encoder: vgg16}
