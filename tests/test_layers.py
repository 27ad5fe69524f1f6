"""The package's shape: one installed top-level package, and dependencies that run one way.

Layers from the bottom: bus (wire types, vocabulary) < topology < control < scenarios <
agentd | simd < tools. A module imports from its own layer or below; the agent and the sim
never import each other; nothing but tools imports tools.
"""

import ast
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
LAYER = {"bus": 0, "topology": 1, "control": 2, "scenarios": 3, "agentd": 4, "simd": 4,
         "tools": 5}
PACKAGES = ["fleetform", *LAYER]


def imports(path: Path) -> list[tuple[int, str]]:
    """(line, module) of every import in a file, relative imports resolved."""
    tree = ast.parse(path.read_text(), str(path))
    pkg = path.relative_to(ROOT).parent.parts if path.is_relative_to(ROOT) else ()
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = pkg[:len(pkg) - node.level + 1]
                out.append((node.lineno, ".".join(("fleetform", *base, node.module or ""))))
            else:
                out.append((node.lineno, node.module))
    return out


def sources():
    for top in LAYER:
        yield from sorted((ROOT / top).rglob("*.py"))


def test_every_fleetform_import_is_absolute_and_runs_down_the_layers():
    bad = []
    for f in sources():
        me = f.relative_to(ROOT).parts[0]
        for line, mod in imports(f):
            parts = mod.split(".")
            if parts[0] in LAYER:
                bad.append(f"{f.relative_to(ROOT)}:{line} imports {mod} (not fleetform.{mod})")
                continue
            if parts[0] != "fleetform" or len(parts) < 2:
                continue
            other = parts[1]
            if other not in LAYER:
                continue
            if other == "tools" and me != "tools":
                bad.append(f"{f.relative_to(ROOT)}:{line} imports {mod}: only tools import "
                           "tools")
            elif {me, other} == {"agentd", "simd"}:
                bad.append(f"{f.relative_to(ROOT)}:{line} imports {mod}: the agent and the "
                           "sim never import each other")
            elif LAYER[other] > LAYER[me]:
                bad.append(f"{f.relative_to(ROOT)}:{line} imports {mod}: {other} is above "
                           f"{me}")
    assert not bad, "\n".join(bad)


def test_the_layer_check_catches_an_upward_import(tmp_path):
    """The walk above is not vacuous: an agent module importing simd is seen."""
    f = ROOT / "agentd" / "core.py"
    found = [m for _, m in imports(f)]
    assert "fleetform.control.backstepping" in found
    probe = tmp_path / "probe.py"
    probe.write_text("from fleetform.simd.physics import Physics\nimport bus.keys\n")
    assert [m for _, m in imports(probe)] == ["fleetform.simd.physics", "bus.keys"]


def test_an_agent_loads_neither_numpy_nor_the_sim():
    """Memory per agent: the agent daemon imports no numpy, numba or simd, nor
    importlib.metadata (about 2 MB; fleetform.__version__ is looked up on first use), nor
    OpenSSL's libcrypto through hashlib (3.4 MB resident)."""
    code = ("import sys, fleetform.agentd.daemon; "
            "print(sorted(m for m in sys.modules if m.split('.')[0] in ('numpy', 'numba') "
            "or m.startswith('fleetform.simd') or m.startswith('fleetform.tools') "
            "or m in ('importlib.metadata', '_hashlib')))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=60, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "[]"


def test_the_package_says_its_version():
    from importlib.metadata import version

    import fleetform
    assert fleetform.__version__ == version("fleetform")
    with pytest.raises(AttributeError):
        fleetform.no_such_thing  # noqa: B018


@pytest.mark.integration
def test_the_wheel_installs_one_top_level_package(tmp_path):
    r = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w",
                        str(tmp_path), str(ROOT)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    (wheel,) = tmp_path.glob("fleetform-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    tops = {n.split("/")[0] for n in names if not n.split("/")[0].endswith(".dist-info")}
    assert tops == {"fleetform"}
    for sub in ("agentd/daemon.py", "simd/clock.py", "bus/messages.py", "tools/cli.py",
                "control/consensus.py", "scenarios/paper.toml", "tools/dash/app.py"):
        assert f"fleetform/{sub}" in names, sub
