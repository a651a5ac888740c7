"""Tactile image pixels: shard bytes -> RGB arrays, and the background-subtracted view the model sees."""
import numpy as np

from tacsim.io import decode_jpeg


def decode_image(buf: bytes, reduce: int = 1) -> np.ndarray | None:
    """JPEG/PNG bytes -> uint8 [H, W, 3] RGB, or None when the bytes do not decode (tacsim.io.decode_jpeg)."""
    return decode_jpeg(buf, reduce)


def subtract_background(img: np.ndarray, background: np.ndarray) -> np.ndarray:
    """uint8 view minus the float background frame's same view, coded as uint8 around 128 (one grey level
    per step as the image; differences beyond +-127 clip): what the model sees with `data.background`."""
    return np.clip(np.rint(img.astype(np.float32) - background + 128.0), 0, 255).astype(np.uint8)
