"""The shipped `t3` configs (YAML data files in this folder, installed with the package as `tacsim.configs`).

`t3 init-config NAME` copies one to the current folder, so a pip install without the repository can train."""
from pathlib import Path

CONFIG_DIR = Path(__file__).parent


def list_configs():
    """Names (file stems) of the shipped configs."""
    return sorted(p.stem for p in CONFIG_DIR.glob("*.yaml"))
