"""fleet secure export: what one machine's roles need, and nothing more."""

import json
import os
import stat
import subprocess

import pytest

from fleetform.bus.session import check_profile
from fleetform.bus.signing import ConfigVerifier
from fleetform.tools.harness import module_argv
from fleetform.tools.secure import export, init


@pytest.fixture(scope="module")
def profile(tmp_path_factory):
    d = tmp_path_factory.mktemp("prof") / "p"
    init(d, 3, [[0, 1, 2]], ["127.0.0.1"], "tls/127.0.0.1:7447")
    return d


def test_an_agent_machine_gets_its_identity_and_the_certificates_only(profile, tmp_path):
    out = tmp_path / "agent1"
    files = export(profile, ["agent-1"], out, at=tmp_path / "elsewhere")
    assert sorted(p.name for p in out.iterdir()) == sorted(files) == sorted(
        ["ca.pem", "operator.pem", "agent-1.pem", "agent-1.key", "agent-1.json5", "fleet.json"])
    assert stat.S_IMODE(os.stat(out).st_mode) == 0o700
    assert all(stat.S_IMODE(os.stat(out / f).st_mode) == 0o600 for f in files)
    assert (out / "agent-1.key").read_bytes() == (profile / "agent-1.key").read_bytes()
    tls = json.loads((out / "agent-1.json5").read_text())["transport"]["link"]["tls"]
    paths = [v for v in tls.values() if isinstance(v, str)]
    assert paths and all(p.startswith(str(tmp_path / "elsewhere") + "/") for p in paths)
    check_profile(out)  # a profile of the current format
    ConfigVerifier.from_profile(out)  # can check the operator's signatures


def test_the_operator_bundle_signs_and_no_bundle_holds_the_ca_key(profile, tmp_path):
    export(profile, ["operator", "viewer"], tmp_path / "ground")
    names = {p.name for p in (tmp_path / "ground").iterdir()}
    assert "operator.key" in names and "viewer.key" in names and "ca.key" not in names
    tls = json.loads((tmp_path / "ground" / "viewer.json5").read_text())["transport"]["link"][
        "tls"]
    assert tls["root_ca_certificate"] == str((tmp_path / "ground").resolve() / "ca.pem")


def test_bad_exports_are_one_line_errors(profile, tmp_path):
    with pytest.raises(ValueError, match="no role agent-7"):
        export(profile, ["agent-7"], tmp_path / "x")
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "f").write_text("")
    with pytest.raises(ValueError, match="not empty"):
        export(profile, ["simd"], tmp_path / "full")
    with pytest.raises(ValueError, match="absolute"):
        export(profile, ["simd"], tmp_path / "y", at=tmp_path.relative_to("/"))
    r = subprocess.run(module_argv("tools.cli", "secure", "export", str(profile), "agent-9",
                                   "--to", str(tmp_path / "z")),
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "no role agent-9" in r.stderr
