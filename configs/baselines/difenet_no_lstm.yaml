# Baseline DifeNet without LSTM: newest frame only, MLP trunk; Table VI (base/table_vi.yaml).
#   python -m terranav_jax.train --config configs/baselines/difenet_no_lstm.yaml
base: base/table_vi.yaml
name: baseline_difenet_no_lstm
stages:
  - name: baseline_difenet_no_lstm
    net: {use_lstm: false}
