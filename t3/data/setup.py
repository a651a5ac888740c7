"""Data set-up: a config's datasets made ready for loading (indexes, label checks, image and target
normalisation, one LoaderEntry per dataset and split) and what of it a checkpoint keeps.

    data = DataSetup(cfg, norms=checkpoint_meta)   # normalisation reused from the checkpoint where it has it
    data.train, data.val                           # LoaderEntry lists in config order (val: None = no split)
"""
from __future__ import annotations

from tacsim.dataset.shards import read_count
from tacsim.errors import UserError
from tacsim.t3.data.augment import Geometry
from tacsim.t3.data.batches import LoaderEntry, SplitData, fit_target_norm, image_size_of
from tacsim.t3.config import NORM_FROM_INIT, Config
from tacsim.t3.data.fota import background_frame, image_stats, index_split, tacsim_image_stats


class DataSetup:
    """The config's datasets made ready for loading: one LoaderEntry per dataset and split.

    Image normalisation is per dataset (its images); target normalisation is per (dataset, task), since one
    dataset may feed two tasks (e.g. 3D pose and a force regression on the same gantry data)."""

    def __init__(self, cfg: Config, norms: dict | None = None, splits=("train", "val"), log=print,
                 device_type: str = "cpu"):
        d, img = cfg.data, cfg.model["img_size"]
        norms = norms or {}
        known_images = norms.get("image_norm", {})
        known_targets = target_table(norms.get("targets", {}))
        self.specs = cfg.datasets
        self.train, self.val = [], []
        self.image_norm, self.targets, self.info = {}, {}, []
        for ds in cfg.datasets:
            tr = (SplitData(ds.name, ds.path / ds.train_split, ds.label, ds.pair_within, limit=ds.train_limit,
                            seed=cfg.run["seed"]) if "train" in splits else None)
            va = None
            if "val" in splits:
                if (ds.path / ds.val_split).is_dir() and read_count(ds.path / ds.val_split) != 0:
                    va = SplitData(ds.name, ds.path / ds.val_split, ds.label, ds.pair_within)
                else:  # missing, or empty as in a tiny run (tacsim check warns alike)
                    log(f"note: dataset {ds.name}: no samples in a {ds.val_split}/ split; it is not evaluated")
            ref = tr if tr is not None else va
            if ref is None:
                raise UserError(f"{ds.where}.folder: {ds.path} has no {ds.val_split}/ split to evaluate")
            ref.check_labels(ds.decoder.get("out"))
            size_hint = image_size_of(ref)
            background = self._background(ds, ref, size_hint, d["image_stats_samples"])
            if ds.norm_from == NORM_FROM_INIT:   # the pre-trained head's mapping (few labels: keep it)
                name = init_dataset(ds, known_images, known_targets)
                mean, std, src = known_images[name]["mean"], known_images[name]["std"], f"checkpoint ({name})"
                if known_images[name].get("background", "none") != ds.background:
                    raise UserError(f"{ds.where}.background: {ds.background!r}, but the checkpoint normalised "
                                    f"{name!r} with background {known_images[name].get('background', 'none')!r}")
                if known_targets.get((name, ds.task)):
                    known_targets[(ds.name, ds.task)] = {**known_targets[(name, ds.task)], "from": src}
            elif ds.norm_from is not None:  # one sensor's data from two sources, normalised alike
                ref_norm = self.image_norm[ds.norm_from]
                if ref_norm["background"] != ds.background:
                    raise UserError(f"{ds.where}.background: {ds.background!r}, but norm_from dataset "
                                    f"{ds.norm_from!r} has {ref_norm['background']!r}; they must match")
                mean, std, src = ref_norm["mean"], ref_norm["std"], f"dataset {ds.norm_from}"
            elif ds.image_stats is not None:
                mean, std, src = ds.image_stats["mean"], ds.image_stats["std"], "config"
            elif ds.name in known_images:
                known = known_images[ds.name]
                known_bg = known.get("background", "none")   # older checkpoints: none
                if known_bg != ds.background:
                    raise UserError(f"{ds.where}.background: {ds.background!r}, but the checkpoint normalised "
                                    f"dataset {ds.name!r} with background {known_bg!r}; set data.background to match")
                mean, std, src = known["mean"], known["std"], "checkpoint"
            else:
                stats = tacsim_image_stats(ds.path) if background is None else None
                src = "tacsim metadata"
                if stats is None:
                    stats = image_stats(ref.index, d["image_stats_samples"], background)
                    src = f"{min(d['image_stats_samples'], ref.n)} images"
                mean, std = stats
            if background is not None:
                src += ", median frame subtracted"
            self.image_norm[ds.name] = {"sensor": ds.sensor, "mean": list(mean), "std": list(std),
                                        "background": ds.background}
            t = {}
            if ds.label.kind in ("reg", "pose3", "pose6", "dense"):
                t = self._target_norm(ds, known_targets, tr, cfg.run["seed"])
                self.targets[(ds.name, ds.task)] = t
            # jitter acts on the image before its background is subtracted: in the loader
            jitter_on_loader = aug_jitter_on_loader(ds.augment, device_type) or background is not None
            pose = ds.decoder["type"] == "pose"
            train_geo = Geometry(img, random_crop=ds.augment["random_crop"] and not pose,
                                 crop_scale=tuple(ds.augment["crop_scale"]),
                                 hflip=0.5 if ds.augment["flips"] and not pose else 0.0,
                                 vflip=0.5 if ds.augment["flips"] and not pose else 0.0)
            if tr is not None:
                self.train.append(LoaderEntry(tr, train_geo, ds.augment["jitter"], jitter_on_loader, size_hint,
                                              t.get("mean"), t.get("std"), background))
            self.val.append(None if va is None else
                            LoaderEntry(va, Geometry(img), None, True, size_hint, t.get("mean"), t.get("std"),
                                        background))
            self.info.append({"dataset": ds.name, "sensor": ds.sensor, "encoder": ds.encoder, "task": ds.task,
                              "label": ds.label.name, "train_size": tr.n if tr else None,
                              "val_size": va.n if va else None, "image_size": list(size_hint),
                              "image_norm_from": src})
            n_tr = f"{tr.n} train" if tr else ""
            n_va = f"{va.n} val" if va else "no val"
            log(f"dataset {ds.name}: sensor {ds.sensor} -> encoder {ds.encoder}, task {ds.task}, "
                f"{', '.join(x for x in (n_tr, n_va) if x)}, images {size_hint[0]}x{size_hint[1]} (HxW), "
                f"mean/std from {src}")
            if tr and cfg.data["batch_size"] > tr.n:
                log(f"note: data.batch_size {cfg.data['batch_size']} is more than the {tr.n} train samples of "
                    f"{ds.name}: each batch holds samples more than once (in different crops and colours)")

    @staticmethod
    def _background(ds, ref, size_hint, n: int):
        """The frame subtracted from the dataset's images (None for background none): the median of its train
        split even when only evaluating, so training and `t3 eval` subtract the same frame; a dataset with no
        train split (evaluation only) uses the split it is evaluated on."""
        if ds.background == "none":
            return None
        train_dir = ds.path / ds.train_split
        index = ref.index
        if ref.index.split_dir != train_dir and train_dir.is_dir() and read_count(train_dir) != 0:
            index = index_split(train_dir)
        frame = background_frame(index, n)
        if tuple(frame.shape[:2]) != tuple(size_hint):
            raise UserError(f"dataset {ds.name}: its {ds.train_split}/ images are {frame.shape[1]}x{frame.shape[0]}"
                            f" px but its {ref.index.split_dir.name}/ images differ; background median needs one size")
        return frame

    def _target_norm(self, ds, known: dict, tr, seed: int) -> dict:
        """Target mean/std of (dataset, task): from the checkpoint, else fitted on the train split; when only
        evaluating a dataset the checkpoint never saw (zero-shot), a checkpoint entry of the same task (same
        encoder first). Its length must be the decoder's output size."""
        out = ds.decoder["out"]
        t = known.get((ds.name, ds.task))
        if t is None and ds.norm_from not in (None, NORM_FROM_INIT):
            t = {**self.targets[(ds.norm_from, ds.task)], "from": f"dataset {ds.norm_from}"}
        if t is not None and len(t["mean"]) != out:
            raise UserError(f"checkpoint meta targets[{ds.name!r}][{ds.task!r}]: {len(t['mean'])} values, but "
                            f"decoder {ds.task!r} has {out} outputs")
        if t is None and tr is None:
            # evaluation only (no train split loaded): zero-shot on a dataset the checkpoint never saw
            same = [(n, e) for (n, task), e in known.items() if task == ds.task and len(e["mean"]) == out]
            enc = [(n, e) for n, e in same if e.get("encoder") == ds.encoder]
            if same:
                name, e = (enc or same)[0]
                t = {**e, "from": f"checkpoint ({name})"}
        if t is None:
            fit_on = tr if tr is not None else SplitData(ds.name, ds.path / ds.train_split, ds.label, ds.pair_within,
                                                         limit=ds.train_limit, seed=seed)
            mean, std = fit_target_norm(fit_on, seed=seed)
            t = {"kind": ds.label.kind, "mean": mean, "std": std, "from": "train split"}
        if len(t["mean"]) != out or len(t["std"]) != out:
            raise UserError(f"dataset {ds.name}: target normalisation has {len(t['mean'])} values, decoder "
                            f"{ds.task!r} has {out} outputs")
        return {**t, "task": ds.task, "encoder": ds.encoder}

    def target_norm(self, ds) -> dict:
        return self.targets[(ds.name, ds.task)]

    def meta(self) -> dict:
        """What a checkpoint stores: image_norm {dataset: ...}, targets {dataset: {task: ...}}, datasets [...]."""
        targets = {}
        for (name, task), t in self.targets.items():
            targets.setdefault(name, {})[task] = t
        return {"image_norm": self.image_norm, "targets": targets, "datasets": self.info}


