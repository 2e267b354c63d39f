# Table VI / Fig. 7: the image encoders, each trained like the curriculum's stage 2
# (flat_obstacle, R2 = r_dis + r_target + r_obs + r_col, r_goal 1000; the first layer of
# VGG16 / ResNet is DifeNet's, IV-D). The base of vgg16, resnet18, resnet50, difenet and
# difenet_no_lstm.yaml.
base: common.yaml
defaults:
  task: {scenario: flat_obstacle, modalities: [pose, image], reward: R2, r_goal: 1000}
  replay: {buffer_size: 50000}  # ~5 kB per transition (50 x 50 float16 depth): 0.25 GB
