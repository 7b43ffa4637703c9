"""The suite's compile step (``tests/conftest.py``): the kernel variants in one chain of
compiles per core, balanced, each chain cheapest first."""

import pytest

from tests.conftest import KERNEL_VARIANTS, compile_chains

pytestmark = [pytest.mark.unit]


@pytest.mark.parametrize("n_proc", [1, 2, 3, 16])
def test_chains_hold_every_variant_once_cheapest_first(n_proc):
    chains = compile_chains(KERNEL_VARIANTS, n_proc)
    assert len(chains) == min(n_proc, len(KERNEL_VARIANTS))
    assert sorted(v for c in chains for v in c) == sorted(KERNEL_VARIANTS)
    for c in chains:
        assert [v[3] for v in c] == sorted(v[3] for v in c)


def test_two_chains_split_the_compile_time_about_evenly():
    a, b = (sum(v[3] for v in c) for c in compile_chains(KERNEL_VARIANTS, 2))
    total = sum(v[3] for v in KERNEL_VARIANTS)
    assert max(a, b) <= 0.55 * total, (a, b)
    # each chain starts with a variant that compiles the right-hand side cheaply
    assert {c[0][2] for c in compile_chains(KERNEL_VARIANTS, 2)} == {"solve_ivp", "reference"}
