"""DifeNet Q-network: shapes, the paper's parameter count, dueling, freezing, frame order, jit.

Real forwards run only on the cpu preset (often shrunk further); the paper preset is only
shape-evaluated (jax.eval_shape), never initialised.
"""

import dataclasses
import functools

import chex
import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from terranav_jax.nets import (
    VARIANTS,
    NetConfig,
    QNetwork,
    count_params,
    dummy_observation,
    get_preset,
    get_variant,
    init_params,
    load_modules,
    module_param_counts,
    param_shapes,
    q_values,
)
from terranav_jax.nets.encoders import Conv, PointNetEncoder, adaptive_avg_pool

A = 7  # a small action count keeps these tests independent of Algorithm 1
O0 = {"xla_backend_optimization_level": 0}  # RNG-heavy init compiles much faster at -O0
TINY = dict(num_actions=A, image_size=(26, 26), num_points=16)  # cpu preset, smaller inputs


# Random inputs come from numpy: every new shape of an eager jax.random call compiles an
# RNG kernel, which costs seconds on these CPUs.
def random_obs(cfg, batch_shape, seed=0):
    rng = np.random.default_rng(seed)
    obs = {}
    for key, zeros in dummy_observation(cfg, batch_shape).items():
        scale = {"depth": 10.0, "laser": 10.0, "points": 2.5}.get(key, 1.0)
        obs[key] = jnp.asarray(rng.uniform(0.1, scale, zeros.shape), jnp.float32)
    return obs


def fake_params(cfg, seed=0):
    """Random N(0, 1/fan_in) leaves of the right shapes, without compiling an init.

    A real `init_params` compiles one RNG kernel per leaf (seconds per network on CPU);
    shape tests do not need flax's exact initializers.
    """
    rng = np.random.default_rng(seed)
    return jax.tree.map(
        lambda s: jnp.asarray(rng.normal(size=s.shape) / np.sqrt(np.prod(s.shape[:-1]) or 1), jnp.float32),
        param_shapes(cfg),
    )


@functools.partial(jax.jit, static_argnums=0)
def q_and_intermediates(cfg, params, obs):
    q, state = QNetwork(cfg).apply({"params": params}, obs, mutable=["intermediates"])
    return q, state["intermediates"]["policy"]


@pytest.fixture(scope="module")
def full():
    """The cpu preset's Pose+Image+Point network with real parameters."""
    cfg = get_preset("cpu", num_actions=A)
    return cfg, QNetwork(cfg), init_params(cfg, jax.random.key(0))


# ---------------------------------------------------------------- shapes and dtypes


@pytest.mark.parametrize("variant", sorted(VARIANTS))
def test_every_variant_maps_batched_obs_to_q_values(variant):
    cfg = get_variant(variant, "cpu", **TINY)
    params = fake_params(cfg)
    q = q_values(cfg, params, random_obs(cfg, (2, 3)))
    chex.assert_shape(q, (2, 3, A))
    chex.assert_type(q, jnp.float32)
    chex.assert_tree_all_finite(q)
    assert set(params) == set(cfg.modalities) | {"policy"}


def test_leading_dims_are_only_flattened(full):
    cfg, _, params = full
    obs = random_obs(cfg, (1, 2))
    flat = jax.tree.map(lambda x: x[0], obs)  # batch (2,): the shape the other tests compile
    q = q_values(cfg, params, obs)
    chex.assert_shape(q, (1, 2, A))
    np.testing.assert_allclose(q[0], q_values(cfg, params, flat), rtol=1e-5, atol=1e-5)
    assert not np.allclose(q[0, 0], q[0, 1])  # different observations, different Q


