"""Where simd's compiled kernels are cached: the user's cache directory, never the package."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

import fleetform.simd.model as model


def _run_kernel(env: dict[str, str]) -> None:
    code = ("from fleetform.simd.physics import Physics, spawn_from\n"
            "from fleetform.scenarios import scenario\n"
            "sc = scenario.load('paper')\n"
            "Physics(spawn_from(sc.spawn(), 3, sc.fleet.seed, sc.fleet.area)).advance()\n")
    subprocess.run([sys.executable, "-c", code], env=env, check=True, timeout=300)


@pytest.mark.skipif(bool(os.environ.get("FLEETFORM_NO_JIT")), reason="plain Python kernels")
def test_kernels_are_cached_under_the_user_cache_directory(tmp_path: Path) -> None:
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    env["XDG_CACHE_HOME"] = str(tmp_path)
    package = Path(model.__file__).parent
    before = set(package.rglob("*.nbi"))
    _run_kernel(env)
    cached = list((tmp_path / "fleetform" / "numba").rglob("*.nbi"))
    assert {p.name.split("-")[0] for p in cached} >= {"model.rk4_hold"}
    assert set(package.rglob("*.nbi")) <= before  # nothing new beside the source


@pytest.mark.skipif(bool(os.environ.get("FLEETFORM_NO_JIT")), reason="plain Python kernels")
def test_numba_cache_dir_overrides(tmp_path: Path) -> None:
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "mine"),
               XDG_CACHE_HOME=str(tmp_path / "xdg"))
    _run_kernel(env)
    assert list((tmp_path / "mine").rglob("*.nbi"))
    assert not (tmp_path / "xdg").exists()
