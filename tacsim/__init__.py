"""tacsim: simulated camera-based tactile sensors writing FoTa-format data, and the T3 pipeline (tacsim.t3)."""
import os

__version__ = "0.3.3"

# Taichi prints a version banner on stdout when imported; stdout is for --json output (tacsim.runtime.ti_init
# silences its "Starting on arch" line likewise). ENABLE_TAICHI_HEADER_PRINT=1 brings the banner back.
os.environ.setdefault("ENABLE_TAICHI_HEADER_PRINT", "0")


def __getattr__(name):
    # Lazy so that `import tacsim` stays cheap (torch/taichi load on first use).
    if name == "press":
        from tacsim.mechanics.engine import press

        return press
    if name == "PressResult":
        from tacsim.mechanics.engine import PressResult

        return PressResult
    if name == "shapes":
        from tacsim.mechanics import shapes

        return shapes
    if name == "load_sensor":
        from tacsim.sensors import load_sensor

        return load_sensor
    raise AttributeError(name)