def test_obs_keys_per_modality():
    cfg = get_preset("cpu", num_actions=A, modalities=("pose", "image", "point", "laser", "rgb"))
    shapes = {k: v.shape for k, v in dummy_observation(cfg, (5,)).items()}
    assert shapes == {
        "pose": (5, 4, 4),
        "depth": (5, 4, 50, 50),
        "points": (5, 64, 3),
        "laser": (5, 10),
        "rgb": (5, 50, 50, 3),
    }
    assert set(dummy_observation(get_variant("pose_point", num_actions=A))) == {"pose", "points"}


def test_observation_is_checked_against_the_config(full):
    cfg, model, params = full
    obs = dummy_observation(cfg, (2,))
    trace = lambda o: jax.eval_shape(model.apply, {"params": params}, o)  # noqa: E731
    with pytest.raises(KeyError, match="points"):
        trace({k: v for k, v in obs.items() if k != "points"})
    with pytest.raises(ValueError, match="depth"):
        trace(dict(obs, depth=jnp.zeros((2, 4, 100, 100))))  # the paper's size into the cpu net
    assert trace(dict(obs, laser=jnp.zeros((2, 10)))).shape == (2, A)  # extra keys are ignored


# ---------------------------------------------------------------- the paper preset (Table I)


def test_paper_preset_parameter_count_matches_hand_count():
    shapes = param_shapes(get_preset("paper", num_actions=21))
    dense = lambda n_in, n_out: n_in * n_out + n_out  # noqa: E731
    conv = lambda k, c_in, c_out: k * k * c_in * c_out + c_out  # noqa: E731
    pose = dense(4, 64) + dense(64, 128)  # 320 + 8,320 = 8,640
    image = (
        conv(3, 1, 64)  # 640
        + conv(3, 64, 128)  # 73,856
        + conv(3, 128, 256)  # 295,168
        + dense(256 * 7 * 7, 4096)  # 51,384,320
        + dense(4096, 512)  # 2,097,664
    )  # = 53,851,648
    tnet = dense(3, 64) + dense(64, 128) + dense(128, 1024) + dense(1024, 512) + dense(512, 256) + dense(256, 9)
    point = tnet + dense(3, 64) + dense(64, 128) + dense(128, 512)  # 799,113 + 74,624 = 873,737
    # LSTM, input 512 + 128 = 640, hidden 640: 4 gates x (input kernel + recurrent kernel + bias)
    lstm = 4 * (640 * 640 + 640 * 640 + 640)  # 3,279,360
    head_in = 640 + 512  # LSTM output, then the point features
    policy = lstm + dense(head_in, 512) + dense(512, 1) + dense(head_in, 512) + dense(512, 21)  # 4,471,318
    assert module_param_counts(shapes) == {"pose": pose, "image": image, "point": point, "policy": policy}
    assert count_params(shapes) == 59_205_343 == pose + image + point + policy
    # Table I's layer shapes
    assert shapes["image"]["conv0"]["kernel"].shape == (3, 3, 1, 64)
    assert shapes["image"]["fc"]["kernel"].shape == (256 * 7 * 7, 4096)
    assert shapes["point"]["shared"]["fc2"]["kernel"].shape == (128, 512)


def test_paper_preset_image_path_keeps_7x7_pool():
    # 100x100 -> conv s2 -> 50x50 -> 50x50 -> 50x50 -> adaptive pool 7x7 (overlapping bins)
    cfg = get_preset("paper", num_actions=21, modalities=("pose", "image"))
    out = jax.eval_shape(QNetwork(cfg).apply, {"params": param_shapes(cfg)}, dummy_observation(cfg, (3,)))
    assert out.shape == (3, 21) and out.dtype == jnp.float32


def test_default_action_count_is_the_lattice():
    from terranav_jax.actions import lattice_actions

    assert get_preset("cpu").num_actions == len(lattice_actions()) == 27  # the fastest-first set


# ---------------------------------------------------------------- building blocks


