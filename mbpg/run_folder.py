"""Run folders: the out folder of one run, writable, locked and holding that run's results only.

:class:`RunFolder` is held for a run: :func:`check_writable` before any job starts, a lock
(``run.lock``: ``flock``, else a pid file) against a second run into the folder, a refusal of
another run's results (:func:`earlier_results`) unless resumed or overwritten, and the run's
manifest ``run.json`` (what was asked and every job's key), compared with the jobs of a resume.
Every refusal is a one-line :class:`RunFolderError` naming the folder.
"""

from __future__ import annotations

import errno
import json
import os
import re
import shutil
import socket
import tempfile
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from mbpg.jobs import _atomic_write_text, _difference_text, _shown, describe, first_difference

RUN_FILE = "run.json"
LOCK_FILE = "run.lock"
RUN_FORMAT = "mbpg-run-v1"
RESULT_FILES = ("curves.csv", "curves.png", "summary.json")

try:
    import fcntl as _fcntl
except ImportError:  # pragma: no cover - not on Windows: an exclusive lock file instead
    _fcntl = None


class RunFolderError(ValueError):
    """An out folder that cannot take this run: not writable, in use by another run, holding
    another run's results, or resumed with another configuration (one line, naming the folder)."""


def check_writable(folder: str | Path, what: str = "out_dir") -> Path:
    """Create ``folder`` if needed and write (and remove) a file in it; :class:`RunFolderError`
    names ``what`` and the path if it is a file or cannot be created or written."""
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise RunFolderError(f"{what}: {folder} is a file, not a folder")
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise RunFolderError(f"{what}: cannot create the folder {folder}: {exc.strerror or exc}") from None
    try:
        fd, probe = tempfile.mkstemp(dir=folder, prefix=".write-test.", suffix=".tmp")
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise RunFolderError(f"{what}: cannot write in {folder}: {exc.strerror or exc}") from None
    return folder


class _FolderLock:
    """An exclusive lock on a folder: ``flock`` on ``run.lock`` (released by the kernel when the
    holder dies, even by SIGKILL), else an exclusive-create ``run.lock.pid`` whose holder is
    checked alive (on the same host) before it is taken as stale."""

    def __init__(self, folder: Path) -> None:
        self.folder = folder
        self._fd: int | None = None
        self._pid_file: Path | None = None

    @staticmethod
    def _me() -> str:
        return f"pid {os.getpid()} on {socket.gethostname()}"

    def _busy(self, holder: str) -> RunFolderError:
        return RunFolderError(
            f"out_dir: {self.folder} is in use by another run ({holder or 'holder unknown'}); wait for "
            "it to end or choose another folder"
        )

    def acquire(self) -> None:
        if _fcntl is not None:
            path = self.folder / LOCK_FILE
            try:
                fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
            except OSError as exc:
                raise RunFolderError(
                    f"out_dir: cannot open the lock file {path}: {exc.strerror or exc}"
                ) from None
            try:
                _fcntl.flock(fd, _fcntl.LOCK_EX | _fcntl.LOCK_NB)
            except OSError as exc:
                held = exc.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES)
                holder = os.pread(fd, 200, 0).decode(errors="replace").strip() if held else ""
                os.close(fd)
                if held:
                    raise self._busy(holder) from None
                # flock is not supported on this file system (some network ones): the pid file below
            else:
                os.ftruncate(fd, 0)
                os.pwrite(fd, (self._me() + "\n").encode(), 0)
                self._fd = fd
                return
        self._acquire_pid_file()

    def _acquire_pid_file(self) -> None:
        path = self.folder / (LOCK_FILE + ".pid")
        for attempt in range(2):
            try:
                fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
            except FileExistsError:
                try:
                    holder = path.read_text().strip()
                except OSError:
                    holder = ""
                if attempt == 0 and _dead_holder(holder):
                    path.unlink(missing_ok=True)
                    continue
                raise self._busy(f"{holder}; delete {path} if no run is writing there") from None
            with os.fdopen(fd, "w") as fh:
                fh.write(self._me() + "\n")
            self._pid_file = path
            return

    def release(self) -> None:
        if self._fd is not None:
            fd, self._fd = self._fd, None
            if _fcntl is not None:
                _fcntl.flock(fd, _fcntl.LOCK_UN)
            os.close(fd)
        if self._pid_file is not None:
            self._pid_file.unlink(missing_ok=True)
            self._pid_file = None


def _dead_holder(holder: str) -> bool:
    """Whether ``"pid N on HOST"`` names a process of this host that no longer exists."""
    match = re.fullmatch(r"pid (\d+) on (.+)", holder)
    if match is None or match.group(2) != socket.gethostname() or os.name != "posix":
        return False
    try:
        os.kill(int(match.group(1)), 0)
    except ProcessLookupError:
        return True
    except OSError:
        return False
    return False


def earlier_results(folder: str | Path) -> list[str]:
    """The results of a run in ``folder``, as paths relative to it: ``curves.csv``,
    ``curves.png``, ``summary.json``, the files of ``jobs/`` and the folders of ``checkpoints/``."""
    folder = Path(folder)
    found = [name for name in RESULT_FILES if (folder / name).exists()]
    for sub in ("jobs", "checkpoints"):
        if (folder / sub).is_dir():
            found += [f"{sub}/{p.name}" for p in sorted((folder / sub).iterdir()) if p.name[:1] != "."]
    return found


