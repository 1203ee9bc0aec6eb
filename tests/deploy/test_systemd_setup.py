"""deploy/README.md's systemd steps, run as written into a scratch root, create what the units need: the `User=`,
the `WorkingDirectory=` (owned by that user where the service writes) and the /etc/harvest files `ExecStart=`
reads."""

from __future__ import annotations

import os
import re
import shlex
import shutil
import subprocess
from pathlib import Path

import pytest

from tests.conftest import REPO

README = REPO / "deploy/README.md"
SECTION = "## One service on an edge device"


def readme_steps() -> list[list[str]]:
    """The `sudo ...` commands of the section's bash blocks, `&&` chains split, comments dropped."""
    text = README.read_text().split(SECTION, 1)[1]
    text = text.split("\n## ", 1)[0]
    steps = []
    for block in re.findall(r"```bash\n(.*?)```", text, re.S):
        for line in block.splitlines():
            for part in line.split("&&"):
                words = shlex.split(part, comments=True)
                if words and words[0] == "sudo":
                    steps.append(words[1:])
    return steps


def run_into(root: Path, steps: list[list[str]]) -> list[str]:
    """Each step with its target paths under ``root``; returns the units `systemctl enable` names."""
    enabled = []
    for words in steps:
        cmd, *rest = words
        if cmd in ("cp", "install"):
            args = [w for w in rest if not w.startswith("-")]
            if cmd == "install":  # drop the mode's value (-m 644)
                args = [w for i, w in enumerate(rest) if not w.startswith("-") and rest[i - 1] != "-m"]
            src, dst = REPO / args[0], root / args[1].lstrip("/")
            if args[1].endswith("/"):
                dst = dst / src.name
            # as cp does: the target folder must exist already (nothing creates /etc/harvest for it)
            assert dst.parent.is_dir(), f"`sudo {shlex.join(words)}`: {args[1]}'s folder does not exist yet"
            shutil.copy(src, dst)
        elif cmd in ("systemd-sysusers", "systemd-tmpfiles"):
            subprocess.run([cmd, f"--root={root}", *rest], check=True, capture_output=True, text=True, timeout=60)
        elif cmd == "systemctl":
            enabled += [w for w in rest if not w.startswith("-") and w not in ("enable", "start", "daemon-reload")]
        else:
            pytest.fail(f"deploy/README.md step `sudo {shlex.join(words)}` is not known to this test")
    return enabled


def unit_settings(path: Path, instance: str) -> dict[str, str]:
    out = {}
    for line in path.read_text().splitlines():
        key, sep, value = line.partition("=")
        if sep and not line.startswith("#"):
            out[key.strip()] = value.strip().replace("%i", instance)
    return out


@pytest.fixture
def root(tmp_path):
    for tool in ("systemd-sysusers", "systemd-tmpfiles"):
        if shutil.which(tool) is None:
            pytest.skip(f"{tool} is not installed")
    if os.geteuid() != 0:
        pytest.skip("systemd-tmpfiles chowns the folders it creates: needs root")
    for d in ("etc/sysusers.d", "etc/tmpfiles.d", "etc/systemd/system"):
        (tmp_path / d).mkdir(parents=True)
    return tmp_path


def test_the_readme_steps_create_the_user_and_folders_the_units_use(root):
    steps = readme_steps()
    assert steps, f"no sudo steps found in deploy/README.md's {SECTION!r}"
    enabled = run_into(root, steps)
    assert {"harvest@perception", "harvest-router"} <= set(enabled)
    users = {ln.split(":")[0]: ln.split(":") for ln in (root / "etc/passwd").read_text().splitlines()}
    groups = {ln.split(":")[0]: int(ln.split(":")[2]) for ln in (root / "etc/group").read_text().splitlines()}
    checked = 0
    for name in enabled:
        template = name.split("@")[0] + ("@" if "@" in name else "")
        unit = root / "etc/systemd/system" / f"{template}.service"
        assert unit.is_file(), f"systemctl enable {name}: {unit.name} was never copied to /etc/systemd/system"
        cfg = unit_settings(unit, name.partition("@")[2])
        user = cfg["User"]
        assert user in users, f"{unit.name}: User={user} is never created"
        uid, gid = int(users[user][2]), int(users[user][3])
        work = root / cfg["WorkingDirectory"].lstrip("/")
        assert work.is_dir(), f"{unit.name}: WorkingDirectory={cfg['WorkingDirectory']} is never created"
        st = work.stat()
        if cfg["WorkingDirectory"].startswith("/var/"):  # the service writes there (runs/, recordings)
            assert st.st_uid == uid, f"{cfg['WorkingDirectory']} is not owned by {user}"
        else:  # a configuration folder: the user reads it through its group
            assert st.st_gid in (gid, groups.get(user)) and st.st_mode & 0o050 == 0o050, oct(st.st_mode)
        for state in cfg.get("StateDirectory", "").split():
            assert (root / "var/lib" / state).is_dir()
        for word in shlex.split(cfg["ExecStart"]):
            if word.startswith("/etc/"):
                assert (root / word.lstrip("/")).is_file(), f"{unit.name}: ExecStart reads {word}, never installed"
                checked += 1
    assert checked >= 2  # the perception config and the router's Zenoh config
    assert (root / "etc/harvest").stat().st_mode & 0o007 == 0, "/etc/harvest holds certificates: not world-readable"


def test_the_scratch_root_run_catches_a_missing_folder(root):
    """Without the tmpfiles step, copying a config into /etc/harvest fails here as it does on a real machine."""
    steps = [s for s in readme_steps() if s[0] != "systemd-tmpfiles" and "tmpfiles" not in shlex.join(s)]
    with pytest.raises(AssertionError, match="/etc/harvest"):
        run_into(root, steps)