def test_adaptive_avg_pool_uses_pytorch_bins():
    # n = 5 -> m = 3: bins [0, 2), [1, 4), [3, 5) -> means of 0..4: 0.5, 2.0, 3.5
    x = jnp.arange(5.0)[None, :, None, None] * jnp.ones((1, 5, 5, 1))
    pooled = adaptive_avg_pool(x, 3)
    np.testing.assert_allclose(pooled[0, :, 0, 0], [0.5, 2.0, 3.5])
    assert adaptive_avg_pool(jnp.ones((2, 7, 7, 4)), 7).shape == (2, 7, 7, 4)


@pytest.mark.parametrize("size,kernel,stride,padding", [(50, 3, 4, 1), (13, 3, 2, 1), (51, 3, 4, 1), (9, 3, 3, 2),
                                                       (7, 3, 1, 1), (8, 1, 2, 0), (100, 3, 2, 1)])
def test_conv_matches_flax_conv(size, kernel, stride, padding):
    # our Conv is patches + one matmul (reshape when stride >= kernel, strided slices otherwise);
    # it must equal nn.Conv (XLA's convolution)
    x = jnp.asarray(np.random.default_rng(1).normal(size=(2, size, size + 1, 3)), jnp.float32)
    ours, reference = Conv(5, kernel, stride, padding), nn.Conv(5, (kernel, kernel), stride, padding=padding)
    variables = jax.tree.map(
        lambda s: jnp.asarray(np.random.default_rng(0).normal(size=s.shape), jnp.float32),
        jax.eval_shape(ours.init, jax.random.key(0), x),
    )
    chex.assert_trees_all_equal_shapes(variables, jax.eval_shape(reference.init, jax.random.key(0), x))
    np.testing.assert_allclose(jax.jit(ours.apply)(variables, x), jax.jit(reference.apply)(variables, x), atol=1e-5)


def test_pointnet_is_order_invariant_and_tnet_starts_at_identity():
    encoder = PointNetEncoder((8, 16), (8,), (8, 16))
    points = jnp.asarray(np.random.default_rng(0).normal(size=(2, 32, 3)), jnp.float32)
    params = jax.jit(encoder.init, compiler_options=O0)(jax.random.key(1), points)
    apply = jax.jit(encoder.apply)
    shuffled = points[:, np.random.default_rng(2).permutation(32)]
    np.testing.assert_allclose(apply(params, shuffled), apply(params, points), rtol=1e-5, atol=1e-6)
    np.testing.assert_array_equal(params["params"]["tnet"]["matrix"]["bias"], np.eye(3).ravel())
    np.testing.assert_array_equal(params["params"]["tnet"]["matrix"]["kernel"], 0.0)


def test_baselines_share_difenets_first_layer_and_head():
    difenet = param_shapes(get_variant("pose_image", "cpu", num_actions=A))
    for variant in ("vgg16", "resnet18", "resnet50"):
        shapes = param_shapes(get_variant(variant, "cpu", num_actions=A))
        assert shapes["image"]["first"]["conv"]["kernel"].shape == difenet["image"]["conv0"]["kernel"].shape
        chex.assert_trees_all_equal_shapes_and_dtypes(shapes["policy"], difenet["policy"])
    paper_vgg = param_shapes(get_variant("vgg16", "paper", num_actions=A))
    assert paper_vgg["image"]["first"]["conv"]["kernel"].shape == (3, 3, 1, 64)
    rgb = param_shapes(get_variant("rgb_only", "cpu", num_actions=A))
    assert rgb["rgb"]["conv0"]["kernel"].shape == (3, 3, 3, 8)  # RGB through DifeNet's CNN
    laser = param_shapes(get_variant("laser_only", "cpu", num_actions=A))
    assert laser["laser"]["mlp"]["fc0"]["kernel"].shape == (10, 64)


# ---------------------------------------------------------------- dueling head


