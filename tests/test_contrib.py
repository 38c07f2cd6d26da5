"""What a site installs: ``make install`` and the systemd unit in ``contrib/``."""

from __future__ import annotations

import os
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from scheduler.cli import build_parser

ROOT = Path(__file__).resolve().parents[1]
UNIT = ROOT / "contrib" / "bbv.service"
INSTALLED_BBV = "/usr/local/bin/bbv"  # make install's default PREFIX


def _unit(text: str) -> dict[str, dict[str, list[str]]]:
    """A unit file's sections, each key with every value it is given (systemd repeats keys)."""
    sections: dict[str, dict[str, list[str]]] = {}
    current: dict[str, list[str]] | None = None
    for number, raw in enumerate(text.splitlines(), 1):
        line = raw.strip()
        if not line or line.startswith(("#", ";")):
            continue
        if line.startswith("[") and line.endswith("]"):
            current = sections.setdefault(line[1:-1], {})
            continue
        key, sep, value = line.partition("=")
        assert sep and current is not None, f"{UNIT.name}:{number}: not KEY=VALUE: {raw!r}"
        current.setdefault(key.strip(), []).append(value.strip())
    return sections


@pytest.fixture(scope="module")
def service() -> dict[str, list[str]]:
    return _unit(UNIT.read_text())["Service"]


@pytest.mark.parametrize(
    ("key", "value", "why"),
    [
        ("User", "bbv", "a user of its own, not root"),
        ("SupplementaryGroups", "dialout", "the group that owns the serial ports"),
        ("Restart", "on-failure", "back after a crash, not after a clean stop"),
        ("ProtectSystem", "strict", "the file system read-only ..."),
        ("StateDirectory", "bbv", "... but /var/lib/bbv, the database's"),
        ("ProtectHome", "true", "no home directories"),
        ("PrivateTmp", "true", "a /tmp of its own"),
        ("NoNewPrivileges", "true", "no setuid escalation"),
        ("DevicePolicy", "closed", "no devices but the serial ports below"),
        ("RestrictAddressFamilies", "AF_UNIX AF_INET AF_INET6", "API, device servers, PG"),
        ("KillSignal", "SIGTERM", "the signal the engine stops cleanly on"),
        ("ReadWritePaths", "/run/lock", "the host's line locks, shared with other engines"),
    ],
)
def test_the_unit_is_hardened(
    service: dict[str, list[str]], key: str, value: str, why: str
) -> None:
    assert service.get(key) == [value], why


def test_the_serial_ports_are_the_only_devices(service: dict[str, list[str]]) -> None:
    # PrivateDevices=true would hide /dev/ttyUSB0 too; DeviceAllow is the narrow way.
    assert "PrivateDevices" not in service
    assert sorted(service["DeviceAllow"]) == [
        "char-ttyACM rw",
        "char-ttyS rw",
        "char-ttyUSB rw",
    ]


def test_the_stop_timeout_outlasts_the_engines_own_shutdown(
    service: dict[str, list[str]],
) -> None:
    from scheduler.engine.runtime import EngineOptions

    (timeout,) = service["TimeoutStopSec"]
    assert timeout.endswith("s")
    # The engine's thread join, a bus queue's drain and the records' flush, each 5 s.
    assert int(timeout[:-1]) >= 3 * EngineOptions().shutdown_timeout_s + 10


def test_execstart_runs_the_installed_bbv_with_arguments_run_accepts(
    service: dict[str, list[str]],
) -> None:
    (command,) = service["ExecStart"]
    argv = shlex.split(command)
    assert argv[0] == INSTALLED_BBV
    args = build_parser("run").parse_args(argv[1:])
    assert args.command == "run"
    assert args.no_live, "plain log lines for the journal"
    assert args.db == "sqlite:////var/lib/bbv/bbv.sqlite"
    # The database lives in the state directory, the one place the unit can write.
    assert args.db.removeprefix("sqlite:///").startswith("/var/lib/" + service["StateDirectory"][0])


def test_systemd_accepts_the_unit(tmp_path: Path) -> None:
    analyze = shutil.which("systemd-analyze")
    if analyze is None:
        pytest.skip("systemd-analyze is not installed on this machine")
    # verify wants ExecStart's program to exist; point it at this checkout's bbv.
    bbv = tmp_path / "bbv"
    bbv.write_text("#!/bin/sh\nexit 0\n")
    bbv.chmod(0o755)
    unit = tmp_path / "bbv.service"
    unit.write_text(UNIT.read_text().replace(INSTALLED_BBV, str(bbv)))
    done = subprocess.run(
        [analyze, "verify", str(unit)], capture_output=True, text=True, cwd=tmp_path, check=False
    )
    # verify exits 0 on unknown keys and bad values too; it only warns on stderr.
    assert (done.returncode, done.stdout, done.stderr) == (0, "", "")


