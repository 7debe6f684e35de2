"""Run folders: where a run writes, refused when that would mix two runs or leave ``runs/``.

* ``--out`` on a folder that already holds files is refused unless ``overwrite`` is asked for;
  then it is emptied first, and only if it looks like a run folder (it has a ``scenario.toml``),
  so a mistyped ``--out ~`` cannot wipe a home directory.
* ``--out`` naming a file, or a path that cannot be created, is a one-line error.
* The default folder ``runs/<scenario name>-<date>-<time>`` uses a name made safe for a path:
  a scenario named ``../../etc`` writes to ``runs/etc-...``, never outside ``runs/``.
"""

from __future__ import annotations

import datetime as _dt
import re
import shutil
from pathlib import Path

from testbed.errors import ConfigurationError


def safe_name(name: str) -> str:
    """``name`` with everything but letters, digits, ``.``, ``_`` and ``-`` replaced by ``-``,
    without leading dots or dashes (never empty, never a path)."""
    cleaned = re.sub(r"[^A-Za-z0-9._-]+", "-", str(name)).strip(".-")
    return cleaned[:80] or "run"


def default_run_folder(name: str, root: str | Path = "runs") -> Path:
    """``root/<safe name>-<date>-<time>`` (with ``-2``, ``-3`` ... if taken)."""
    stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    base = f"{safe_name(name)}-{stamp}"
    folder = Path(root) / base
    k = 1
    while folder.exists():
        k += 1
        folder = Path(root) / f"{base}-{k}"
    return folder


def prepare_run_folder(folder: str | Path, overwrite: bool = False) -> Path:
    """Create ``folder`` for a new run; refuse a file, a non-empty folder (unless ``overwrite``,
    which empties a previous run folder first) and a path that cannot be created."""
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise ConfigurationError(f"--out {folder}: that is a file, not a folder; give a folder for the run "
                                 "(it is created if missing)")
    if folder.is_dir():
        contents = list(folder.iterdir())
        if contents:
            if not overwrite:
                raise ConfigurationError(
                    f"--out {folder}: the folder is not empty ({len(contents)} entries, e.g. {contents[0].name}); "
                    "two runs in one folder would mix their logs: give another --out, or add --overwrite to "
                    "empty it first")
            if not (folder / "scenario.toml").is_file():
                raise ConfigurationError(
                    f"--out {folder} --overwrite: the folder does not look like a run folder (no scenario.toml), "
                    "so it is not emptied; give a new or a run folder")
            for entry in contents:
                if entry.is_dir() and not entry.is_symlink():
                    shutil.rmtree(entry)
                else:
                    entry.unlink()
    try:
        folder.mkdir(parents=True, exist_ok=True)
        probe = folder / ".write-test"
        probe.write_text("")
        probe.unlink()
    except OSError as error:
        raise ConfigurationError(f"--out {folder}: cannot create or write the run folder "
                                 f"({error.strerror or error}); give a path you can write") from None
    return folder
