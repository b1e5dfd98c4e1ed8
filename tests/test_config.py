"""The rig's config: validation naming the key, the example file, overrides, credentials files."""

import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from rig.bus import login, read_credentials
from rig.config import ConfigError, build_config, load_config

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize(
    "data, key",
    [
        ({"rig": {"rig_id": "has space"}}, "rig.rig_id"),
        ({"rig": {"connect": "localhost"}}, "rig.connect"),
        ({"rig": {"log_level": "LOUD"}}, "rig.log_level"),
        ({"rig": {"user": "rig"}}, "rig.credentials_file"),
        ({"router": {"remote_listen": "tcp/0.0.0.0:7448"}}, "router.credentials_file"),
        ({"router": {"listen": "tcp/192.168.1.5:7447"}}, "router.listen"),
        ({"agent": {"pace_seconds": -1}}, "agent.pace_seconds"),
        ({"agent": {"expression_stale_seconds": 0}}, "agent.expression_stale_seconds"),
        ({"agent": {"trials": 0}}, "agent.trials"),
        ({"agent": {"device": "tpu"}}, "agent.device"),
        ({"agent": {"status_every_seconds": 0}}, "agent.status_every_seconds"),
        ({"agent": {"cap": "many"}}, "agent.cap"),
        ({"agent": {"bogus": 1}}, "agent.bogus"),
        ({"recorder": {"chunk_seconds": 0}}, "recorder.chunk_seconds"),
        ({"recorder": {"compression": "gzip"}}, "recorder.compression"),
        ({"recorder": {"preview_hz": -1}}, "recorder.preview_hz"),
    ],
)
def test_bad_values_name_the_key(data, key):
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        build_config(data)


def test_every_problem_at_once_naming_the_key_what_is_allowed_and_where_it_came_from(tmp_path):
    path = tmp_path / "earl.toml"
    path.write_text('[agent]\ntrials = 0\nbogus = 1\n[camera]\nfps = 500\ntracker = "eyes"\n')
    with pytest.raises(ConfigError) as error:
        load_config(path, ["head.tries=0", "agent.cap=true"])
    assert sorted(error.value.problems) == sorted(
        [
            f"config key agent.trials: 0 is not allowed; expected an integer >= 1 (from {path})",
            "config key agent.cap: True is not allowed; expected an integer >= 1 (from --set)",
            f"config key camera.fps: 500 is not allowed; expected a number in (0, 240] (from {path})",
            f"config key camera.tracker: 'eyes' is not allowed; expected stickers or landmarks (from {path})",
            "config key head.tries: 0 is not allowed; expected an integer in [1, 20] (from --set)",
        ]
        + [p for p in error.value.problems if p.startswith("unknown config key agent.bogus; allowed keys: [")]
    )
    assert len(error.value.problems) == 6


def test_example_file_is_valid_and_only_uses_real_keys():
    cfg = load_config(ROOT / "earl.example.toml")
    example = tomllib.loads((ROOT / "earl.example.toml").read_text())
    defaults = build_config({}).to_toml_dict()
    for section, values in example.items():
        for key in values:
            assert key in defaults[section], f"{section}.{key}"
    assert cfg.agent.setting == "non-social" and cfg.router.listen == "tcp/127.0.0.1:7447"


def test_overrides_and_snapshot_round_trip(tmp_path):
    cfg = load_config(None, ["agent.setting=b", "agent.pace_seconds=0.25", 'rig.rig_id="lab2"'])
    assert (cfg.agent.setting, cfg.agent.pace_seconds, cfg.rig.rig_id) == ("b", 0.25, "lab2")
    snapshot = tmp_path / "config.toml"
    snapshot.write_text(cfg.to_toml())
    again = load_config(snapshot)
    for section in ("rig", "router", "agent", "camera", "emotion", "head", "recorder", "dashboard"):
        assert getattr(again, section) == getattr(cfg, section)


def test_credentials_files(tmp_path):
    path = tmp_path / "users.txt"
    path.write_text("# rig users\n  rig:s3cret:with:colons  \n\nanalyst:pw\n")
    assert read_credentials(path) == {"rig": "s3cret:with:colons", "analyst": "pw"}
    assert login(path, "analyst") == ("analyst", "pw")
    assert login(path) == ("rig", "s3cret:with:colons")  # no user named: the file's first
    with pytest.raises(ConfigError, match="rig.credentials_file: .* no line for user 'nobody'"):
        login(path, "nobody", key="rig.credentials_file")
    with pytest.raises(ConfigError, match="--credentials: cannot read credentials file"):
        login(tmp_path / "missing")
    path.write_text("justaname\n")
    with pytest.raises(ConfigError, match="line 1: expected user:password"):
        read_credentials(path)


def test_agent_refuses_an_unknown_setting_at_start():
    out = subprocess.run(
        [sys.executable, "-m", "processes.agent", "--set", "agent.setting=zzz"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 2
    assert "agent.setting" in out.stderr and "non-social" in out.stderr  # names the key and the choices
