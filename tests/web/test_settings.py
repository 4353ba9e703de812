"""Settings: defaults, file, environment and flag precedence, token generation, validation."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from web.settings import Settings


def test_defaults_bind_loopback() -> None:
    s = Settings()
    assert (
        s.host == "127.0.0.1" and s.mavlink_port == 14550 and s.default_allocator == "auto" and s.cost_model == "time"
    )
    assert s.scenario.name == "sapience.json"


def test_precedence_file_env_flags(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    f = tmp_path / "cfg.json"
    f.write_text(json.dumps({"port": 9001, "link_timeout_s": 7.0, "uav_tokens": {"uav1": "from-file"}}))
    monkeypatch.setenv("COOPSAR_LINK_TIMEOUT_S", "3.5")
    monkeypatch.setenv("COOPSAR_OPERATOR_TOKENS", '["env-operator-token"]')
    s = Settings.load(f, port=None, host="0.0.0.0")
    assert s.port == 9001  # file (flag was None)
    assert s.link_timeout_s == 3.5  # env beats file
    assert s.host == "0.0.0.0"  # flag beats everything
    assert s.operator_tokens == ["env-operator-token"]
    assert s.uav_tokens == {"uav1": "from-file"}


def test_toml_file(tmp_path: Path) -> None:
    f = tmp_path / "cfg.toml"
    f.write_text('port = 8123\nviewer_tokens = ["viewer-token-1"]\n')
    s = Settings.load(f)
    assert s.port == 8123 and s.viewer_tokens == ["viewer-token-1"]


def test_bad_values_named(tmp_path: Path) -> None:
    f = tmp_path / "cfg.json"
    f.write_text(json.dumps({"port": 70000}))
    with pytest.raises(ValueError, match="port"):
        Settings.load(f)
    with pytest.raises(ValueError, match="at least 8"):
        Settings(operator_tokens=["short"])
    with pytest.raises(ValueError, match="cannot read"):
        Settings.load(tmp_path / "missing.json")
    with pytest.raises(ValueError, match="Extra inputs"):
        Settings(colour="blue")


def test_generated_tokens_when_missing() -> None:
    s, made = Settings().with_generated_tokens()
    assert set(made) == {"operator", "viewer"}
    assert s.operator_tokens == [made["operator"]] and len(made["operator"]) >= 20
    again, none = s.with_generated_tokens()
    assert none == {} and again.operator_tokens == s.operator_tokens
