"""The per-modality encoders of Table I (pose, DifeNet image CNN, PointNet) and the laser MLP.

All encoders map a flat batch (B, ...) to features (B, F); the Q-network does the
reshaping of frames and leading dimensions. Images are NHWC.
"""

from __future__ import annotations

import functools
from typing import Callable, Sequence

import flax.linen as nn
import jax.numpy as jnp
import numpy as np


def leaky_relu(x):
    return nn.leaky_relu(x, negative_slope=0.01)  # PyTorch's default slope


@functools.lru_cache(maxsize=None)
def _adaptive_pool_matrix(size_in: int, size_out: int) -> np.ndarray:
    """PyTorch's adaptive-average-pool bins as a (size_out, size_in) averaging matrix.

    Bin i covers [floor(i * n / m), ceil((i + 1) * n / m)), so bins may overlap.
    """
    matrix = np.zeros((size_out, size_in), np.float32)
    for i in range(size_out):
        start = (i * size_in) // size_out
        end = -((-(i + 1) * size_in) // size_out)
        matrix[i, start:end] = 1.0 / (end - start)
    return matrix


def adaptive_avg_pool(x: jnp.ndarray, size: int) -> jnp.ndarray:
    """(B, H, W, C) -> (B, size, size, C), same bins as torch.nn.AdaptiveAvgPool2d."""
    height, width = x.shape[1:3]
    if (height, width) == (size, size):
        return x  # the bins are single pixels: skip two matmuls
    rows = jnp.asarray(_adaptive_pool_matrix(height, size))
    cols = jnp.asarray(_adaptive_pool_matrix(width, size))
    return jnp.einsum("ih,bhwc,jw->bijc", rows, x, cols)


class Conv(nn.Module):
    """Square conv with nn.Conv's parameters ('kernel' HWIO, 'bias') and symmetric padding,
    computed as patches and one matmul (no XLA convolution).

    Why: XLA:CPU runs a convolution (and its gradient) inside a while loop ~12x slower than at
    the top level, and the trainer runs every iteration inside `lax.scan` (measured: the
    image stage's 16 updates per iteration took 1.5 s in a scan against 0.3 s unrolled). A
    matmul in a loop keeps its speed. When stride >= kernel the windows do not overlap and the
    patches are a reshape; otherwise they are kernel^2 strided slices.
    """

    features: int
    kernel: int = 3
    stride: int = 1
    padding: int = 1
    kernel_init: Callable = nn.initializers.lecun_normal()

    @nn.compact
    def __call__(self, x):  # (B, H, W, C)
        k, s, p = self.kernel, self.stride, self.padding
        kernel = self.param("kernel", self.kernel_init, (k, k, x.shape[-1], self.features))
        bias = self.param("bias", nn.initializers.zeros, (self.features,))
        batch, height, width, channels = x.shape
        out_h, out_w = (height + 2 * p - k) // s + 1, (width + 2 * p - k) // s + 1
        if s >= k:
            x = jnp.pad(x, ((0, 0), (p, max(0, s * out_h - height - p)), (p, max(0, s * out_w - width - p)), (0, 0)))
            x = x[:, : s * out_h, : s * out_w].reshape(batch, out_h, s, out_w, s, channels)[:, :, :k, :, :k]
            patches = x.transpose(0, 1, 3, 2, 4, 5).reshape(batch, out_h, out_w, k * k * channels)
        else:
            x = jnp.pad(x, ((0, 0), (p, p), (p, p), (0, 0)))
            cols = [x[:, di:di + s * (out_h - 1) + 1:s, dj:dj + s * (out_w - 1) + 1:s] for di in range(k) for dj in range(k)]
            patches = jnp.concatenate(cols, axis=-1)  # (di, dj, c) order, as the HWIO kernel
        return patches @ kernel.reshape(k * k * channels, self.features) + bias


class MLP(nn.Module):
    """Dense layers, each followed by `activation`."""

    features: Sequence[int]
    activation: str = "leaky_relu"

    @nn.compact
    def __call__(self, x):
        act = leaky_relu if self.activation == "leaky_relu" else nn.relu
        for i, width in enumerate(self.features):
            x = act(nn.Dense(width, name=f"fc{i}")(x))
        return x


class PoseEncoder(nn.Module):
    """Table I pose module: [d, theta, v, w] -> FC 64 -> FC 128, LeakyReLU after each."""

    hidden: Sequence[int] = (64, 128)

    @nn.compact
    def __call__(self, pose):
        return MLP(self.hidden, name="mlp")(pose)


class DifeNetCNN(nn.Module):
    """Table I image module: three convs, adaptive avg pool, flatten, FC + LeakyReLU, linear."""

    channels: Sequence[int] = (64, 128, 256)
    strides: Sequence[int] = (2, 1, 1)
    kernel: int = 3
    padding: int = 1
    conv_activation: bool = True
    pool_size: int = 7
    fc: int = 4096
    features: int = 512

    @nn.compact
    def __call__(self, image):  # (B, H, W, C)
        x = image
        for i, (width, stride) in enumerate(zip(self.channels, self.strides)):
            x = Conv(width, self.kernel, stride, self.padding, name=f"conv{i}")(x)
            if self.conv_activation:
                x = leaky_relu(x)
        x = adaptive_avg_pool(x, self.pool_size)
        x = x.reshape(x.shape[0], -1)
        x = leaky_relu(nn.Dense(self.fc, name="fc")(x))
        return nn.Dense(self.features, name="out")(x)


class TNet(nn.Module):
    """PointNet's input transform: predicts a 3x3 matrix, initialised to the identity."""

    channels: Sequence[int] = (64, 128, 1024)
    fc: Sequence[int] = (512, 256)

    @nn.compact
    def __call__(self, points):  # (B, N, 3)
        x = MLP(self.channels, activation="relu", name="shared")(points)  # conv1d k1 == Dense
        x = MLP(self.fc, activation="relu", name="fc")(x.max(axis=1))
        identity = jnp.eye(3, dtype=jnp.float32).ravel()
        x = nn.Dense(9, kernel_init=nn.initializers.zeros, bias_init=lambda *_: identity, name="matrix")(x)
        return x.reshape(-1, 3, 3)


class PointNetEncoder(nn.Module):
    """Table I point module: T-Net 3x3 affine, conv1d 64/128/512 (k1, ReLU), max pool."""

    tnet_channels: Sequence[int] = (64, 128, 1024)
    tnet_fc: Sequence[int] = (512, 256)
    channels: Sequence[int] = (64, 128, 512)

    @nn.compact
    def __call__(self, points):  # (B, N, 3), vehicle frame
        transform = TNet(self.tnet_channels, self.tnet_fc, name="tnet")(points)
        x = jnp.einsum("bnc,bcd->bnd", points, transform)
        x = MLP(self.channels, activation="relu", name="shared")(x)
        return x.max(axis=1)  # order-invariant over the N points


class LaserEncoder(nn.Module):
    """Laser-only baseline [8]: the range beams -> MLP (the target goes via the pose module)."""

    hidden: Sequence[int] = (512, 512)

    @nn.compact
    def __call__(self, beams):  # (B, num_beams), already scaled
        return MLP(self.hidden, name="mlp")(beams)
