"""Scene files edited one key at a time, for the bad-input tests."""
import yaml


def base(path: str = "scenes/ci-small.yaml") -> dict:
    with open(path) as f:
        return yaml.safe_load(f)


def edit(path: str, value=None, delete: bool = False) -> dict:
    """ci-small as a mapping with the dotted key ``path`` set to ``value`` (or deleted)."""
    d = base()
    node = d
    keys = path.split(".")
    for k in keys[:-1]:
        node = node[k]
    if delete:
        del node[keys[-1]]
    else:
        node[keys[-1]] = value
    return d
