"""The build of the compiled core: the Makefile installs the same build requirements as
``pyproject.toml`` declares, and the committed typed stub is what nanobind's stubgen makes of
the built module."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def test_makefile_build_requires_match_pyproject():
    tomllib = pytest.importorskip("tomllib")
    requires = tomllib.loads((ROOT / "pyproject.toml").read_text())["build-system"]["requires"]
    makefile = (ROOT / "Makefile").read_text()
    block = re.search(r"^BUILD_REQUIRES := (.*?[^\\])$", makefile, re.M | re.S)
    assert block is not None
    assert re.findall(r'"([^"]+)"', block.group(1)) == requires


def test_no_machine_specific_flags_unless_asked():
    """The shipped build must run on aarch64 vehicle computers: -march=native only in the
    opt-in UVMSD_NATIVE block, no other CPU-specific flag anywhere."""
    cmake = (ROOT / "CMakeLists.txt").read_text()
    block = re.compile(r"if\(UVMSD_NATIVE\)\s+target_compile_options\(_core PRIVATE -march=native\)"
                       r"\s+endif\(\)")
    assert block.search(cmake)
    calls = re.findall(r"(?:compile_options|CMAKE_CXX_FLAGS)[^)]*\)", block.sub("", cmake))
    assert not [c for c in calls if re.search(r"-m(?:arch|tune|cpu|avx|sse|fma)", c)]


def test_stub_is_current(tmp_path):
    pytest.importorskip("nanobind")
    out = tmp_path / "_core.pyi"
    subprocess.run(
        [sys.executable, "-m", "nanobind.stubgen", "-q", "-m", "uvmsd.model._core", "-o", str(out)],
        check=True, cwd=ROOT,
    )
    assert out.read_text() == (ROOT / "uvmsd" / "model" / "_core.pyi").read_text(), (
        "regenerate: python -m nanobind.stubgen -m uvmsd.model._core -o uvmsd/model/_core.pyi"
    )
