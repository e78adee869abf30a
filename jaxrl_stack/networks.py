"""Flax modules shared by the agents."""
from __future__ import annotations

import functools
from typing import Any, Callable, Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np


def activation(name: str) -> Callable:
    choices = {"relu": nn.relu, "elu": nn.elu, "mish": lambda x: x * jnp.tanh(nn.softplus(x)), "tanh": jnp.tanh,
               "silu": nn.silu, "gelu": nn.gelu}
    if name not in choices:
        raise ValueError(f"unknown activation {name!r}; valid: {', '.join(sorted(choices))}")
    return choices[name]


class MLP(nn.Module):
    """Dense layers with an optional LayerNorm before each activation; a linear head of `out_dim`."""

    hidden: Sequence[int]
    out_dim: int
    act: str = "relu"
    layer_norm: bool = False
    out_init_scale: float = 1.0
    hidden_init: Callable = nn.linear.default_kernel_init  # Flax's lecun-normal unless given

    @nn.compact
    def __call__(self, x):
        f = activation(self.act)
        for width in self.hidden:
            x = nn.Dense(width, kernel_init=self.hidden_init)(x)
            if self.layer_norm:
                x = nn.LayerNorm()(x)
            x = f(x)
        init = nn.initializers.variance_scaling(self.out_init_scale, "fan_avg", "uniform")
        return nn.Dense(self.out_dim, kernel_init=init)(x)


KERNEL_GRADS = ("auto", "xla", "patches")
kernel_grad = "auto"
"""How `conv` differentiates its kernel: "xla", XLA's own backward convolution; "patches", the image
patches (lax.conv_general_dilated_patches) contracted with the output's cotangent, one matrix product;
"auto", patches on a CPU and XLA's elsewhere. Read when a program is traced, so a benchmark can set it
between two programs. Why: inside a loop body (the scan of the training program) XLA:CPU runs the
kernel's backward convolution tens of times slower than outside one (jax-ml/jax#12868), and the
training program runs every update inside one; a matrix product does not slow down there. The input's
gradient is XLA's either way."""

_NHWC = ("NHWC", "HWIO", "NHWC")


def conv(lhs, rhs, window_strides, padding, lhs_dilation=None, rhs_dilation=None, dimension_numbers=None,
         feature_group_count=1, batch_group_count=1, precision=None, preferred_element_type=None):
    """lax.conv_general_dilated, whose kernel gradient follows `kernel_grad` (flax's nn.Conv takes it as
    `conv_general_dilated`). The patches form covers ungrouped, undilated 2-D NHWC convolutions, those of
    this module; any other goes to XLA's."""
    plain = functools.partial(jax.lax.conv_general_dilated, window_strides=window_strides, padding=padding,
                              lhs_dilation=lhs_dilation, rhs_dilation=rhs_dilation,
                              dimension_numbers=dimension_numbers, feature_group_count=feature_group_count,
                              batch_group_count=batch_group_count, precision=precision,
                              preferred_element_type=preferred_element_type)
    if kernel_grad not in KERNEL_GRADS:
        raise ValueError(f"networks.kernel_grad={kernel_grad!r} is not valid; valid: {', '.join(KERNEL_GRADS)}")
    patches = kernel_grad == "patches" or (kernel_grad == "auto" and jax.default_backend() == "cpu")
    simple = (lhs.ndim == 4 and feature_group_count == 1 and batch_group_count == 1
              and all(d in (None, 1) for d in tuple(lhs_dilation or ()) + tuple(rhs_dilation or ()))
              and jax.lax.conv_dimension_numbers(lhs.shape, rhs.shape, dimension_numbers)
              == jax.lax.conv_dimension_numbers(lhs.shape, rhs.shape, _NHWC))
    if not (patches and simple):
        return plain(lhs, rhs)

    @jax.custom_vjp
    def f(lhs, rhs):
        return plain(lhs, rhs)

    def forward(lhs, rhs):
        return plain(lhs, rhs), (lhs, rhs)

    def backward(residuals, g):
        lhs, rhs = residuals
        d_lhs = jax.vjp(lambda x: plain(x, rhs), lhs)[1](g)[0]
        kh, kw, c_in, c_out = rhs.shape
        cols = jax.lax.conv_general_dilated_patches(lhs, (kh, kw), window_strides, padding,
                                                    dimension_numbers=_NHWC, precision=precision)
        d_rhs = jnp.einsum("nyxp,nyxo->po", cols, g.astype(cols.dtype), precision=precision)
        d_rhs = d_rhs.reshape(c_in, kh, kw, c_out).transpose(1, 2, 0, 3)  # patches: channel-major
        return d_lhs, d_rhs.astype(rhs.dtype)

    f.defvjp(forward, backward)
    return f(lhs, rhs)


