# Baseline ResNet50 image encoder (first layer = DifeNet's); Table VI (base/table_vi.yaml).
# ResNet50 costs ~2x DifeNet's time per chunk on this 2-core machine, so its budget is cut to
# 750 iterations: it sees fewer episodes than the other Table VI rows (the report says when the
# 0-600 span is incomplete). The same budget as the others: collection.iterations=2000.
#   python -m terranav_jax.train --config configs/baselines/resnet50.yaml
base: base/table_vi.yaml
name: baseline_resnet50
stages:
  - name: baseline_resnet50
    net: {image_encoder: resnet50}
    collection: {iterations: 750}