def init_dataset(ds, images: dict, targets: dict) -> str:
    """The init checkpoint's dataset whose normalisation `norm_from: init` takes: of the same task (same encoder
    first) when the task has targets, else any of the same encoder."""
    same_task = [n for (n, task) in targets if task == ds.task and n in images]
    pick = ([n for n in same_task if images[n].get("sensor") == ds.sensor or targets[(n, ds.task)].get("encoder")
             == ds.encoder] or same_task)
    if not pick and ds.decoder["type"] in ("cls", "mae"):
        pick = [n for n, e in images.items() if e.get("sensor") == ds.sensor]
    if not pick:
        raise UserError(f"{ds.where}.norm_from: init, but model.init's checkpoint has no dataset of task "
                        f"{ds.task!r} (encoder {ds.encoder!r}) to take the normalisation from")
    return pick[0]


def target_table(stored: dict) -> dict:
    """{(dataset, task): entry} from a checkpoint's targets: {dataset: {task: entry}}, or the older
    {dataset: entry-with-task} (one task per dataset)."""
    table = {}
    for name, v in (stored or {}).items():
        if not isinstance(v, dict):
            continue
        if "mean" in v:      # older checkpoints
            if v.get("task"):
                table[(name, v["task"])] = v
            continue
        for task, e in v.items():
            if isinstance(e, dict) and "mean" in e and "std" in e:
                table[(name, task)] = e
    return table


def aug_jitter_on_loader(aug: dict, device_type: str) -> bool:
    """Where colour jitter runs: in the loader (OpenCV, ~18x faster than batched torch on this CPU) or on
    the training device (batched torch, the better place on a GPU)."""
    if aug["jitter_on"] == "loader":
        return True
    if aug["jitter_on"] == "device":
        return False
    return device_type != "cuda"
