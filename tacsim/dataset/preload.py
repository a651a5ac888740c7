"""What the worker server of `tacsim generate --workers N` loads once before it forks the workers (see
tacsim.runtime.worker_context): the heavy imports, the built-in probe meshes and the layer kernel's Hankel tables
for the built-in gels. Spawned workers each redid this, ~5-8 s apiece before their first frame (measured on 2 cores).

Nothing here may start Taichi's runtime or any thread: the server forks after importing this module, and each
worker initialises Taichi itself."""
import taichi  # noqa: F401  (before torch: Taichi's import decorates its own functions, each scanning sys.modules)
import torch  # noqa: F401  (imported for the workers)
import trimesh  # noqa: F401

import tacsim.taichi_frontend  # noqa: F401

from tacsim.dataset import jobs  # noqa: F401
from tacsim.mechanics import engine, layer_kernel  # noqa: F401
from tacsim.probes import gantry_probes
from tacsim.protocols import gantry  # noqa: F401
from tacsim.sensors import list_sensors, load_spec
from tacsim.sensors import sensor  # noqa: F401


def warm():
    """Build the caches every gantry worker of a built-in sensor needs (lru_cache'd, kept across the fork)."""
    gantry_probes()
    for nu in sorted({round(float(load_spec(name)["gel"]["nu"]), 6) for name in list_sensors()}):
        layer_kernel._hankel_tables(nu)


warm()
