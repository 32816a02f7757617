"""CoACD in its own process (robots/convex.py runs it with a time limit: CoACD's run time
on a non-manifold mesh ranges from seconds to minutes).

    python -m unicontact_planner.robots.coacd_worker IN.npz OUT.npz

IN holds "vertices" [V,3], "triangles" [T,3] and "settings" (a JSON string of
coacd.run_coacd keyword arguments); OUT gets one array "p<k>" of vertices per piece.
Imports only numpy and coacd (starts in well under a second).
"""

from __future__ import annotations

import json
import sys

import numpy as np


def main(argv: list[str]) -> int:
    import coacd

    source, target = argv
    with np.load(source) as data:
        vertices, triangles = data["vertices"], data["triangles"]
        settings = json.loads(str(data["settings"]))
    coacd.set_log_level("error")
    parts = coacd.run_coacd(coacd.Mesh(vertices, triangles), **settings)
    np.savez(target, **{f"p{k}": np.asarray(v, float) for k, (v, _) in enumerate(parts)})
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
