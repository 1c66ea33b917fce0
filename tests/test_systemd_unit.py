"""systemd/companion.service: required directives, `systemd-analyze verify`, exposure, sysusers."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
UNIT = ROOT / "systemd" / "companion.service"
SYSUSERS = ROOT / "systemd" / "companion.sysusers.conf"
EXEC_BINARY = "/opt/companion/.venv/bin/companion"
SYSTEMD_ANALYZE = shutil.which("systemd-analyze")
needs_systemd_analyze = pytest.mark.skipif(
    SYSTEMD_ANALYZE is None, reason="systemd-analyze is not installed (CI apt-installs systemd)"
)


def _parse_unit(text: str) -> dict[str, list[tuple[str, str]]]:
    sections: dict[str, list[tuple[str, str]]] = {}
    current = ""
    for line in text.splitlines():
        line = line.strip()
        if not line or line.startswith(("#", ";")):
            continue
        if line.startswith("[") and line.endswith("]"):
            current = line[1:-1]
            sections.setdefault(current, [])
            continue
        key, _, value = line.partition("=")
        sections[current].append((key.strip(), value.strip()))
    return sections


def _directives(section: str) -> dict[str, list[str]]:
    out: dict[str, list[str]] = {}
    for key, value in _parse_unit(UNIT.read_text())[section]:
        out.setdefault(key, []).append(value)
    return out


def _verifiable_copy(tmp_path: Path) -> Path:
    """The unit with ExecStart's binary replaced by an executable that exists."""
    binary = tmp_path / "companion"
    binary.write_text("#!/bin/sh\nexit 0\n")
    binary.chmod(0o755)
    text = UNIT.read_text()
    assert EXEC_BINARY in text
    unit = tmp_path / "companion.service"
    unit.write_text(text.replace(EXEC_BINARY, str(binary)))
    return unit


def test_systemd_unit_required_directives() -> None:
    """The unit has every hardening and supervision directive, with the intended values."""
    s = _directives("Service")
    expected = {
        "Type": "notify",
        "NotifyAccess": "main",
        "WatchdogSec": "2s",
        "Restart": "on-failure",
        "User": "companion",
        "SupplementaryGroups": "dialout",
        "StateDirectory": "companion",
        "LogsDirectory": "companion",
        "ConfigurationDirectory": "companion",
        "ProtectSystem": "strict",
        "NoNewPrivileges": "yes",
        "PrivateTmp": "yes",
        "ProtectHome": "yes",
        "ProtectKernelTunables": "yes",
        "ProtectKernelModules": "yes",
        "ProtectKernelLogs": "yes",
        "ProtectControlGroups": "yes",
        "RestrictNamespaces": "yes",
        "LockPersonality": "yes",
        "MemoryDenyWriteExecute": "yes",
        "SystemCallArchitectures": "native",
        "CapabilityBoundingSet": "",
        "DeviceAllow": "/dev/ttyAMA0 rw",
        "TimeoutStopSec": "5s",
        "KillSignal": "SIGTERM",
        "ExecStart": f"{EXEC_BINARY} run --config /etc/companion/companion.toml",
    }
    for key, value in expected.items():
        assert key in s, f"missing {key}="
        assert s[key][-1] == value, f"{key}={s[key][-1]!r}, expected {value!r}"
    assert "RestartSec" in s
    families = set(s["RestrictAddressFamilies"][-1].split())
    assert families == {"AF_UNIX", "AF_INET", "AF_INET6", "AF_NETLINK"}
    assert "DynamicUser" not in s or s["DynamicUser"][-1] == "no"
    assert "PrivateDevices" not in s  # it would hide the flight controller's serial port
    assert _directives("Install")["WantedBy"] == ["multi-user.target"]


