"""Real ball presses (`tacsim.sensors.calibrate.load_presses`: taxim's GelSight R1.5 / Mini packs, or a folder of
frames + presses.csv) into the FoTa layout, the way a user's own real frames sit beside tacsim datasets in one
t3 config: OUT/<name>/{train,val} shards whose json has x_mm, y_mm (contact centre in the sensor frame, through
the camera model), contact_radius_mm, and u_px, v_px, radius_px. Also the difference-image centroid baseline.
"""
import numpy as np

from tacsim.errors import UserError


def check_camera(sensor, frame_shape):
    """Pixel labels mean gel points only through a camera of the frames' own size: raise if the sensor's differs
    (load it with {"camera.resolution": [H, W]} of the frames)."""
    if tuple(sensor.image_size) != tuple(frame_shape[:2]):
        raise UserError(f"the press frames are {frame_shape[0]}x{frame_shape[1]} px but sensor {sensor.name!r} has a "
                        f"{sensor.image_size[0]}x{sensor.image_size[1]} camera: its pixel labels would land on other "
                        f"gel points (set camera.resolution to the frames' size)")


def labels_mm(sensor, centres):
    pts, _ = sensor.pixel_to_sensor(centres[:, 0], centres[:, 1])
    return pts[:, :2]


def radii_mm(sensor, centres, radii_px):
    """Labelled contact radii (pixels) in mm on the gel: the distance between the points the camera sees at the
    centre and one radius to its right."""
    a, _ = sensor.pixel_to_sensor(centres[:, 0], centres[:, 1])
    b, _ = sensor.pixel_to_sensor(centres[:, 0] + radii_px, centres[:, 1])
    return np.linalg.norm((b - a)[:, :2], axis=1)


def import_presses(presses, sensor, out_root, name, train_idx, val_idx, image_size=None):
    """Real press frames -> a FoTa-layout dataset OUT/<name>/{train,val} (labels x_mm, y_mm in the sensor frame)."""
    import cv2

    from tacsim.io import encode_jpeg
    from tacsim.dataset.shards import DatasetWriter

    check_camera(sensor, presses.images.shape[1:3])
    xy = labels_mm(sensor, presses.centres)
    radius_mm = radii_mm(sensor, presses.centres, presses.radii)
    writer = DatasetWriter(out_root, name, {"tool": "tacsim.dataset.real_presses", "source": presses.source},
                           overwrite=True)
    samples = []
    for split, idx in (("train", train_idx), ("val", val_idx)):
        for k in idx:
            img = np.clip(np.round(presses.images[k]), 0, 255).astype(np.uint8)
            if image_size is not None:
                img = cv2.resize(img, (image_size[1], image_size[0]), interpolation=cv2.INTER_AREA)
            lab = {"x_mm": float(xy[k, 0]), "y_mm": float(xy[k, 1]), "u_px": float(presses.centres[k, 0]),
                   "v_px": float(presses.centres[k, 1]), "radius_px": float(presses.radii[k]),
                   "contact_radius_mm": float(radius_mm[k]),
                   "sensor": sensor.name, "press": k, "real": True}
            samples.append((f"real_{k:04d}", split, encode_jpeg(img, 95), lab))
    writer.write_chunk(0, samples)
    writer.finalize(extra_meta={"sensor": sensor.name, "label_schema": {
        "family": "real_presses", "required": ["x_mm", "y_mm", "contact_radius_mm"],
        "keys": {"x_mm": {"type": "number"}, "y_mm": {"type": "number"},
                 "contact_radius_mm": {"type": "number"}}}}, progress=False)
    return xy


def centroid_baseline(presses, sensor, idx):
    """Centroid of the blurred |real - no-contact| image (its top 2%), mapped to mm."""
    import cv2

    check_camera(sensor, presses.frame.shape)
    out = []
    for k in idx:
        diff = cv2.GaussianBlur(np.abs(presses.images[k] - presses.frame).sum(axis=2), (0, 0), 4)
        w = np.clip(diff - np.percentile(diff, 98), 0, None)
        v, u = np.mgrid[0:diff.shape[0], 0:diff.shape[1]]
        out.append(((w * u).sum() / w.sum(), (w * v).sum() / w.sum()))
    return labels_mm(sensor, np.array(out))
