"""The shipped `t3` configs (YAML data files in this folder, installed with the package as `tacsim.configs`).

`t3 init-config NAME` copies one to the current folder, so a pip install without the repository can train."""
from pathlib import Path

CONFIG_DIR = Path(__file__).parent


def list_configs():
    """Names of the shipped configs: file stems, and `pretrain/<stem>` for the pre-training recipe's files."""
    return sorted(p.relative_to(CONFIG_DIR).with_suffix("").as_posix() for p in CONFIG_DIR.rglob("*.yaml"))
