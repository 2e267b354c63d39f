"""terranav_jax.xla_options: the project's programs compile without YNN fusions on CPU."""

import functools

import chex
import jax
import jax.numpy as jnp
import pytest

from terranav_jax import xla_options

pytestmark = pytest.mark.skipif(jax.default_backend() != "cpu", reason="the options are CPU-only")


def batched_small_dots(m, v):
    """An MJX-like kernel: a tiny matrix product per env, and a reduction."""
    mm = jnp.einsum("nij,njk->nik", m, m)
    return mm, jnp.einsum("nij,nj->ni", mm, v).sum(-1)


def _args():
    k1, k2 = jax.random.split(jax.random.PRNGKey(0))
    return jax.random.normal(k1, (32, 10, 10)), jax.random.normal(k2, (32, 10))


def test_programs_compile_without_ynn_fusions_and_compute_the_same():
    m, v = _args()
    plain = jax.jit(batched_small_dots).lower(m, v).compile().as_text()
    ours = xla_options.jit(batched_small_dots).lower(m, v).compile().as_text()
    assert "__ynn_fusion" in plain, "XLA's default no longer uses YNN fusions here: the option has nothing to do"
    assert "__ynn_fusion" not in ours
    chex.assert_trees_all_close(xla_options.jit(batched_small_dots)(m, v), jax.jit(batched_small_dots)(m, v),
                                rtol=1e-5, atol=1e-5)


def test_the_decorator_forms_keep_jit_arguments_and_a_callers_options():
    @functools.partial(xla_options.jit, static_argnums=0)
    def scaled(k, m, v):
        return batched_small_dots(m, v)[1] * k

    m, v = _args()
    chex.assert_shape(scaled(2.0, m, v), (32,))
    assert "__ynn_fusion" not in scaled.lower(2.0, m, v).compile().as_text()
    # a caller's own options are added to the project's
    f = xla_options.jit(batched_small_dots, compiler_options={"xla_backend_optimization_level": 0})
    assert "__ynn_fusion" not in f.lower(m, v).compile().as_text()
    chex.assert_trees_all_close(f(m, v), jax.jit(batched_small_dots)(m, v), rtol=1e-5, atol=1e-5)


def test_a_plain_jit_inside_runs_under_the_options():
    """The env's jitted reset and step are plain `jax.jit`s called inside the project's programs."""
    inner = jax.jit(batched_small_dots)
    outer = xla_options.jit(lambda m, v: inner(m, v)[1] + 1.0)
    m, v = _args()
    assert "__ynn_fusion" not in outer.lower(m, v).compile().as_text()
    chex.assert_trees_all_close(outer(m, v), jax.jit(batched_small_dots)(m, v)[1] + 1.0, rtol=1e-5, atol=1e-5)
