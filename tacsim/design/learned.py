"""The learned metric of a design: how well a small CNN, trained and tested on frames of that design alone,
recovers where (x, y) and how hard (force) a sphere pressed. Compared with predicting the training mean."""
import numpy as np

TEST_SHARE = 0.25


def frames(sensor, settings, force_range, safe_press, probe):
    """`probe` (a shape string) pressed at seeded places and forces -> (images uint8 [N, h, w, 3] downscaled, targets [N, 3] = x_mm, y_mm, force_N), seeded."""
    import cv2

    from tacsim.mechanics import shapes

    rng = np.random.default_rng([settings.seed, 2])
    xmin, xmax, ymin, ymax = sensor.grid.active_xy_mm
    h = settings.learned_image
    w = max(8, round(h * sensor.image_size[1] / sensor.image_size[0]))
    xs, ys = [], []
    for _ in range(settings.learned_frames):
        x, y = rng.uniform(xmin, xmax), rng.uniform(ymin, ymax)
        f = rng.uniform(*force_range)
        res = safe_press(shapes.heightfield(sensor.grid, probe, x=x, y=y), float(f))
        if res is None:
            continue
        img = sensor.render(res, rng=rng, jpeg_quality=sensor.jpeg_quality)
        xs.append(cv2.resize(img, (w, h), interpolation=cv2.INTER_AREA))
        ys.append((x, y, res.force_N))
    return np.stack(xs), np.asarray(ys, np.float32)


def small_cnn(h, w):
    import torch.nn as nn

    return nn.Sequential(
        nn.Conv2d(3, 16, 3, stride=2, padding=1), nn.ReLU(),
        nn.Conv2d(16, 32, 3, stride=2, padding=1), nn.ReLU(),
        nn.Conv2d(32, 32, 3, stride=2, padding=1), nn.ReLU(),
        nn.Flatten(), nn.Linear(32 * (-(-h // 8)) * (-(-w // 8)), 64), nn.ReLU(), nn.Linear(64, 3))


def learned_errors(sensor, settings, force_range, safe_press, probe):
    """{'location_mm', 'force_N'} test errors of the CNN and of the mean predictor, plus the frame counts."""
    import torch

    imgs, y = frames(sensor, settings, force_range, safe_press, probe)
    n_test = max(2, int(round(len(y) * TEST_SHARE)))
    if len(y) - n_test < 4:
        return None
    x = torch.from_numpy(imgs).permute(0, 3, 1, 2).float() / 255.0
    x = x - x[:-n_test].mean(dim=(0, 2, 3), keepdim=True)  # centre on the training images
    t = torch.from_numpy(y)
    mu, sd = t[:-n_test].mean(0), t[:-n_test].std(0).clamp(min=1e-6)
    tn = (t - mu) / sd
    g = torch.Generator().manual_seed(settings.seed)
    torch.manual_seed(settings.seed)
    model = small_cnn(*imgs.shape[1:3])
    opt = torch.optim.Adam(model.parameters(), lr=3e-3)
    xtr, ttr = x[:-n_test], tn[:-n_test]
    batch = 32
    for _ in range(settings.learned_epochs):
        perm = torch.randperm(len(xtr), generator=g)
        for i in range(0, len(xtr), batch):
            idx = perm[i:i + batch]
            loss = torch.nn.functional.mse_loss(model(xtr[idx]), ttr[idx])
            opt.zero_grad()
            loss.backward()
            opt.step()
    with torch.no_grad():
        pred = model(x[-n_test:]) * sd + mu
    truth = t[-n_test:]

    def errors(p):
        return {"location_mm": round(float((p[:, :2] - truth[:, :2]).norm(dim=1).mean()), 4),
                "force_N": round(float((p[:, 2] - truth[:, 2]).abs().mean()), 4)}

    return {**errors(pred), "baseline": errors(mu.expand_as(truth)), "train": len(y) - n_test, "test": n_test}
