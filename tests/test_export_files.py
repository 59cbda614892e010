"""Exports land where they are asked to, readable by others (issue 15, item 10).

``build --native --out DIR`` wrote its generated C to ``DIR/../native/``, and the native FMUs, the
SSP package and the OSP file were mode 0600 (mkstemp's), the pythonfmu FMUs 0644.
"""

from __future__ import annotations

import os
import shutil
import stat
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest

from cosim.export import ssp
from cosim.export.files import file_mode, folder_mode, umask, write_atomically
from cosim.export.native.build import GENERATED_DIR, NativeFmuSpec, build_native_fmu
from tests.fmu_factory import FIRST_ORDER_PLANT, PROPORTIONAL_CONTROLLER, build_fmu


@contextmanager
def process_umask(mask: int) -> Iterator[None]:
    old = os.umask(mask)
    try:
        yield
    finally:
        os.umask(old)


def _mode(path: Path) -> int:
    return stat.S_IMODE(path.stat().st_mode)


def test_umask_is_read_without_changing_it():
    with process_umask(0o027):
        assert umask() == 0o027
        assert umask() == 0o027
        assert (file_mode(), folder_mode()) == (0o640, 0o750)


@pytest.mark.parametrize(("mask", "expected"), [(0o022, 0o644), (0o027, 0o640), (0o002, 0o664)])
def test_an_atomic_write_has_an_ordinary_files_mode(tmp_path, mask, expected):
    private = tmp_path / "private"
    private.write_bytes(b"x")
    private.chmod(0o600)
    with process_umask(mask):
        write_atomically(tmp_path / "written", lambda part: part.write_bytes(b"y"))
        write_atomically(tmp_path / "copied", lambda part: shutil.copy2(private, part))
    assert _mode(tmp_path / "written") == expected
    assert _mode(tmp_path / "copied") == expected      # copy2 would carry the cache's 0600 over
    assert sorted(p.name for p in tmp_path.iterdir()) == ["copied", "private", "written"]


def _tiny_generate(sources: Path, guid: str) -> tuple[str, dict[str, str], str]:
    description = (f'<?xml version="1.0" encoding="UTF-8"?>\n<fmiModelDescription fmiVersion="2.0" '
                   f'modelName="TinyNative" guid="{guid}"/>\n')
    return description, {"tiny.c": "int tiny_answer(void) { return 42; }\n"}, "<html></html>"


def test_a_native_build_writes_only_under_dest_with_ordinary_modes(tmp_path, monkeypatch, capfd):
    """A build that is not in the cache: the generated C goes to DEST/native-sources/<id>/,
    nothing beside DEST; every file 0644 and folder 0755 under umask 022. It says that it
    compiles (item 15), and a build from the cache does not."""
    monkeypatch.setenv("TENDON_FORCE_NMPC_CACHE", str(tmp_path / "cache"))
    parent = tmp_path / "parent"
    parent.mkdir()
    dest = parent / "out"
    spec = NativeFmuSpec("TinyNative", _tiny_generate, digest_files=[],
                         digest_extra={"test": str(tmp_path)})
    with process_umask(0o022):
        fmu = build_native_fmu(spec, dest)
    assert fmu == dest / "TinyNative.fmu"
    assert capfd.readouterr().err.startswith("note: building TinyNative.fmu: generating and compiling")
    assert [p.name for p in parent.iterdir()] == ["out"]
    assert (dest / GENERATED_DIR / "TinyNative" / "sources" / "tiny.c").is_file()
    for path in [dest, *dest.rglob("*")]:
        if path.is_dir():
            assert _mode(path) == 0o755, path
        elif path.suffix in (".so", ".dll"):   # the linker's output keeps its 0755
            assert _mode(path) == 0o755, path
        else:
            assert _mode(path) == 0o644, path
    # from the cache (a second destination): the cached copy's mode is not carried over
    for cached in (tmp_path / "cache").rglob("*.fmu"):
        cached.chmod(0o600)
    with process_umask(0o022):
        again = build_native_fmu(spec, tmp_path / "second")
    assert _mode(again) == 0o644
    assert capfd.readouterr().err == ""


def test_the_ssp_package_and_the_osp_file_are_readable_by_others(tmp_path):
    fmus = tmp_path / "fmus"
    plant = build_fmu(FIRST_ORDER_PLANT, "ModeTestPlant", fmus)
    controller = build_fmu(PROPORTIONAL_CONTROLLER, "ModeTestController", fmus, gain=0.5,
                           setpoint=800.0, limit=1000.0)
    with process_umask(0o022):
        exported = ssp.export_ssp(tmp_path / "out" / "System.ssp", fmus, plant_fmu=plant,
                                  controller_fmu=controller)
    assert _mode(exported.ssp) == 0o644 and _mode(exported.osp) == 0o644
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == [ssp.OSP_FILE, "System.ssp"]
