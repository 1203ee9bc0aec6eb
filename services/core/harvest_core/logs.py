"""``harvest logs``: the output of a launch's processes, from ``<log_dir>/<name>.log`` and its rotated backups.

Pure file handling (no Zenoh). :func:`tail` gives the last lines of a process's log across its rotation
(``name.log.2``, ``name.log.1``, ``name.log``: oldest first); :class:`Follower` yields lines as they are written
and follows a rotation (the launcher's ``RotatingFileHandler`` renames ``name.log`` to ``name.log.1`` and starts
a new one) or a truncation without losing or repeating lines.

Which launch `harvest logs` shows without -m: every launcher registers itself (:func:`register_launch`: name,
log folder, pid, start time) in the user's state folder (``$HARVEST_STATE_DIR``, else
``$XDG_STATE_HOME/harvest``, else ``~/.local/state/harvest``) and marks itself stopped when it stops;
:func:`choose_launch` picks the newest launch still running, else the newest one (as ``ros2``'s ``log/latest``).
"""

from __future__ import annotations

import json
import os
import re
import time
from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

_BACKUP = re.compile(r"^(?P<name>.+)\.log(?:\.(?P<n>\d+))?$")


def process_logs(log_dir: Path) -> dict[str, list[Path]]:
    """Per process name, its log files oldest first (backups by decreasing number, then the live file)."""
    found: dict[str, list[tuple[int, Path]]] = {}
    if not log_dir.is_dir():
        return {}
    for p in log_dir.iterdir():
        m = _BACKUP.match(p.name)
        if m and p.is_file():
            # the live file sorts last (backup number 0), the oldest backup first
            found.setdefault(m["name"], []).append((int(m["n"] or 0), p))
    return {name: [p for _, p in sorted(files, key=lambda t: -t[0])] for name, files in sorted(found.items())}


def tail(files: list[Path], n: int) -> list[str]:
    """The last ``n`` lines over ``files`` (oldest first); reads from the newest back only as far as needed."""
    out: deque[str] = deque(maxlen=n) if n > 0 else deque()
    if n <= 0:
        return []
    need = n
    chunks: list[list[str]] = []
    for p in reversed(files):
        lines = p.read_text(errors="replace").splitlines()
        chunks.append(lines[-need:])
        need -= len(chunks[-1])
        if need <= 0:
            break
    for c in reversed(chunks):
        out.extend(c)
    return list(out)


class Follower:
    """New lines of one live log file, across rotation and truncation; :meth:`poll` returns what is new."""

    def __init__(self, path: Path, from_end: bool = True) -> None:
        self.path = path
        self._ino: int | None = None
        self._pos = 0
        self._partial = ""
        if from_end and path.exists():
            st = path.stat()
            self._ino, self._pos = st.st_ino, st.st_size

    def poll(self) -> list[str]:
        lines: list[str] = []
        try:
            st = self.path.stat()
        except FileNotFoundError:
            return lines
        if self._ino is not None and st.st_ino != self._ino:
            # rotated: finish the old file (now name.log.1) first, then start the new one from its beginning
            rotated = self.path.with_name(self.path.name + ".1")
            if rotated.exists() and rotated.stat().st_ino == self._ino:
                lines += self._read(rotated)
            self._pos, self._partial = 0, ""
        elif st.st_size < self._pos:  # truncated in place
            self._pos, self._partial = 0, ""
        self._ino = st.st_ino
        lines += self._read(self.path)
        return lines

    def _read(self, path: Path) -> list[str]:
        with path.open("rb") as f:
            f.seek(self._pos)
            data = f.read()
            self._pos = f.tell()
        text = self._partial + data.decode(errors="replace")
        *complete, self._partial = text.split("\n")
        return complete


def follow(followers: dict[str, Follower], stop, interval_s: float = 0.25) -> Iterator[tuple[str, str]]:
    """``(name, line)`` as lines arrive in any of the files, until ``stop`` (a threading.Event) is set."""
    while not stop.is_set():
        for name, f in followers.items():
            for line in f.poll():
                yield name, line
        stop.wait(interval_s)


# The manifest whose logs `harvest logs` shows when no launch is registered and none is named: set by the package
# that ships it (harvest_bringup registers its demo manifest with its commands), so core depends on no package
# above it.
_default_manifest: str | None = None


