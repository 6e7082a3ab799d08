"""The engines' buffer compaction (a sort of integer keys) against ``jnp.nonzero(size=...)``, which it replaced:
the same indices, and the members a pass leaves are exactly those it did not take."""

import jax.numpy as jnp
import numpy as np
import pytest

from rattlejax._solver.compaction import compact, left_after


@pytest.mark.parametrize("density", [0.0, 0.05, 0.5, 1.0])
@pytest.mark.parametrize("size", [1, 8, 64, 200, 208])
def test_compact_equals_nonzero_and_the_rest_is_what_was_not_taken(density, size):
    rng = np.random.default_rng(int(density * 100) + size)
    mask = rng.random(200) < density
    idx = np.asarray(compact(jnp.asarray(mask), size))
    want = np.asarray(jnp.nonzero(jnp.asarray(mask), size=size, fill_value=mask.size)[0])
    np.testing.assert_array_equal(idx, want)
    taken = np.zeros(mask.size, bool)
    taken[idx[idx < mask.size]] = True
    rest = np.asarray(left_after(jnp.asarray(mask), jnp.asarray(idx)))
    np.testing.assert_array_equal(rest, mask & ~taken)
    # passes until nothing is left visit every flagged member once
    seen, m = [], jnp.asarray(mask)
    while bool(jnp.any(m)):
        i = compact(m, size)
        seen += [int(k) for k in np.asarray(i) if k < mask.size]
        m = left_after(m, i)
    assert sorted(seen) == list(np.flatnonzero(mask))