@needs_systemd_analyze
def test_systemd_unit_verify_clean(tmp_path: Path) -> None:
    """`systemd-analyze verify` accepts the unit with exit 0 and says nothing about it."""
    unit = _verifiable_copy(tmp_path)
    assert SYSTEMD_ANALYZE is not None
    proc = subprocess.run(
        [SYSTEMD_ANALYZE, "verify", str(unit)],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    output = proc.stdout + proc.stderr
    assert proc.returncode == 0, output
    # verify exits 0 even for unknown keys and unparsable values; it only prints them.
    complaints = [
        line
        for line in output.splitlines()
        if "companion.service" in line or "ignoring" in line.lower() or "unknown" in line.lower()
    ]
    assert complaints == [], output


@needs_systemd_analyze
def test_systemd_unit_verify_catches_typos(tmp_path: Path) -> None:
    """The check above is not vacuous: a misspelt directive does produce a complaint."""
    unit = _verifiable_copy(tmp_path)
    unit.write_text(unit.read_text().replace("NoNewPrivileges=", "NoNewPrivilegez="))
    assert SYSTEMD_ANALYZE is not None
    proc = subprocess.run(
        [SYSTEMD_ANALYZE, "verify", str(unit)],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert "NoNewPrivilegez" in proc.stdout + proc.stderr


@needs_systemd_analyze
def test_systemd_unit_security_exposure_low(tmp_path: Path) -> None:
    """`systemd-analyze security --offline` rates the unit's exposure at most 3.0 of 10."""
    unit = _verifiable_copy(tmp_path)
    assert SYSTEMD_ANALYZE is not None
    proc = subprocess.run(
        [SYSTEMD_ANALYZE, "security", "--offline=yes", "--no-pager", str(unit)],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    match = re.search(r"Overall exposure level for \S+: ([0-9.]+)", proc.stdout)
    if match is None:
        pytest.skip(f"this systemd-analyze has no offline security check: {proc.stderr[-200:]}")
    assert float(match.group(1)) <= 3.0, proc.stdout


@pytest.mark.skipif(shutil.which("systemd-sysusers") is None, reason="no systemd-sysusers")
def test_systemd_sysusers_creates_service_user(tmp_path: Path) -> None:
    """The sysusers.d file parses and creates the unprivileged `companion` user."""
    (tmp_path / "etc").mkdir()
    proc = subprocess.run(
        ["systemd-sysusers", "--dry-run", f"--root={tmp_path}", str(SYSUSERS)],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    output = proc.stdout + proc.stderr
    assert proc.returncode == 0, output
    assert "Creating user 'companion'" in output, output


def test_systemd_unit_memory_deny_write_execute_compatible() -> None:
    """The daemon's native stack runs under W^X (what MemoryDenyWriteExecute=yes enforces).

    The kernel's prctl(PR_SET_MDWE, PR_MDWE_REFUSE_EXEC_GAIN) (Linux ≥ 6.3) applies the same
    rule systemd's seccomp filter does: no writable+executable mapping, no mprotect to exec.
    """
    probe = textwrap.dedent(
        """
        import ctypes, mmap, sys
        libc = ctypes.CDLL(None, use_errno=True)
        if libc.prctl(65, 1, 0, 0, 0) != 0:
            print("SKIP prctl(PR_SET_MDWE) unsupported, errno", ctypes.get_errno())
            sys.exit(0)
        try:
            mmap.mmap(-1, 4096, prot=mmap.PROT_READ | mmap.PROT_WRITE | mmap.PROT_EXEC)
        except OSError:
            pass
        else:
            sys.exit("W^X is not enforced")
        cb_type = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_void_p, ctypes.c_void_p)
        arr = (ctypes.c_int * 3)(3, 1, 2)
        libc.qsort(arr, 3, ctypes.sizeof(ctypes.c_int), cb_type(lambda a, b: 0))
        import numpy, scipy.signal, pydantic
        from companion.wire.session import open_session
        numpy.linalg.inv(numpy.eye(3))
        open_session(listen=["tcp/127.0.0.1:0"]).close()
        import companion.daemon.auth, companion.daemon.watchdog, companion.daemon.state_store
        print("OK")
        """
    )
    proc = subprocess.run(
        [sys.executable, "-c", probe], capture_output=True, text=True, timeout=120, check=False
    )
    if proc.stdout.startswith("SKIP"):
        pytest.skip(proc.stdout.strip())
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert proc.stdout.strip().endswith("OK"), proc.stdout + proc.stderr


def test_systemd_unit_network_core_and_memory_limits() -> None:
    """Deny-by-default IP firewall with loopback and the documented lab subnet, no core
    dumps (they would hold the token), a memory ceiling with margin over the daemon's RSS."""
    s = _directives("Service")
    assert s["IPAddressDeny"] == ["any"]
    assert s["IPAddressAllow"] == ["localhost", "192.0.2.0/24"]
    assert s["LimitCORE"] == ["0"]
    assert s["MemoryMax"] == ["384M"]
    guide = (ROOT / "docs" / "deployment.md").read_text()
    assert "192.0.2.0/24" in guide
    # the guide warns against binding every interface but never configures it
    assert not re.search(r'mavlink_url\s*=\s*"udpin://0\.0\.0\.0', guide)
    assert "udpin://127.0.0.1:14540" in guide
