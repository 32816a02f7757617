"""The planner's QPs run proxsuite's portable build (unicontact_planner.qp), so a QP solved
again gives the same bits wherever its buffers fall in memory. Checked in a fresh
interpreter: pytest's own process may have loaded proxsuite's AVX build first (cvxpy
probes its solvers on import)."""

from __future__ import annotations

import subprocess
import sys
import textwrap

PROBE = textwrap.dedent("""
    import numpy as np
    from unicontact_planner.refine.force_qp import ContactForceSolver
    from unicontact_planner.refine.config import RefineConfig, characteristic_length
    from unicontact_planner import qp
    from unicontact_perception.wrench import tangent_basis, wrench_basis

    rng = np.random.default_rng(0)
    n = rng.normal(size=(3, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    p = -0.04 * n
    w = np.array([0.3, -0.2, 2.5, 0.01, -0.02, 0.005])
    config = RefineConfig()
    frames = tangent_basis(n)
    G = wrench_basis(p, n, np.zeros(3), frames=frames)
    weights = config.weights(characteristic_length(p, np.zeros(3), config))
    results, held = set(), []
    for _ in range(200):
        held.append(np.empty(int(rng.integers(1, 300))))  # later buffers land elsewhere
        solution = ContactForceSolver(3, config).solve(G.copy(), frames.copy(), w.copy(),
                                                       weights.copy())
        results.add(solution.forces_local.tobytes())
    print(qp.PORTABLE, len(results))
""")


def test_a_force_qp_solved_again_gives_the_same_bits():
    run = subprocess.run([sys.executable, "-c", PROBE], capture_output=True, text=True,
                         timeout=300)
    assert run.returncode == 0, run.stderr
    portable, distinct = run.stdout.split()
    assert portable == "True"
    assert distinct == "1"   # the AVX-512 build gave 2 distinct answers in 200 here
