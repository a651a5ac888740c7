"""`t3 init-config [NAME ...] [--out DIR]`: copy shipped configs (package data) into a folder, for pip installs
that have no repository `configs/`. Without a name: list them."""
from pathlib import Path


def add_arguments(p, name):
    p.add_argument("names", nargs="*", metavar="NAME", help="config name(s) (see the list without a name), or all")
    p.add_argument("--out", default="configs", metavar="DIR", help="folder to write NAME.yaml into (default: configs)")
    p.add_argument("--overwrite", action="store_true", help="replace a file of the same name")


def run(args):
    from tacsim.configs import CONFIG_DIR, list_configs
    from tacsim.errors import UserError
    from tacsim.io import atomic_write, short_repr

    available = list_configs()
    if not args.names:
        for n in available:
            print(n)
        return 0
    names = available if args.names == ["all"] else args.names
    for n in names:
        if n not in available:
            raise UserError(f"init-config {short_repr(n)}: unknown config; available: {', '.join(available)}")
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise UserError(f"--out {out}: exists and is not a folder")
    if out.is_symlink():
        raise UserError(f"--out {out}: is a symbolic link; give the real folder")
    targets = [out / f"{n}.yaml" for n in names]
    for t in targets:
        if (t.exists() or t.is_symlink()) and not args.overwrite:
            raise UserError(f"{t}: exists; use --overwrite or another --out")
    try:
        out.mkdir(parents=True, exist_ok=True)
        for n, t in zip(names, targets):
            t.parent.mkdir(parents=True, exist_ok=True)   # pretrain/<name>
            atomic_write(t, (CONFIG_DIR / f"{n}.yaml").read_bytes())
            print(t)
    except OSError as e:
        raise UserError(f"--out {out}: cannot write ({e.strerror or e})") from None
    return 0