def set_default_manifest(manifest: str | os.PathLike) -> None:
    """Make ``manifest`` the one :func:`log_dir_of` reads when it is given none."""
    global _default_manifest
    _default_manifest = str(manifest)


def log_dir_of(manifest: str | os.PathLike | None) -> Path:
    """The ``log_dir`` of a launch manifest (the default manifest's, :func:`set_default_manifest`, when none is
    given; ConfigError when there is none)."""
    from .errors import ConfigError
    from .launch import load_manifest

    if manifest is None:
        if _default_manifest is None:
            raise ConfigError("--manifest", "no launch registered and no default manifest: give -m or --log-dir")
        manifest = _default_manifest
    return Path(load_manifest(str(manifest)).launch.log_dir)


# ---- which launch: the registry of launches ----------------------------------------------------------------------
KEEP_LAUNCHES = 50  # registry entries kept (the newest)


def state_dir() -> Path:
    """The user's harvest state folder (the launch registry lives in its ``launches/``)."""
    if os.environ.get("HARVEST_STATE_DIR"):
        return Path(os.environ["HARVEST_STATE_DIR"])
    base = os.environ.get("XDG_STATE_HOME") or str(Path.home() / ".local" / "state")
    return Path(base) / "harvest"


@dataclass(frozen=True)
class LaunchEntry:
    """One launch as its launcher registered it."""

    path: Path  # the registry file
    name: str
    log_dir: Path
    pid: int
    started: float  # unix time
    stopped: float | None

    @property
    def running(self) -> bool:
        """Not marked stopped and its launcher alive (a launcher killed outright never marks itself)."""
        return self.stopped is None and pid_alive(self.pid)

    def describe(self) -> str:
        when = time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(self.started))
        if self.running:
            return f"launch '{self.name}' (running since {when}, pid {self.pid})"
        ended = f"stopped {time.strftime('%H:%M:%S', time.localtime(self.stopped))}" if self.stopped else "ended"
        return f"launch '{self.name}' (started {when}, {ended})"


def pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process: alive
        return True
    return True


def register_launch(name: str, log_dir: str | os.PathLike, pid: int | None = None) -> Path | None:
    """Record a starting launch; returns its registry file (None when the state folder is not writable: the
    launch goes on, `harvest logs` just cannot find it without -m)."""
    pid = os.getpid() if pid is None else pid
    folder = state_dir() / "launches"
    entry = {"name": name, "log_dir": str(Path(log_dir).resolve()), "pid": pid, "started": time.time()}
    try:
        folder.mkdir(parents=True, exist_ok=True)
        path = folder / f"{time.time_ns()}-{pid}.json"
        path.write_text(json.dumps(entry))
        for old in sorted(folder.glob("*.json"))[:-KEEP_LAUNCHES]:
            old.unlink(missing_ok=True)
    except OSError:
        return None
    return path


def mark_stopped(path: Path | None) -> None:
    if path is None:
        return
    try:
        entry = json.loads(path.read_text())
        entry["stopped"] = time.time()
        path.write_text(json.dumps(entry))
    except (OSError, ValueError):
        pass


def known_launches() -> list[LaunchEntry]:
    """The registered launches, newest first."""
    folder = state_dir() / "launches"
    out = []
    for p in sorted(folder.glob("*.json"), reverse=True) if folder.is_dir() else []:
        try:
            e = json.loads(p.read_text())
            out.append(LaunchEntry(p, e["name"], Path(e["log_dir"]), int(e["pid"]), float(e["started"]),
                                   e.get("stopped")))  # fmt: skip
        except (OSError, ValueError, KeyError, TypeError):
            continue
    out.sort(key=lambda e: e.started, reverse=True)
    return out


def choose_launch(launches: list[LaunchEntry] | None = None) -> LaunchEntry | None:
    """The launch `harvest logs` shows by default: the newest one running, else the newest one whose logs are
    still there, else None."""
    launches = known_launches() if launches is None else launches
    with_logs = [e for e in launches if e.log_dir.is_dir()]
    running = [e for e in with_logs if e.running]
    candidates = running or with_logs
    return candidates[0] if candidates else None
