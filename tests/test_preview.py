"""`tacsim preview`: the gallery of presses is built and written for a (small) sensor."""
import cv2
import numpy as np

from tacsim.cli import preview
from tacsim.io import write_image
from tacsim.sensors import SPEC_DIR, load_sensor


def test_gallery_rows_and_marker_variants(tmp_path):
    s = load_sensor("mini", {"camera.resolution": [60, 80], "mechanics.dx_mm": 0.24})
    gallery, overview = preview.sensor_gallery(s, np.random.default_rng(0))
    tile_w = round(80 * preview.TILE_HEIGHT / 60)
    # header + 4 probe rows; 3 forces with markers + 3 without
    assert gallery.shape[0] == 5 * preview.TILE_HEIGHT + 4 * 4
    assert gallery.shape[1] == 6 * tile_w + 5 * 4
    assert overview.shape[0] == preview.OVERVIEW_HEIGHT
    assert s.optics.marker_pitch_mm > 0  # markers restored after the no-marker variant
    # each pressed tile differs from the background tile above it
    bg = gallery[:preview.TILE_HEIGHT, :tile_w].astype(int)
    for row in range(4):
        y0 = (row + 1) * (preview.TILE_HEIGHT + 4)
        tile = gallery[y0 + 20:y0 + preview.TILE_HEIGHT, :tile_w].astype(int)
        assert np.abs(tile - bg[20:]).mean() > 1
    path = write_image(tmp_path / "g.png", gallery)
    back = cv2.imread(str(path))[..., ::-1]
    assert np.array_equal(back, gallery)


def test_cli_preview_writes_png(tmp_path, monkeypatch):
    from tacsim.cli import main

    spec = tmp_path / "tiny.yaml"
    text = (SPEC_DIR / "wedge.yaml").read_text()  # a user's spec file: the wedge at a tiny size
    spec.write_text(text.replace("resolution: [240, 320]", "resolution: [48, 64]").replace("dx_mm: 0.075", "dx_mm: 0.3"))
    assert main(["preview", "--sensor", str(spec), "--out", str(tmp_path / "out")]) == 0
    img = cv2.imread(str(tmp_path / "out" / "preview_wedge.png"))
    assert img is not None and img.shape[0] == 5 * preview.TILE_HEIGHT + 16
