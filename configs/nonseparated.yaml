# Table IV baseline: no modal separation and no curriculum. Pose + Image + Point train together,
# from scratch (nothing loaded, nothing frozen), on rugged_obstacle (reward R) with stage 4's
# learner (its lr 3e-4 too: the same learner as the row it is compared with), collection, control period and selection, for the whole curriculum's budget: 2 restarts x
# 1,850 iterations x 128 envs = 473,600 env steps, at least the sum over configs/curriculum.yaml's
# stages (76,800 + 102,400 + 2 x 96,000 + 2 x 48,000 = 467,200).
# Like the curriculum's stages it ends earlier at a validation of stop_at (0.93, stage 4's).
# (configs/reproduce.yaml's Table IV row is this on the archived curriculum: 12,000 iterations
# against its 755,200.)
#   python -m terranav_jax.train --config configs/nonseparated.yaml
name: nonseparated
seed: 0
net_preset: cpu
stages:
  - name: nonseparated
    base: curriculum.yaml#stage4_full   # the curriculum's stage 4, except:
    transfer: {load: {}, freeze: []}
    collection: {iterations: 1850}