class RunFolder:
    """The out folder of one run, held from :meth:`open` to :meth:`close` (or as a context manager).

    :meth:`open` (before any job) checks that the folder can be written, locks it against a second
    run, and without ``resume`` refuses a folder holding another run's results (``overwrite``
    deletes them first); with ``resume`` it reads the folder's ``run.json``. :meth:`start` compares
    the run's job keys with that manifest (a resume of another configuration is refused, naming the
    job and the field) and writes the new one; :meth:`finish` records how the run ended.
    """

    def __init__(self, path: str | Path, *, resume: bool = False, overwrite: bool = False) -> None:
        if resume and overwrite:
            raise ValueError("resume, overwrite: choose one (resume continues a run, overwrite deletes it)")
        self.path = Path(path)
        self.resume = resume
        self.overwrite = overwrite
        self.saved: dict[str, Any] | None = None
        """The manifest found in the folder on a resume (None: none)."""
        self.manifest: dict[str, Any] = {}
        self._lock = _FolderLock(self.path)

    @property
    def manifest_path(self) -> Path:
        return self.path / RUN_FILE

    def open(self) -> RunFolder:
        check_writable(self.path)
        self._lock.acquire()
        try:
            self._check_contents()
            check_writable(self.path / "jobs")  # where every job writes its result
        except BaseException:
            self._lock.release()
            raise
        return self

    def _check_contents(self) -> None:
        found = earlier_results(self.path)
        if not self.resume:
            if found and not self.overwrite:
                shown = ", ".join(found[:3]) + (", ..." if len(found) > 3 else "")
                raise RunFolderError(
                    f"out_dir: {self.path} holds the results of an earlier run ({shown}); pass resume to "
                    "continue it, or choose an empty folder (overwrite=True deletes them)"
                )
            for name in found:
                target = self.path / name
                if target.is_dir():
                    shutil.rmtree(target)
                else:
                    target.unlink(missing_ok=True)
            self.manifest_path.unlink(missing_ok=True)
            return
        if self.manifest_path.exists():
            self.saved = self._read_manifest()
        elif found:
            raise RunFolderError(
                f"out_dir: {self.path} holds results ({found[0]}, ...) but no {RUN_FILE} to check them "
                "against (an older version's run, or files put there by hand); choose an empty folder"
            )

    def _read_manifest(self) -> dict[str, Any]:
        path = self.manifest_path
        try:
            manifest = json.loads(path.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise RunFolderError(f"{path}: not a run manifest ({exc}); choose an empty folder") from None
        if not isinstance(manifest, dict) or manifest.get("format") != RUN_FORMAT:
            found = manifest.get("format") if isinstance(manifest, dict) else type(manifest).__name__
            raise RunFolderError(
                f"{path}: format: expected {RUN_FORMAT!r}, got {found!r}; choose an empty folder"
            )
        jobs = manifest.get("jobs")
        if not isinstance(jobs, dict) or not all(isinstance(k, dict) for k in jobs.values()):
            raise RunFolderError(f"{path}: jobs: expected an object of job keys, got {_shown(jobs)}")
        return manifest

    def start(self, jobs: Mapping[str, Mapping[str, Any]], asked: Mapping[str, Any]) -> None:
        """Compare ``jobs`` (``{name: key}``) with the manifest of a resumed run, then write
        ``run.json`` (format, what was ``asked``, the job keys, ``status: running``)."""
        jobs = json.loads(json.dumps({name: dict(key) for name, key in jobs.items()}))
        if self.saved is not None:
            before = self.saved["jobs"]
            for name, key in jobs.items():
                diff = first_difference(before[name], key) if name in before else None
                if diff is not None:
                    raise RunFolderError(
                        f"{self.manifest_path}: a resume with another configuration: job {name}: "
                        f"{_difference_text(diff)}; resume with the settings of the run there, or choose "
                        "an empty folder"
                    )
            gone, new = sorted(set(before) - set(jobs)), sorted(set(jobs) - set(before))
            if gone or new:
                raise RunFolderError(
                    f"{self.manifest_path}: a resume with other jobs: jobs: {_shown(gone)} there only, "
                    f"{_shown(new)} now only; resume with the entries and seeds of the run there, or "
                    "choose an empty folder"
                )
        self.manifest = {
            "format": RUN_FORMAT,
            "asked": json.loads(json.dumps(describe(dict(asked)))),
            "jobs": jobs,
            "status": "running",
            "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
            "host": socket.gethostname(),
            "pid": os.getpid(),
            "resumed": self.saved is not None,
        }
        self._write_manifest()

    def finish(self, status: str, **extra: Any) -> None:
        """Record in ``run.json`` how the run ended (``finished``, ``failed``) and ``extra`` fields."""
        if self.manifest:
            self.manifest.update(status=status, ended=time.strftime("%Y-%m-%dT%H:%M:%S%z"), **extra)
            self._write_manifest()

    def _write_manifest(self) -> None:
        _atomic_write_text(self.manifest_path, json.dumps(self.manifest, indent=1) + "\n")

    def close(self) -> None:
        self._lock.release()

    def __enter__(self) -> RunFolder:
        return self.open()

    def __exit__(self, *exc: Any) -> None:
        self.close()
