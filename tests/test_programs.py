"""train/programs.py: a long process (a reproduction plan) lets its kept compiled programs go
before it runs out of memory maps (Linux's vm.max_map_count), and only then."""

import jax
import jax.numpy as jnp
import pytest

from terranav_jax.train import evaluate, learners, programs


@pytest.fixture
def kept_entries():
    """Sentinel entries in both caches (restored afterwards, so no other test loses a program)."""
    saved_trainers, saved_evaluators = dict(learners._KEPT), dict(evaluate._CACHE)
    learners._KEPT["probe"] = object()
    evaluate._CACHE["probe"] = object()
    yield
    learners._KEPT.clear()
    learners._KEPT.update(saved_trainers)
    evaluate._CACHE.clear()
    evaluate._CACHE.update(saved_evaluators)


def test_release_only_past_the_fraction_of_the_map_limit(kept_entries):
    if programs.memory_maps() is None or programs.map_limit() is None:
        pytest.skip("no /proc here")
    assert 0 < programs.memory_maps() < programs.map_limit()
    assert not programs.release_if_crowded(fraction=1.0)  # this process is far from the limit
    assert "probe" in learners._KEPT and "probe" in evaluate._CACHE
    assert programs.release_if_crowded(fraction=0.0)
    assert not learners._KEPT and not evaluate._CACHE


def test_released_programs_give_their_memory_maps_back(kept_entries):
    if programs.memory_maps() is None:
        pytest.skip("no /proc here")
    functions = [jax.jit(lambda x, i=i: jnp.sin(x * i) + i) for i in range(200)]
    for f in functions:
        f(jnp.ones(3)).block_until_ready()
    before = programs.memory_maps()
    programs.release()
    after = programs.memory_maps()
    assert after < before - 200, (before, after)  # every compiled program held regions of its own
    assert float(functions[3](jnp.ones(3))[0]) == pytest.approx(float(jnp.sin(3.0) + 3))  # compiles again
