"""proxsuite, in its portable build: the one place the planner's QPs get their solver.

On CPUs with AVX2 / AVX-512, `import proxsuite` loads the matching build, whose sums run
in an order that depends on where its work buffers fall in memory: the same QP solved
twice can differ in the last bits, and the IK's nonconvex search downstream turns that
into another answer (a batch's results depended on the order of its tasks). The portable
build has no such dependence, and these QPs (at most a few dozen variables) gain nothing
from wide instructions. When something imported proxsuite before this module (cvxpy
probes its solvers on import, for example), the build already loaded stays:
`PORTABLE` says which one runs.
"""

from __future__ import annotations

import sys
import types


def _import_portable():
    if "proxsuite" not in sys.modules:
        # proxsuite picks its build by asking proxsuite.instructionset; answer "none".
        no_simd = types.ModuleType("proxsuite.instructionset")
        no_simd.has_AVX512F = no_simd.has_AVX2 = lambda: False
        sys.modules["proxsuite.instructionset"] = no_simd
    import proxsuite
    return proxsuite


proxsuite = _import_portable()
proxqp = proxsuite.proxqp
PORTABLE = "proxsuite.proxsuite_pywrap" in sys.modules

__all__ = ["proxsuite", "proxqp", "PORTABLE"]
