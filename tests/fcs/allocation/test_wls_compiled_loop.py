"""fcs.allocation.wls.compiled_kernel: the solver called from compiled code (a numba-jitted loop), issue 22 item 5.

The loops of tools/bench_allocation.py (one copies each sample into the arrays it holds, one hands over views) call
the kernel back to back over every solve ca2 made along ACM 1's first 25 s (tests/data/acm1_ca2_demands.npz,
replayed through ca2's allocator): each must give solve_wls's answers bit for bit (the same arithmetic, only without
the Python call), and the replay must give the recorded flight's commands.
"""

from __future__ import annotations

import numpy as np
import pytest

from fcs.allocation import wls
from tools import bench_allocation as bench


@pytest.fixture(scope="module")
def sequence() -> bench.SolveSequence:
    with np.load(bench.ACM1_DEMANDS) as recording:
        return bench.solve_sequence_of(dict(recording))  # raises if the replay's commands differ from the flight's


def test_the_recording_is_a_saturating_flight(sequence: bench.SolveSequence) -> None:
    """ACM 1's climb at the rate limit: the sequence holds warm solves of one iteration and active-set changes."""
    assert sequence.v.shape == (2500, 3) and sequence.B.shape == (2500, 3, 4)
    assert np.mean(sequence.iterations == 1) > 0.8
    assert np.sum(sequence.iterations >= 3) >= 50
    assert np.any(sequence.W != 0)


@pytest.mark.parametrize("views", [False, True], ids=["held arrays", "views"])
def test_compiled_loop_is_bit_identical_to_solve_wls(sequence: bench.SolveSequence, views: bool) -> None:
    loop = bench.compiled_loop(views)
    if loop is None:
        pytest.skip("the solver kernel is not compiled in this process (numba missing or disabled)")
    n, m = sequence.umin.shape
    u, W, iterations = np.full((n, m), np.nan), np.zeros((n, m), np.int8), np.zeros(n, np.int64)
    assert loop(*sequence.inputs(), u, W, iterations) == 0
    assert np.array_equal(u, sequence.u)
    assert np.array_equal(W, sequence.W)
    assert np.array_equal(iterations, sequence.iterations)


def test_compiled_kernel_is_the_dispatcher_solve_wls_runs() -> None:
    kernel = wls.compiled_kernel()
    if wls.kernel_path() == "python":
        assert kernel is None
    else:
        assert kernel is wls._kernel() and len(kernel.signatures) == 1