def _conv_levels(size: int) -> int:
    """Stride-2 stages that take a square image of `size` down to 4x4."""
    levels = max(0, (size // 4).bit_length() - 1)
    if levels < 1 or size != 4 * 2 ** levels:
        raise ValueError(f"conv encoder/decoder need square images of side 4 * 2^k, k >= 1 (e.g. 64), got {size}")
    return levels


class ConvEncoder(nn.Module):
    """Images [..., H, W, C] float -> features [..., features]: stride-2 convs down to 4x4, then a 4x4 valid conv.

    For 64x64 inputs: widths base, 2base, 4base, 8base (5x5 then 3x3 kernels), leaky ReLU, as in SLAC.
    `dtype` is the convolutions' compute type (e.g. jnp.bfloat16; parameters stay float32); the
    features come out float32 either way.
    """

    base_depth: int = 32
    features: int = 256
    negative_slope: float = 0.2
    kernel_init: Callable = nn.initializers.glorot_uniform()  # Keras's default, as in the official SLAC model
    dtype: Any = None  # None: the inputs' type

    @nn.compact
    def __call__(self, x):
        lead, image = x.shape[:-3], x.shape[-3:]
        if image[0] != image[1]:
            raise ValueError(f"conv encoder needs square images, got {image}")
        x = x.reshape((-1,) + image)
        for i in range(_conv_levels(image[0])):
            kernel = (5, 5) if i == 0 else (3, 3)
            x = nn.Conv(self.base_depth * 2 ** min(i, 3), kernel, strides=2, padding="SAME",
                        kernel_init=self.kernel_init, dtype=self.dtype, conv_general_dilated=conv)(x)
            x = nn.leaky_relu(x, self.negative_slope)
        x = nn.Conv(self.features, (4, 4), padding="VALID", kernel_init=self.kernel_init, dtype=self.dtype,
                    conv_general_dilated=conv)(x)
        x = nn.leaky_relu(x, self.negative_slope)
        return x.reshape(lead + (self.features,)).astype(jnp.float32)


def spatial_softmax(maps, temperature=1.0):
    """Feature maps [..., H, W, C] -> [..., 2C]: for each channel, the expected (x, y) image coordinate, in
    [-1, 1] from the left (top) pixel's centre to the right (bottom) one's, under the softmax of that map
    over its pixels, at the given temperature (Levine et al. 2016, "End-to-End Training of Deep Visuomotor
    Policies"). Where a map peaks, so do its coordinates, to a fraction of a pixel."""
    h, w, c = maps.shape[-3:]
    flat = maps.reshape(maps.shape[:-3] + (h * w, c)) / temperature
    weights = jax.nn.softmax(flat, axis=-2)  # over the pixels
    ys, xs = jnp.meshgrid(jnp.linspace(-1.0, 1.0, h), jnp.linspace(-1.0, 1.0, w), indexing="ij")
    x = jnp.einsum("...pc,p->...c", weights, xs.reshape(-1))
    y = jnp.einsum("...pc,p->...c", weights, ys.reshape(-1))
    return jnp.concatenate([x, y], axis=-1)


class SpatialSoftmaxEncoder(nn.Module):
    """Images [..., H, W, C] float -> features [..., features]: where things are, kept at half resolution.

    One 5x5 stride-2 conv, two 3x3 convs at that half resolution (widths base_depth), a 1x1 conv to
    features / 2 maps, then `spatial_softmax` with a learned temperature: the expected (x, y) of each map.
    ConvEncoder strides down to one 1x1 vector, which keeps what is in the image more than where; a
    policy that must put the fingers around an object needs the where.
    """

    base_depth: int = 32
    features: int = 256
    negative_slope: float = 0.2
    kernel_init: Callable = nn.initializers.glorot_uniform()
    dtype: Any = None

    @nn.compact
    def __call__(self, x):
        if self.features % 2:
            raise ValueError(f"a spatial-softmax encoder gives 2 features per map; features={self.features} "
                             "must be even")
        lead, image = x.shape[:-3], x.shape[-3:]
        x = x.reshape((-1,) + image)
        for kernel, stride in (((5, 5), 2), ((3, 3), 1), ((3, 3), 1)):
            x = nn.Conv(self.base_depth, kernel, strides=stride, padding="SAME", kernel_init=self.kernel_init,
                        dtype=self.dtype, conv_general_dilated=conv)(x)
            x = nn.leaky_relu(x, self.negative_slope)
        maps = nn.Conv(self.features // 2, (1, 1), kernel_init=self.kernel_init, dtype=self.dtype,
                       conv_general_dilated=conv)(x)
        log_temperature = self.param("log_temperature", nn.initializers.zeros, ())
        points = spatial_softmax(maps.astype(jnp.float32), jnp.exp(log_temperature))
        return points.reshape(lead + (self.features,))


UPSAMPLES = ("transpose", "subpixel")


def _phase_taps(kernel: int, pad_low: int):
    """For a stride-2 transposed conv along one axis: the window of input offsets [lo, hi] that output
    phase p in {0, 1} reads, and taps[a, p], the kernel tap that multiplies input offset lo + a for
    phase p (`kernel`, an index one past the kernel, where that phase reads nothing there).

    Output 2m + p reads the zero-dilated input at 2m + p + t - pad_low for tap t; that is input pixel
    m + (p + t - pad_low) / 2 when p + t - pad_low is even, and a zero otherwise.
    """
    offsets = {(p, (p + t - pad_low) // 2): t for p in (0, 1) for t in range(kernel) if (p + t - pad_low) % 2 == 0}
    lo = min(d for _, d in offsets)
    hi = max(d for _, d in offsets)
    taps = np.full((hi - lo + 1, 2), kernel)
    for (p, d), t in offsets.items():
        taps[d - lo, p] = t
    return lo, hi, taps


class SubpixelConvTranspose(nn.Module):
    """A stride-2, SAME-padded nn.ConvTranspose computed without multiplying zeros.

    Same parameters (`kernel` [k, k, in, out], `bias` [out]) and, to rounding, the same outputs as
    `nn.ConvTranspose(features, (k, k), strides=(2, 2), padding="SAME")`. That one convolves a
    zero-dilated input, so three of every four input pixels it reads are zeros; this one runs one
    stride-1 conv on the input itself whose 4 * out channels are the four output phases (each a sub-
    kernel of the kernel, gathered at trace time), then moves them into place (depth to space).
    The phases share one window, so some of their sub-kernels are padded with zero taps: per input
    pixel and channel pair, 16 multiplications for k=3 and 36 for k=5, against 36 and 100 for the
    dilated form (9 and 25 are not zero).
    """

    features: int
    kernel_size: int
    kernel_init: Callable = nn.initializers.glorot_uniform()
    dtype: Any = None  # None: the inputs' type

    @nn.compact
    def __call__(self, x):
        k = self.kernel_size
        kernel = self.param("kernel", self.kernel_init, (k, k, x.shape[-1], self.features))
        bias = self.param("bias", nn.initializers.zeros, (self.features,))
        dtype = self.dtype or x.dtype
        x, kernel, bias = x.astype(dtype), kernel.astype(dtype), bias.astype(dtype)
        pad_low = k - 1 if k < 3 else -(-k // 2)  # lax.conv_transpose's low SAME padding for stride 2
        lo, hi, taps = _phase_taps(k, pad_low)
        padded = jnp.pad(kernel, ((0, 1), (0, 1), (0, 0), (0, 0)))  # index k: a zero tap
        w = padded[taps[:, :, None, None], taps[None, None, :, :]]  # [a_y, p_y, a_x, p_x, in, out]
        n = hi - lo + 1
        w = w.transpose(0, 2, 4, 1, 3, 5).reshape(n, n, x.shape[-1], 4 * self.features)
        y = conv(x, w, (1, 1), [(-lo, hi)] * 2, dimension_numbers=_NHWC)
        b, h, wd = y.shape[:3]
        y = y.reshape(b, h, wd, 2, 2, self.features).transpose(0, 1, 3, 2, 4, 5)
        return y.reshape(b, 2 * h, 2 * wd, self.features) + bias


class ConvDecoder(nn.Module):
    """Vectors [..., D] -> image means [..., H, W, C]: a 4x4 valid transposed conv from 1x1, then stride-2 ones.

    Mirrors ConvEncoder (for 64x64: 8base, 4base, 2base, base, then C with a 5x5 kernel); a leaky ReLU
    after every layer, the output one included. `dtype` as in ConvEncoder; the image means come out
    float32. `upsample` picks how the stride-2 layers are computed: "subpixel" (SubpixelConvTranspose) or
    "transpose" (nn.ConvTranspose); the same parameters and function, but "subpixel" does not
    convolve a zero-dilated input.
    """

    image_shape: Sequence[int]  # (H, W, C)
    base_depth: int = 32
    negative_slope: float = 0.2
    kernel_init: Callable = nn.initializers.glorot_uniform()  # Keras's default, as in the official SLAC model
    dtype: Any = None  # None: the inputs' type
    upsample: str = "subpixel"

    @nn.compact
    def __call__(self, z):
        if self.upsample not in UPSAMPLES:
            raise ValueError(f"upsample={self.upsample!r} is not valid; valid: {', '.join(UPSAMPLES)}")
        height, width, channels = self.image_shape
        if height != width:
            raise ValueError(f"conv decoder needs square images, got {tuple(self.image_shape)}")
        levels = _conv_levels(height)
        lead = z.shape[:-1]
        x = z.reshape((-1, 1, 1, z.shape[-1]))
        x = nn.ConvTranspose(self.base_depth * 8, (4, 4), padding="VALID", kernel_init=self.kernel_init,
                             dtype=self.dtype, name="ConvTranspose_0")(x)
        x = nn.leaky_relu(x, self.negative_slope)
        for j in range(levels):
            last = j == levels - 1
            features, k = (channels, 5) if last else (self.base_depth * 2 ** min(levels - 2 - j, 3), 3)
            name = f"ConvTranspose_{j + 1}"  # one parameter tree for both ways of computing
            if self.upsample == "subpixel":
                x = SubpixelConvTranspose(features, k, self.kernel_init, self.dtype, name=name)(x)
            else:
                x = nn.ConvTranspose(features, (k, k), strides=(2, 2), padding="SAME", kernel_init=self.kernel_init,
                                     dtype=self.dtype, name=name)(x)
            x = nn.leaky_relu(x, self.negative_slope)  # on the output too, as in the official SLAC decoder
        return x.reshape(lead + (height, width, channels)).astype(jnp.float32)


class SimNorm(nn.Module):
    """Simplicial normalisation (TD-MPC2): a softmax over each consecutive group of `group_size` features."""

    group_size: int = 8

    @nn.compact
    def __call__(self, x):
        groups = x.reshape(x.shape[:-1] + (x.shape[-1] // self.group_size, self.group_size))
        return nn.softmax(groups, axis=-1).reshape(x.shape)


def ensemble(module_cls, num: int):
    """A module class holding `num` independent copies of `module_cls` (params on a leading axis).

    All copies see the same input; outputs are stacked on a new leading axis: `[num, ...]`.
    """
    return nn.vmap(module_cls, variable_axes={"params": 0}, split_rngs={"params": True}, in_axes=None, out_axes=0,
                   axis_size=num)


def sample_tanh_gaussian(mean, log_std, key):
    """Reparameterised sample of tanh(N(mean, exp(log_std))) and its log-probability (summed over the last axis)."""
    std = jnp.exp(log_std)
    u = mean + std * jax.random.normal(key, mean.shape)
    log_prob = jnp.sum(-0.5 * ((u - mean) / std) ** 2 - log_std - 0.5 * jnp.log(2 * jnp.pi), -1)
    # log|d tanh(u)/du| = 2 * (log 2 - u - softplus(-2u)), numerically stable.
    log_prob -= jnp.sum(2 * (jnp.log(2.0) - u - jax.nn.softplus(-2 * u)), -1)
    return jnp.tanh(u), log_prob
