"""Reproduction report: training runs and evaluations -> markdown with Tables IV-VII and figures.

    python -m terranav_jax.report RUN_OR_EVAL... [--out DIR] [--evaluate] [--window W]

Each input is ``[LABEL=]PATH``: a training run folder (``runs/<name>-<timestamp>/``), an
evaluation JSON from ``python -m terranav_jax.evaluate --json`` (with its ``.npz``), or a
folder of such JSONs. LABEL pins a run to a table row: ``separated`` / ``non_separated``
(Table IV) or a network variant (``vgg16``, ``resnet18``, ``resnet50``, ``difenet_no_lstm``,
``pose_image``, ``pose_point``, ``pose_image_point``, ``laser_only``, ``rgb_only``); without
labels, rows are matched from each run's config (see `sections.py`): the runs of
``configs/baselines/*.yaml`` (run names ``baseline_<name>``, trained by
``scripts/train_baselines.sh``) fill Table VI (flat_obstacle encoders) and Table VII (networks
trained on rugged_obstacle) ahead of other runs of the same network, the run named
``nonseparated`` is Table IV's non-separated row and a multi-stage curriculum run its separated row.

Written to DIR (default ``report/``): ``REPORT.md``, ``report.json`` (what was used),
``fig4_action_space.png``, ``fig6_separation_reward_curves.png``,
``fig7_image_encoder_reward_curves.png``, ``fig8_trajectories.png`` and ``episode.gif``
(MuJoCo-rendered, ``MUJOCO_GL=egl``). With ``--evaluate`` the report first evaluates every
checkpoint a table needs (and the ``straight`` baseline) into ``DIR/evaluations/``.
"""

from terranav_jax.report.build import FIGURES, build_report

__all__ = ["FIGURES", "build_report"]
