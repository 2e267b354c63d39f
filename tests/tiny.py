"""The one tiny training config the suite shares (test_train, test_sharding, test_benchmark).

Compiles are the cost of these tests (an MJX env step inside the training chunk), so every
test that trains uses THIS config: one `chunk` program, compiled once per machine and then
read from the persistent compilation cache (and, within one pytest process, shared through
the session fixture `tiny_trainer` in conftest.py).
"""

from __future__ import annotations

import copy

CHUNK = 6
TINY = {
    "name": "tiny",
    "net": {"pose_hidden": [8, 16], "lstm_hidden": 16, "head_hidden": 16},
    "defaults": {
        "task": {
            "scenario": "flat_open",
            "scenario_overrides": {"max_steps": 12},  # short episodes: resets and episode logs happen
            "modalities": ["pose"],
            "reward": "R1",
            # the one-contact-per-wheel collider compiles faster than MJX's own (4 contacts a wheel);
            # these tests are about the learner, and the suite was at 756 s with it against 888 s
            "wheel_contact": "closest",
        },
        "collection": {
            "num_envs": 4,
            "resets_per_step": 1,  # so that some envs wait for a reset slot (valid = False rows)
            "chunk_iterations": CHUNK,
            "iterations": 2 * CHUNK,
            "checkpoint_every": CHUNK,
        },
        "learner": {"batch_size": 16, "learning_starts": 8, "target_period": 4},
        "replay": {"buffer_size": 4 * 64},
        "selection": {"eval_episodes": 0},
    },
}


def tiny_data(out_dir, **stage_changes) -> dict:
    """The tiny config as a plain dict (what a YAML file holds), with stage defaults changed:
    keys by their own names (`iterations=...`, the command line's shorthand) or as sections;
    `stages=[...]` (mappings in the same shorthand) replaces the one stage "a"."""
    from terranav_jax.train.config import merge_stage, nest_stage

    data = copy.deepcopy(TINY)
    data["out_dir"] = str(out_dir)
    data["stages"] = [nest_stage(s) for s in stage_changes.pop("stages", [{"name": "a"}])]
    data["defaults"] = merge_stage(data["defaults"], nest_stage(stage_changes))
    return data


def tiny_config(out_dir, **stage_changes):
    from terranav_jax.train.config import build_config
    from terranav_jax.train.validate import validate

    cfg = build_config(tiny_data(out_dir, **stage_changes))
    validate(cfg)
    return cfg
