# Baseline ResNet18 image encoder (first layer = DifeNet's); Table VI (base/table_vi.yaml).
#   python -m terranav_jax.train --config configs/baselines/resnet18.yaml
base: base/table_vi.yaml
name: baseline_resnet18
stages:
  - name: baseline_resnet18
    net: {image_encoder: resnet18}
