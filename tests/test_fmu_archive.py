"""An FMU is unpacked once per content (SHA-256) into the cache, shared by every run and every
name of the same file: no unzip folder per run, none half-written, none left behind."""

from __future__ import annotations

import hashlib
import shutil
import zipfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import cosim
from cosim import fmu_archive
from fault_modes import FAULTS


def variant(src: Path, dst: Path, tag: str) -> Path:
    """A copy of an FMU with other bytes (a ZIP comment) and the same model: a content of its own."""
    shutil.copyfile(src, dst)
    with zipfile.ZipFile(dst, "a") as z:
        z.comment = tag.encode()
    return dst


def folders() -> set[str]:
    root = fmu_archive.cache_root()
    return {p.name for p in root.iterdir()} if root.is_dir() else set()


def test_the_same_content_is_unpacked_once_under_its_hash(tmp_path, fault_fmus):
    a = variant(fault_fmus[2], tmp_path / "a.fmu", f"once {tmp_path}")
    b = shutil.copyfile(a, tmp_path / "another name.fmu")
    d = fmu_archive.unpack(a)
    assert d.parent == fmu_archive.cache_root()
    assert d.name == hashlib.sha256(a.read_bytes()).hexdigest()[:32]
    with zipfile.ZipFile(a) as z:
        assert (d / "modelDescription.xml").read_bytes() == z.read("modelDescription.xml")
    inode = (d / "modelDescription.xml").stat().st_ino
    assert fmu_archive.unpack(b) == d and fmu_archive.unpack(a) == d   # not extracted again
    assert (d / "modelDescription.xml").stat().st_ino == inode
    other = fmu_archive.unpack(variant(a, tmp_path / "c.fmu", "other bytes"))
    assert other != d and other.parent == d.parent
    assert not [n for n in folders() if n.startswith(".tmp-")]


def test_concurrent_unpacks_of_one_content_make_one_folder(tmp_path, fault_fmus):
    paths = [shutil.copyfile(variant(fault_fmus[3], tmp_path / "v.fmu", f"race {tmp_path}"),
                             tmp_path / f"copy{i}.fmu") for i in range(6)]
    before = folders()
    with ThreadPoolExecutor(6) as pool:
        got = set(pool.map(fmu_archive.unpack, paths))
    assert len(got) == 1 and folders() - before == {next(iter(got)).name}


def test_runs_share_the_unpacked_fmu(tmp_path, fault_fmus):
    fmu = variant(fault_fmus[2], tmp_path / "plant.fmu", f"runs {tmp_path}")
    s = tmp_path / "s.toml"
    s.write_text(f"""
[simulation]
t_end = 0.05
step = 1e-3

[components.plant]
fmu = "{fmu}"
inputs = {{ u = 0.0 }}
params = {{ fault = {FAULTS["none"]} }}
""")
    before = folders()
    r1 = cosim.run(s, log=False)
    added = folders() - before
    assert len(added) == 1
    r2 = cosim.run(s, log=False, isolate=True)  # the child process uses the same folder
    assert folders() - before == added
    assert r1.status == r2.status == "completed" and (r1.data == r2.data).all()
