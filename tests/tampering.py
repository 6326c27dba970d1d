"""Datasets altered on purpose, for the tests that a reader refuses them."""
import hashlib
import json


def rehash(ds):
    """What a careless (or hostile) producer does: a manifest that matches the altered files, so
    that only the reader's own checks of their content stand between them and a result."""
    m = json.loads((ds / "manifest.json").read_text())
    for rel in m["files"]:
        p = ds / rel
        if p.is_file() and not p.is_symlink():
            b = p.read_bytes()
            m["files"][rel] = {"sha256": hashlib.sha256(b).hexdigest(), "bytes": len(b)}
    (ds / "manifest.json").write_text(json.dumps(m))
