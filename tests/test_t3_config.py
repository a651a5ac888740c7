"""T3 config validation: every mistake fails before training with one message naming the dotted key."""
import copy

import pytest
import yaml

from t3_shards import config, write_dataset
from tacsim.errors import UserError
from tacsim.t3.config import apply_overrides, load_config, validate


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    r = tmp_path_factory.mktemp("cfgdata")
    write_dataset(r, "gantry_svelte", "svelte", n_train=6, n_val=2)
    write_dataset(r, "gantry_mini", "mini", n_train=6, n_val=2)
    return r


@pytest.fixture
def base(root, tmp_path):
    return config(root, tmp_path / "run", [{"folder": "gantry_svelte", "sensor": "svelte", "task": "cls_cnc"}],
                  phase="multitask")


def _err(raw, match, **kw):
    with pytest.raises(UserError, match=match):
        validate(raw, **kw)


def test_valid_config_resolves_defaults(base):
    cfg = validate(base)
    ds = cfg.datasets[0]
    assert ds.name == "gantry_svelte" and ds.encoder == "svelte" and ds.label.name == "obj_idx"
    assert ds.decoder == {"type": "cls", "out": 6}
    assert cfg.train["mask_ratio"] == 0.8 and cfg.data["weighting"] == "sqrt"
    assert cfg.augment["jitter"] == {"brightness": 0.4, "contrast": 0.4, "saturation": 0.5, "hue": 0.3}


def test_unknown_keys_name_the_dotted_path(base):
    bad = copy.deepcopy(base)
    bad["train"]["stepz"] = 3
    _err(bad, r"^<dict>: unknown key 'train.stepz' \(did you mean 'steps'\?\); allowed keys in 'train': phase, steps")
    bad = copy.deepcopy(base)
    bad["data"]["datasets"][0]["sensr"] = "x"
    _err(bad, r"unknown key 'data.datasets\[0\].sensr' \(did you mean 'sensor'\?\)")
    bad = copy.deepcopy(base)
    bad["augment"] = {"jitter": {"hue": 0.1, "gamma": 2}}
    _err(bad, r"unknown key 'augment.jitter.gamma'")
    bad = copy.deepcopy(base)
    bad["model"]["decoders"] = {"cls_x": {"type": "cls", "out": 3, "pool": "mean"}}
    _err(bad, r"field 'model.decoders.cls_x': unknown key\(s\) \['pool'\]")


def test_wrong_types_and_values(base):
    bad = copy.deepcopy(base)
    bad["train"]["steps"] = "many"
    _err(bad, r"field 'train.steps': 'many' has the wrong type; allowed: an integer")
    bad = copy.deepcopy(base)
    bad["train"]["freeze_trunk"] = 1
    _err(bad, r"field 'train.freeze_trunk': 1 has the wrong type; allowed: a boolean")
    bad = copy.deepcopy(base)
    bad["model"]["size"] = "huge"
    _err(bad, r"field 'model.size': 'huge' is not allowed; allowed: 'tiny', 'small', 'medium' or 'large'")
    bad = copy.deepcopy(base)
    bad["model"]["img_size"] = 50
    _err(bad, r"field 'model.img_size': 50: .*multiple of 16")
    bad = copy.deepcopy(base)
    bad["train"]["mask_ratio"] = 1.0
    _err(bad, r"field 'train.mask_ratio': 1.0 is out of range; allowed: in \[0, 1\)")
    bad = copy.deepcopy(base)
    del bad["train"]["steps"]
    _err(bad, r"field 'train.steps': missing; required")


def test_missing_dataset_folder(base):
    bad = copy.deepcopy(base)
    bad["data"]["datasets"][0]["folder"] = "cnc_Wedge"
    _err(bad, r"field 'data.datasets\[0\].folder': .*cnc_Wedge not found")
    bad["data"]["datasets"][0]["folder"] = "panda_*"
    _err(bad, r"field 'data.datasets\[0\].folder': .*panda_\* matches no dataset folder")


