"""Output folders: checked before anything runs, never mixed with another run, cleared only on request.

A run takes seconds to hours; finding only at the end that ``--out`` is a file, sits under a file, or
cannot be written loses the flight. And writing into a folder that holds another run mixes the two
(a ``--no-report`` run left the previous scenario's ``report.html`` beside its own summary). So
:func:`prepare_output_dir` is called before the certificate and the flight, by ``cosim run``,
``cosim sweep`` and :func:`cosim.api.run`:

* the path must be a folder or not exist yet, and its nearest existing ancestor must be a folder this
  process can create files in (probed with an unnamed temporary file, which also works for root and on
  read-only file systems where permission bits say nothing);
* a folder that holds cosim output (any file named in :data:`RUN_FILES` or :data:`SWEEP_FILES`, or the
  ``runs/`` and ``certificates/`` folders of a sweep) is refused -- except a sweep folder for the sweep
  of the same name (``sweep.json``), which a sweep resumes on purpose;
* ``overwrite=True`` first deletes cosim's own output there: the files named above and, inside
  ``runs/`` and ``certificates/``, only entries named as cosim names them (a 12-hex-digit run id, a
  16-hex-digit certificate key, temporary ``.*.tmp`` entries). Anything else (a user's notes, a
  ``.git``) is left alone, and the folder itself is kept.

Nothing is created here: the folder is made when the results are saved, so bad input leaves no trace.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import tempfile
import tomllib
from pathlib import Path

from cosim.errors import InputError

#: Files a run writes (:meth:`cosim.results.RunResult.save`, :func:`cosim.report.write_report`).
RUN_FILES = ("timeseries.parquet", "timeseries.csv", "summary.json", "scenario.toml", "provenance.json",
             "timing.json", "report.html", "flight.acmi")
#: Files a sweep writes at its top level (:func:`cosim.campaign.run_sweep`); ``sweep.json`` names the sweep.
SWEEP_MARKER = "sweep.json"
SWEEP_FILES = ("table.parquet", "table.csv", "timing.json", "report.html", SWEEP_MARKER)
#: A sweep's sub-folders and the names cosim gives their entries.
SWEEP_DIRS = {"runs": re.compile(r"^([0-9a-f]{12}|\..*\.tmp)$"),
              "certificates": re.compile(r"^([0-9a-f]{16}\.json|\..*\.tmp)$")}


#: Longest name of one file or folder (bytes): NAME_MAX of Linux's and macOS's file systems.
MAX_NAME_BYTES = 255


def check_writable(path: Path, option: str = "--out") -> Path:
    """Raise :class:`InputError` on ``option`` unless ``path`` is, or can be created as, a writable folder."""
    path = Path(path)
    too_long = [part for part in path.parts if len(os.fsencode(part)) > MAX_NAME_BYTES]
    if too_long:
        raise InputError(option, str(path), f"has a name of {len(os.fsencode(too_long[0]))} bytes; a file system "
                         f"allows at most {MAX_NAME_BYTES} bytes a name")
    if path.exists() and not path.is_dir():
        raise InputError(option, str(path), "must be a folder (or a new name); it is a file")
    ancestor = path
    while not ancestor.exists():
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        raise InputError(option, str(path), f"cannot be created: {ancestor} is a file, not a folder")
    try:
        with tempfile.TemporaryFile(dir=ancestor):
            pass
    except OSError as exc:
        raise InputError(option, str(path), f"must be writable: cannot create files in {ancestor} "
                         f"({exc.strerror or exc})") from None
    return path


def check_writable_file(path: Path, option: str) -> Path:
    """Raise :class:`InputError` on ``option`` unless ``path`` names a file that can be written: not a folder,
    not empty, in a folder that exists or can be created (checked before the work that produces it)."""
    path = Path(path)
    if not str(path) or path.name in ("", ".", ".."):
        raise InputError(option, str(path), "must name a file, e.g. designed.toml")
    if path.is_dir():
        raise InputError(option, str(path), "must name a file; it is a folder")
    check_writable(path.parent, option)
    return path


def cosim_entries(path: Path) -> list[Path]:
    """cosim's own output inside ``path`` (top-level files and the sweep folders' cosim-named entries)."""
    found = [path / name for name in dict.fromkeys(RUN_FILES + SWEEP_FILES) if (path / name).is_file()]
    for sub, pattern in SWEEP_DIRS.items():
        if (path / sub).is_dir():
            found.extend(p for p in sorted((path / sub).iterdir()) if pattern.match(p.name))
    return found


def _describe(path: Path) -> str:
    """What the cosim output in ``path`` is, for the refusal."""
    marker = path / SWEEP_MARKER
    if marker.is_file():
        return f"the output of sweep '{_sweep_name(path)}'"
    if (path / "scenario.toml").is_file():
        try:
            name = tomllib.loads((path / "scenario.toml").read_text(encoding="utf-8")).get("name", "?")
        except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError):
            name = "?"
        return f"a cosim run of scenario '{name}'"
    if any((path / sub).is_dir() for sub in SWEEP_DIRS) or (path / "table.parquet").is_file():
        return "the output of a cosim sweep"
    return "cosim output"


def _sweep_name(path: Path) -> str | None:
    try:
        return json.loads((path / SWEEP_MARKER).read_text(encoding="utf-8")).get("sweep")
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, AttributeError):
        return None


def prepare_output_dir(path: str | Path, overwrite: bool = False, sweep: str | None = None,
                       option: str = "--out") -> Path:
    """Check an output folder before anything runs; with ``overwrite``, delete cosim's output in it.

    Parameters
    ----------
    path : path
        The folder a run (or a sweep) will write.
    overwrite : bool
        Delete cosim's own output there first (module docstring) instead of refusing it.
    sweep : str or None
        The name of the sweep that will write there: a folder holding that sweep's output is resumed,
        not refused. ``None`` for a single run.
    option : str
        The name of the setting, for messages (``--out``, ``out``).

    Returns
    -------
    Path
        ``path`` (not created: the caller creates it when it saves).

    Raises
    ------
    InputError
        ``path`` is a file, cannot be written, or holds other cosim output and ``overwrite`` is false.
    """
    path = check_writable(Path(path), option)
    if not path.is_dir():
        return path
    entries = cosim_entries(path)
    if not entries:
        return path
    same_sweep = sweep is not None and (
        _sweep_name(path) == sweep
        # a sweep folder written before sweeps named themselves: resumed as before
        or (not (path / SWEEP_MARKER).exists() and not (path / "summary.json").exists()
            and (path / "runs").is_dir())
    )
    if same_sweep and not overwrite:
        return path
    if not overwrite:
        raise InputError(option, str(path), f"holds {_describe(path)}; pass --overwrite (overwrite=True) to "
                         "replace it, or choose another folder")
    for entry in entries:
        if entry.is_dir():
            shutil.rmtree(entry)
        else:
            entry.unlink()
    for sub in SWEEP_DIRS:
        if (path / sub).is_dir() and not any((path / sub).iterdir()):
            (path / sub).rmdir()
    return path


def mark_sweep(path: Path, name: str) -> None:
    """Write ``sweep.json`` (the sweep's name) into a sweep folder, so that only that sweep resumes there."""
    (Path(path) / SWEEP_MARKER).write_text(json.dumps({"sweep": name}) + "\n", encoding="utf-8")