def test_dueling_head_removes_the_mean_advantage(full):
    cfg, _, params = full
    obs = random_obs(cfg, (2,))
    q, inter = q_and_intermediates(cfg, params, obs)
    (value,), (advantage,) = inter["state_value"], inter["advantages"]
    assert not np.allclose(advantage.mean(-1), 0.0)  # so the test below can fail
    np.testing.assert_allclose(q - q.mean(-1, keepdims=True), advantage - advantage.mean(-1, keepdims=True), atol=1e-5)
    np.testing.assert_allclose(q.mean(-1), value[:, 0], atol=1e-5)
    # a constant added to every advantage leaves Q unchanged
    shifted = jax.tree.map(lambda x: x, params)
    shifted["policy"]["advantage"]["bias"] = params["policy"]["advantage"]["bias"] + 3.0
    np.testing.assert_allclose(q_values(cfg, shifted, obs), q, atol=1e-4)


def test_load_modules_copies_named_modules_and_rejects_mismatches(full):
    cfg, _, params = full
    pose_only = fake_params(dataclasses.replace(cfg, modalities=("pose",)), seed=7)
    loaded = load_modules(params, pose_only, ["pose"])
    chex.assert_trees_all_equal(loaded["pose"], pose_only["pose"])
    chex.assert_trees_all_equal(loaded["image"], params["image"])
    assert not np.allclose(params["pose"]["mlp"]["fc0"]["kernel"], pose_only["pose"]["mlp"]["fc0"]["kernel"])
    with pytest.raises(KeyError, match="image"):
        load_modules(params, pose_only, ["image"])
    with pytest.raises(KeyError, match="nope"):
        load_modules(params, params, ["nope"])
    wider = param_shapes(dataclasses.replace(cfg, pose_hidden=(32, 128)))
    with pytest.raises(ValueError, match="pose"):
        load_modules(params, wider, ["pose"])
    vgg = param_shapes(get_variant("vgg16", "cpu", num_actions=A))
    with pytest.raises(ValueError, match="names differ"):
        load_modules(params, vgg, ["image"])


def test_policy_loaded_from_fewer_modalities_starts_as_the_source_policy(full):
    """Curriculum warm start: a pose-only policy widened into pose+image+point (zero rows
    for the new features) gives the pose-only network's Q-values, whatever the images."""
    cfg, _, params = full
    pose_cfg = dataclasses.replace(cfg, modalities=("pose",))
    pose_params = fake_params(pose_cfg, seed=3)
    loaded = load_modules(params, pose_params, ["pose", "policy"])
    obs = random_obs(cfg, (5,), seed=4)
    q_full = QNetwork(cfg).apply({"params": loaded}, obs)
    q_pose = QNetwork(pose_cfg).apply({"params": pose_params}, {"pose": obs["pose"]})
    chex.assert_trees_all_close(q_full, q_pose, atol=1e-5)
    # the new rows are zero and the rest is the source's
    ii = loaded["policy"]["lstm"]["ii"]["kernel"]
    src_rows = pose_params["policy"]["lstm"]["ii"]["kernel"].shape[0]
    np.testing.assert_array_equal(ii[-src_rows:], pose_params["policy"]["lstm"]["ii"]["kernel"])
    assert not np.any(ii[:-src_rows])
    # and the widened rows get gradients, so the policy can learn to use the new features
    grads = jax.grad(lambda p: QNetwork(cfg).apply({"params": p}, obs).sum())(loaded)
    assert np.abs(grads["policy"]["lstm"]["ii"]["kernel"][:-src_rows]).sum() > 0
    # encoders are never widened
    wider = fake_params(dataclasses.replace(cfg, pose_hidden=(32, 128)))
    with pytest.raises(ValueError, match="pose"):
        load_modules(params, wider, ["pose"])


# ---------------------------------------------------------------- frame order (eqs. 17-18)


