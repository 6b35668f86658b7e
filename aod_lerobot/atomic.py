"""Files that are whole or absent: written beside their destination and renamed into place.

A rename within one folder is atomic, so a crash, a kill or a full disk leaves the old file (or none)
and never half a new one. The temporary name is unique per call (`mkstemp`), so several processes
writing into one folder (benchmark workers, Ray tasks) never write into each other's temporary file.
"""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

_UMASK = os.umask(0)  # read once: os.umask can only be read by setting it
os.umask(_UMASK)


@contextmanager
def atomic_path(path: str | Path, *, keep_suffix: bool = False) -> Iterator[Path]:
    """Yield a temporary path `.NAME.XXXX.tmp` next to `path` (a pattern readers of a folder can skip or
    sweep); on a clean exit it replaces `path`, on an exception it is removed and `path` is left as it
    was. `keep_suffix` ends the name in `path`'s suffix instead, for writers that pick the format by it
    (`np.savez` appends `.npz` to any other name, `savefig` reads the format from it)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    suffix = f".tmp{path.suffix}" if keep_suffix else ".tmp"
    fd, name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix, dir=path.parent)
    os.close(fd)
    tmp = Path(name)
    os.chmod(tmp, 0o666 & ~_UMASK)  # mkstemp's 0600 would make a shared memory or dataset file private
    try:
        yield tmp
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_text(path: str | Path, text: str) -> Path:
    with atomic_path(path) as tmp:
        tmp.write_text(text)
    return Path(path)


def write_json(path: str | Path, obj: object, **dumps: object) -> Path:
    """`json.dumps(obj, **dumps)` written atomically."""
    return write_text(path, json.dumps(obj, **dumps))
