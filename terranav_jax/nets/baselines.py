"""IV-B-1 baseline image encoders: VGG16, ResNet18, ResNet50 with DifeNet's first layer.

"The first layer of these three classical networks is standardized to match the first
layer of our network": the first conv is DifeNet's (64 channels, k3, s2, p1 in the paper
preset; the cpu preset's first layer there). Every encoder ends in a linear layer of
`image_features`, so the LSTM and the dueling head are the same as DifeNet's.

Departures from torchvision, all to keep the encoders stateless and small-input safe:
* no BatchNorm (DQN acts on single observations; batch statistics would need a mutable
  collection). Each residual branch's last conv starts at zero instead (torchvision's
  `zero_init_residual`), so a block starts as the identity and deep stacks stay stable;
* max pools use ceil mode ('SAME' padding), so a 13x13 cpu map is not pooled away;
* no dropout in VGG's classifier.
Widths are torchvision's times `width` (the channel multiplier), at least 1.
"""

from __future__ import annotations

import flax.linen as nn
import jax.numpy as jnp

from terranav_jax.nets.encoders import Conv, adaptive_avg_pool

VGG16_LAYOUT = (64, 64, "M", 128, 128, "M", 256, 256, 256, "M", 512, 512, 512, "M", 512, 512, 512, "M")
RESNET_STAGES = {"resnet18": ("basic", (2, 2, 2, 2)), "resnet50": ("bottleneck", (3, 4, 6, 3))}


def scaled(width: int, multiplier: float) -> int:
    return max(1, int(round(width * multiplier)))


def max_pool(x, window: int, stride: int):
    return nn.max_pool(x, (window, window), strides=(stride, stride), padding="SAME")


class FirstLayer(nn.Module):
    """DifeNet's first conv, shared by every baseline (k3, padding 1)."""

    features: int
    stride: int

    @nn.compact
    def __call__(self, x):
        return Conv(self.features, 3, self.stride, 1, name="conv")(x)


class VGG16Encoder(nn.Module):
    """13 convs (the first replaced), 5 max pools, adaptive pool, FC, FC, linear features."""

    first_features: int = 64
    first_stride: int = 2
    width: float = 1.0
    pool_size: int = 7
    fc: int = 4096
    features: int = 512

    @nn.compact
    def __call__(self, image):
        x = nn.relu(FirstLayer(self.first_features, self.first_stride, name="first")(image))
        convs = 0
        for layer in VGG16_LAYOUT[1:]:  # VGG16_LAYOUT[0] is the replaced first conv
            if layer == "M":
                x = max_pool(x, 2, 2)
            else:
                convs += 1
                x = nn.relu(Conv(scaled(layer, self.width), 3, 1, 1, name=f"conv{convs}")(x))
        x = adaptive_avg_pool(x, self.pool_size).reshape(x.shape[0], -1)
        x = nn.relu(nn.Dense(self.fc, name="fc0")(x))
        x = nn.relu(nn.Dense(self.fc, name="fc1")(x))
        return nn.Dense(self.features, name="out")(x)


class BasicBlock(nn.Module):
    features: int
    stride: int

    @nn.compact
    def __call__(self, x):
        y = nn.relu(Conv(self.features, 3, self.stride, 1, name="conv0")(x))
        y = Conv(self.features, 3, 1, 1, kernel_init=nn.initializers.zeros, name="conv1")(y)
        if x.shape[-1] != self.features or self.stride != 1:
            x = Conv(self.features, 1, self.stride, 0, name="project")(x)
        return nn.relu(x + y)


class Bottleneck(nn.Module):
    features: int  # inner width; the block outputs 4x this
    stride: int

    @nn.compact
    def __call__(self, x):
        out = 4 * self.features
        y = nn.relu(Conv(self.features, 1, 1, 0, name="conv0")(x))
        y = nn.relu(Conv(self.features, 3, self.stride, 1, name="conv1")(y))
        y = Conv(out, 1, 1, 0, kernel_init=nn.initializers.zeros, name="conv2")(y)
        if x.shape[-1] != out or self.stride != 1:
            x = Conv(out, 1, self.stride, 0, name="project")(x)
        return nn.relu(x + y)


class ResNetEncoder(nn.Module):
    """ResNet18 / ResNet50: replaced stem conv, max pool, 4 stages, global avg pool, linear."""

    depth: str = "resnet18"
    first_features: int = 64
    first_stride: int = 2
    width: float = 1.0
    features: int = 512

    @nn.compact
    def __call__(self, image):
        kind, blocks_per_stage = RESNET_STAGES[self.depth]
        block = BasicBlock if kind == "basic" else Bottleneck
        x = nn.relu(FirstLayer(self.first_features, self.first_stride, name="first")(image))
        x = max_pool(x, 3, 2)
        for stage, blocks in enumerate(blocks_per_stage):
            for b in range(blocks):
                stride = 2 if (stage > 0 and b == 0) else 1
                x = block(scaled(64 * 2**stage, self.width), stride, name=f"stage{stage}_block{b}")(x)
        x = jnp.mean(x, axis=(1, 2))
        return nn.Dense(self.features, name="out")(x)
