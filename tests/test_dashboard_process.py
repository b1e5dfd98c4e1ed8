"""`earl dashboard` startup: config errors, an unreachable router, credentials files."""

import pytest

from processes.dashboard import main, read_credentials
from rig.config import ConfigError


def test_bad_config_names_the_key(capsys):
    assert main(["--set", "dashboard.refresh_hz=0"]) == 2
    assert "dashboard.refresh_hz" in capsys.readouterr().err


def test_unreachable_router_is_a_clear_error(capsys, port):
    assert main(["--connect", f"tcp/127.0.0.1:{port}"]) == 1
    err = capsys.readouterr().err
    assert f"tcp/127.0.0.1:{port}" in err and "earl-router" in err


def test_credentials_file(tmp_path):
    good = tmp_path / "credentials"
    good.write_text("\n  analyst:s3cr:et  \nother:line\n")
    assert read_credentials(str(good)) == ("analyst", "s3cr:et")
    bad = tmp_path / "bad"
    bad.write_text("no separator\n")
    with pytest.raises(ConfigError, match="user:password"):
        read_credentials(str(bad))
    with pytest.raises(ConfigError, match="cannot read"):
        read_credentials(str(tmp_path / "missing"))


def test_missing_credentials_file_stops_before_connecting(capsys, tmp_path):
    assert main(["--credentials", str(tmp_path / "nope")]) == 2
    assert "cannot read credentials file" in capsys.readouterr().err