# --- make install ---------------------------------------------------------------------


def _make(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    """``make -f <checkout>/Makefile ARGS`` in ``cwd``, deaf to an outer make's flags."""
    make = shutil.which("make")
    if make is None:
        pytest.skip("make is not installed on this machine")
    env = {k: v for k, v in os.environ.items() if k not in ("MAKEFLAGS", "MFLAGS", "MAKELEVEL")}
    return subprocess.run(
        [make, "-f", str(ROOT / "Makefile"), *args],
        capture_output=True,
        text=True,
        cwd=cwd,
        env=env,
        check=False,
    )


def test_make_install_plans_a_venv_of_its_own_and_one_link(tmp_path: Path) -> None:
    prefix = tmp_path / "prefix"
    done = _make("-n", "install", f"PREFIX={prefix}", "PYTHON=python3", cwd=ROOT)
    assert done.returncode == 0, done.stderr
    venv = prefix / "lib" / "bbv"
    assert done.stdout.splitlines() == [
        f"python3 -m venv '{venv}'",
        f"'{venv}/bin/pip' install --quiet --upgrade '{ROOT}'",
        f"mkdir -p '{prefix}/bin'",
        f"ln -sfn '{venv}/bin/bbv' '{prefix}/bin/bbv'",
        f"'{prefix}/bin/bbv' --version",
    ]


def _fake_python(tmp_path: Path) -> tuple[Path, Path]:
    """A `python3` whose `-m venv DIR` makes a venv with a pip that logs and a bbv."""
    log = tmp_path / "pip.log"
    fake = tmp_path / "python3"
    fake.write_text(
        "#!/bin/sh\n"
        '[ "$1 $2" = "-m venv" ] || exit 64\n'
        'mkdir -p "$3/bin"\n'
        f'printf \'#!/bin/sh\\necho "$*" >> {log}\\n\' > "$3/bin/pip"\n'
        'printf \'#!/bin/sh\\necho "bbv from $0"\\n\' > "$3/bin/bbv"\n'
        'chmod +x "$3/bin/pip" "$3/bin/bbv"\n'
    )
    fake.chmod(0o755)
    return fake, log


def test_make_install_links_bbv_into_prefix_bin_and_again_on_reinstall(
    tmp_path: Path,
) -> None:
    # The recipe for real, with a stand-in for the venv and pip: the link and its
    # target are what this checks, without ~30 s of downloads (the real install: below).
    fake, log = _fake_python(tmp_path)
    prefix = tmp_path / "prefix"
    for _ in range(2):  # a second install replaces the link
        # PREFIX relative to where make runs.
        done = _make("install", "PREFIX=prefix", f"PYTHON={fake}", cwd=tmp_path)
        assert done.returncode == 0, done.stderr
    link = prefix / "bin" / "bbv"
    assert link.is_symlink()
    # Absolute, though PREFIX was relative: it must work from anywhere.
    assert Path(os.readlink(link)) == (prefix / "lib" / "bbv" / "bin" / "bbv").resolve()
    out = subprocess.run([str(link)], capture_output=True, text=True, check=True).stdout
    assert out.strip() == f"bbv from {link}"
    # The checkout of the Makefile, not the directory make ran in; not editable.
    assert log.read_text().splitlines() == [f"install --quiet --upgrade {ROOT}"] * 2


@pytest.mark.slow
def test_make_install_for_real(tmp_path: Path) -> None:
    if os.environ.get("BBV_TEST_INSTALL") != "1":
        pytest.skip(
            "a real install builds a wheel and fetches every dependency (about 30 s, "
            "with the package index); set BBV_TEST_INSTALL=1 to run it"
        )
    prefix = tmp_path / "prefix"
    done = _make("install", f"PREFIX={prefix}", f"PYTHON={sys.executable}", cwd=ROOT)
    assert done.returncode == 0, done.stderr
    bbv = prefix / "bin" / "bbv"
    # Run from elsewhere, so the checkout is not what gets imported.
    version = subprocess.run(
        [str(bbv), "--version"], capture_output=True, text=True, cwd=tmp_path, check=True
    )
    assert version.stdout.startswith("bbv ")
    site = tmp_path / "site"
    subprocess.run([str(bbv), "init", str(site)], cwd=tmp_path, check=True, capture_output=True)
    url = f"sqlite:///{tmp_path / 'bbv.sqlite'}"
    # A wheel carries the migrations as data: apply creates the schema from them.
    subprocess.run(
        [str(bbv), "tour", "apply", str(site), "--db", url],
        cwd=tmp_path,
        check=True,
        capture_output=True,
    )
