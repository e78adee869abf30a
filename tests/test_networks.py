"""networks.conv: the kernel gradient from image patches equals XLA's, and keeps the forward pass."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxrl_stack import networks
from jaxrl_stack.networks import ConvDecoder, ConvEncoder, SpatialSoftmaxEncoder


@pytest.fixture
def kernel_grad():
    saved = networks.kernel_grad
    yield
    networks.kernel_grad = saved


@pytest.mark.parametrize("make, shape", [
    (lambda: ConvEncoder(4, 8), (3, 32, 32, 3)),  # stride-2 SAME convs, then a 4x4 VALID one
    (lambda: SpatialSoftmaxEncoder(4, 8), (3, 16, 16, 3)),  # stride 1 and a 1x1 conv
    (lambda: ConvDecoder((32, 32, 3), 4), (3, 16)),  # the sub-pixel transposed convs' explicit padding
])
def test_patches_give_xla_gradients_and_outputs(make, shape, kernel_grad):
    net = make()
    x = jax.random.normal(jax.random.PRNGKey(1), shape)
    params = net.init(jax.random.PRNGKey(0), x)
    out, grads = {}, {}
    for mode in ("xla", "patches"):
        networks.kernel_grad = mode
        loss = lambda p, x: jnp.sum(jnp.sin(net.apply(p, x)))  # noqa: E731
        out[mode] = jax.jit(net.apply)(params, x)
        # inside a loop, as in the training program, and with the input's gradient too
        grads[mode] = jax.jit(lambda p, x: jax.lax.fori_loop(0, 1, lambda i, g: jax.grad(loss, (0, 1))(p, x),
                                                             jax.grad(loss, (0, 1))(p, x)))(params, x)
    np.testing.assert_array_equal(out["xla"], out["patches"])
    leaves = zip(jax.tree.leaves(grads["xla"]), jax.tree.leaves(grads["patches"]))
    for a, b in leaves:
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-5 * float(jnp.max(jnp.abs(a))))
    assert float(jnp.max(jnp.abs(grads["xla"][0]["params"]["Conv_0" if "Conv_0" in grads["xla"][0]["params"]
                                                              else "ConvTranspose_1"]["kernel"]))) > 0


def test_a_bad_mode_is_a_one_line_error(kernel_grad):
    networks.kernel_grad = "im2col"
    with pytest.raises(ValueError, match=r"networks.kernel_grad='im2col' is not valid; valid: auto, xla, patches"):
        ConvEncoder(4, 8).init(jax.random.PRNGKey(0), jnp.zeros((1, 32, 32, 3)))