def test_lstm_runs_over_frames_earliest_to_latest(full):
    cfg, model, params = full
    obs = random_obs(cfg, (2,))
    q, inter = q_and_intermediates(cfg, params, obs)
    (frames,), (trunk,) = inter["frame_features"], inter["trunk"]

    # LSTM input step 0 is Omega_1 = (M, P) of the OLDEST frame (t-9): obs index 0
    encode_frame = jax.jit(
        lambda p, depth, pose: jnp.concatenate(
            [
                model.apply({"params": p}, depth[..., None] / cfg.depth_scale, method=lambda m, x: m.image(x)),
                model.apply({"params": p}, pose, method=lambda m, x: m.pose(x)),
            ],
            -1,
        )
    )
    np.testing.assert_allclose(frames[:, 0], encode_frame(params, obs["depth"][:, 0], obs["pose"][:, 0]), atol=1e-5)
    np.testing.assert_allclose(frames[:, 3], encode_frame(params, obs["depth"][:, 3], obs["pose"][:, 3]), atol=1e-5)

    # re-running the LSTM cell by hand over steps 0..3 from zeros reproduces its output;
    # the reversed order does not
    cell = nn.OptimizedLSTMCell(cfg.lstm_hidden)

    @functools.partial(jax.jit, static_argnums=0)
    def run(order, cell_params, frames):
        zeros = jnp.zeros((2, cfg.lstm_hidden))
        carry = (zeros, zeros)
        for t in order:
            carry, h = cell.apply({"params": cell_params}, carry, frames[:, t])
        return h

    np.testing.assert_allclose(run((0, 1, 2, 3), params["policy"]["lstm"], frames), trunk, rtol=1e-5, atol=1e-5)
    assert not np.allclose(run((3, 2, 1, 0), params["policy"]["lstm"], frames), trunk, atol=1e-3)

    # swapping the oldest and newest frames changes Q
    swapped = dict(obs, pose=obs["pose"][:, [3, 1, 2, 0]], depth=obs["depth"][:, [3, 1, 2, 0]])
    assert not np.allclose(q_values(cfg, params, swapped), q, atol=1e-4)


def test_without_lstm_only_the_newest_frame_matters():
    cfg = get_variant("difenet_no_lstm", "cpu", **TINY)
    params = fake_params(cfg)
    obs = random_obs(cfg, (2,))
    q = q_values(cfg, params, obs)
    older = dict(obs, pose=obs["pose"].at[:, :3].set(0.0), depth=obs["depth"].at[:, :3].set(5.0))
    np.testing.assert_array_equal(q_values(cfg, params, older), q)
    newest = dict(obs, pose=obs["pose"].at[:, 3].set(0.0))
    assert not np.allclose(q_values(cfg, params, newest), q)


# ---------------------------------------------------------------- jit


def test_jit_does_not_retrace_for_new_values_or_equal_configs():
    cfg = get_preset("cpu", **TINY)
    params = fake_params(cfg)

    @chex.assert_max_traces(n=1)
    def forward(config, p, obs):
        return QNetwork(config).apply({"params": p}, obs)

    jitted = jax.jit(forward, static_argnums=0)
    chex.clear_trace_counter()
    for seed in range(3):  # new values, and a config rebuilt from scratch each time
        same_cfg = get_preset("cpu", **dict(TINY, pose_hidden=[32, 64]))  # list -> tuple
        jitted(same_cfg, params, random_obs(cfg, (2,), seed)).block_until_ready()
    assert hash(same_cfg) == hash(cfg) and same_cfg == cfg


# ---------------------------------------------------------------- config


def test_config_is_validated_and_canonical():
    cfg = NetConfig(modalities=["point", "pose"], num_actions=A)
    assert cfg.modalities == ("pose", "point")
    with pytest.raises(ValueError, match="pose"):
        NetConfig(modalities=("image",), num_actions=A)
    with pytest.raises(ValueError, match="unknown"):
        NetConfig(modalities=("pose", "sonar"), num_actions=A)
    with pytest.raises(ValueError, match="image_encoder"):
        NetConfig(image_encoder="alexnet", num_actions=A)
    with pytest.raises(KeyError):
        get_preset("gpu")
    assert get_preset("paper", num_actions=A) == NetConfig(num_actions=A)