def test_task_without_decoder_and_label_mismatch(base):
    bad = copy.deepcopy(base)
    bad["data"]["datasets"][0]["task"] = "cls_probe_shape"
    _err(bad, r"field 'data.datasets\[0\].task': 'cls_probe_shape' has no decoder; declare it as model.decoders.cls_probe_shape")
    bad["model"]["decoders"] = {"cls_probe_shape": {"type": "cls", "out": 6}}
    with pytest.raises(UserError, match=r"field 'data.datasets\[0\].label': required for task 'cls_probe_shape'"):
        validate(bad)
    bad["data"]["datasets"][0]["label"] = "xyz"
    _err(bad, r"field 'data.datasets\[0\].label': xyz gives pose3 labels but task 'cls_probe_shape' has a cls decoder")
    bad["data"]["datasets"][0]["label"] = "obj_idx"
    assert validate(bad).datasets[0].decoder == {"type": "cls", "out": 6}


def test_sensor_without_encoder_and_zero_shot_map(base):
    raw = copy.deepcopy(base)
    raw["model"]["encoders"] = ["wedge"]
    _err(raw, r"field 'data.datasets\[0\].sensor': 'svelte' has no encoder; model.encoders is \['wedge'\]")
    raw["model"]["sensor_map"] = {"svelte": "wedge"}
    cfg = validate(raw)
    assert cfg.datasets[0].encoder == "wedge" and cfg.encoders == ["wedge"]


def test_phase_rules(base, root, tmp_path):
    mae = copy.deepcopy(base)
    mae["train"]["phase"] = "mae"
    _err(mae, r"field 'data.datasets\[0\].task': 'cls_cnc' in train.phase mae")
    two = config(root, tmp_path / "r", [{"folder": "gantry_svelte", "sensor": "svelte", "task": "cls_cnc"},
                                        {"folder": "gantry_mini", "sensor": "mini", "task": "cls_cnc"}],
                 phase="finetune")
    _err(two, r"field 'data.datasets': train.phase finetune trains one sensor-task pair")
    _err(base, r"field 'train.phase': 'multitask' is run by `t3 pretrain`", command="finetune")


def test_yaml_file_env_expansion_globs_and_overrides(root, tmp_path, monkeypatch):
    monkeypatch.setenv("T3_TEST_ROOT", str(root))
    raw = config("${T3_TEST_ROOT}", tmp_path / "run", [{"folder": "gantry_*", "sensor": "svelte"}])
    path = tmp_path / "c.yaml"
    path.write_text(yaml.safe_dump(raw))
    cfg = load_config(path, overrides=["train.steps=7", "data.batch_size=2"])
    assert [d.name for d in cfg.datasets] == ["gantry_mini", "gantry_svelte"]
    assert cfg.train["steps"] == 7 and cfg.data["batch_size"] == 2
    with pytest.raises(UserError, match="expected KEY=VALUE"):
        apply_overrides(raw, ["train.steps"])
    with pytest.raises(UserError, match="no such file"):
        load_config(tmp_path / "missing.yaml")


def test_ready_configs_validate(tmp_path, monkeypatch):
    """Every configs/*.yaml is valid against the schema (on stand-in folders with the names it expects)."""
    from pathlib import Path

    cfg_dir = Path(__file__).resolve().parents[1] / "configs"
    files = sorted(cfg_dir.glob("*.yaml"))
    assert len(files) >= 7
    import re

    for f in files:
        raw = yaml.safe_load(f.read_text())
        root = str(raw["data"]["root"])
        for var in re.findall(r"\$\{(\w+)(?::-[^}]*)?\}", root):   # ${FOTA_ROOT:-...}, ${TACSIM_DATA:-...}, ...
            monkeypatch.setenv(var, str(tmp_path / var))
            root = re.sub(r"\$\{" + var + r"(?::-[^}]*)?\}", str(tmp_path / var), root)
        base = Path(root)
        for d in raw["data"]["datasets"]:
            (base / d["folder"].replace("*", "x") / "train").mkdir(parents=True, exist_ok=True)
        # without an init checkpoint, norm_from: init has nothing to take the normalisation from
        overrides = ["model.init=null"] + [f"data.datasets.{i}.norm_from=null"
                                           for i, d in enumerate(raw["data"]["datasets"]) if d.get("norm_from") == "init"]
        cfg = load_config(f, overrides=overrides)
        assert cfg.datasets, f
        assert cfg.train["phase"] in ("mae", "multitask", "finetune")
