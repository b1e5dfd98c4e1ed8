"""`earl dashboard` startup: config errors, an unreachable router, credentials files."""

import argparse

import pytest

from processes.dashboard import build_parser, main
from rig.bus import login_from_arguments
from rig.config import ConfigError, build_config
from rig.bus_inspect import add_connection_arguments


def test_bad_config_names_the_key(capsys):
    assert main(["--set", "dashboard.refresh_hz=0"]) == 2
    assert "dashboard.refresh_hz" in capsys.readouterr().err


def test_unreachable_router_is_a_clear_error(capsys, port):
    assert main(["--connect", f"tcp/127.0.0.1:{port}"]) == 1
    err = capsys.readouterr().err
    assert f"tcp/127.0.0.1:{port}" in err and "earl-router" in err


def parsers():
    """The dashboard's and `earl status`'s command lines: --credentials means the same in both."""
    status = argparse.ArgumentParser()
    add_connection_arguments(status)
    return [build_parser(), status]


@pytest.mark.parametrize("parser", parsers(), ids=["dashboard", "status"])
def test_login_flags_mean_the_same_in_every_client(parser, tmp_path):
    users = tmp_path / "users.txt"
    users.write_text("# analysis machines\n  analyst:s3cr:et  \nother:line\n")
    cfg = build_config({})

    def who(*flags, default=None):
        return login_from_arguments(parser.parse_args(list(flags)), cfg, default, "dashboard.credentials_file")

    assert who("--credentials", str(users)) == ("analyst", "s3cr:et")  # no --user: the file's first
    assert who("--credentials", str(users), "--user", "other") == ("other", "line")
    assert who("--user", "other", default=str(users)) == ("other", "line")
    assert who("--user", "other", "--password", "pw") == ("other", "pw")
    assert who() == (None, None)
    with pytest.raises(ConfigError, match="--user nobody needs --credentials"):
        who("--user", "nobody")
    with pytest.raises(ConfigError, match="--credentials: .* no line for user 'nobody'"):
        who("--credentials", str(users), "--user", "nobody")
    with pytest.raises(ConfigError, match="--password needs --user"):
        who("--password", "pw")


def test_missing_credentials_file_stops_before_connecting(capsys, tmp_path):
    assert main(["--credentials", str(tmp_path / "nope")]) == 2
    assert "cannot read credentials file" in capsys.readouterr().err
