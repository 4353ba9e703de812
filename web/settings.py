"""The server's configuration: one pydantic-settings object, from the environment or a file.

Every field can be set by an environment variable ``COOPSAR_<FIELD>`` (lists and dicts as
JSON, e.g. ``COOPSAR_UAV_TOKENS='{"uav1": "s3cret"}'``) or in a JSON/TOML file named by
``COOPSAR_CONFIG`` or ``coopsar serve --config``. Precedence: command-line flags, then
environment, then the file, then the defaults below.
"""

from __future__ import annotations

import json
import os
import secrets
import tomllib
from pathlib import Path
from typing import Any, Literal

from pydantic import Field, field_validator, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

from coopsar import protocol
from coopsar.scenario import shipped_scenario


class Settings(BaseSettings):
    """Configuration of ``coopsar serve``."""

    model_config = SettingsConfigDict(env_prefix="COOPSAR_", extra="forbid", validate_default=True)

    scenario: Path = Field(shipped_scenario("sapience"), description="Scenario file the server starts with.")
    host: str = Field("127.0.0.1", description="Bind address; loopback unless told otherwise.")
    port: int = Field(8000, ge=0, le=65535, description="HTTP port (0: let the OS pick).")
    db: Path = Field(Path("runs/gcs/gcs.db"), description="SQLite database file (WAL mode).")
    data_dir: Path = Field(Path("runs/gcs/data"), description="Where maps and exports are written.")
    operator_tokens: list[str] = Field(default_factory=list, description="Bearer tokens with the operator role.")
    viewer_tokens: list[str] = Field(default_factory=list, description="Bearer tokens with the viewer role.")
    uav_tokens: dict[str, str] = Field(default_factory=dict, description="UAV id -> drone-link token.")
    default_allocator: str = Field(
        "auto",
        description="Allocator of missions created without one (default: the anytime planner with a 1 s"
        " deadline; 'auto@SECONDS' for another deadline). It plans in a worker process while the event loop"
        " keeps serving the drone links.",
    )
    cost_model: Literal["distance", "time"] = Field(
        "time",
        description="How missions price moves for allocation and time conflict checks: 'time' (seconds:"
        " climbs at the 0.3 m/s limit, node dwell) or 'distance' (graph metres).",
    )
    link_timeout_s: float = Field(5.0, gt=0, description="A UAV offline this long is dropped from its mission.")
    hello_timeout_s: float = Field(5.0, gt=0, description="Time a new drone link has to send its hello.")
    low_battery: float = Field(0.2, ge=0, le=1, description="Battery fraction under which a UAV is sent home.")
    progress_timeout_s: float = Field(
        60.0, gt=0, description="A UAV holding an assignment that reaches no node this long (mission s) is an alert."
    )
    silent_link_s: float = Field(
        3.0, gt=0, description="A connected link that carries no frame this long (s) is an alert."
    )
    arena_margin_m: float = Field(
        0.5, ge=0, description="A reported position this far outside the arena's bounds (m) is an alert."
    )
    separation_guard: Literal["auto", "on", "off"] = Field(
        "auto",
        description="Hold a UAV that is about to come within its separation distance of another (web.separation):"
        " 'auto' guards fleets of 3 or more UAVs (where the timed conflict plan alone let UAVs meet), 'on' any"
        " fleet, 'off' none.",
    )
    separation_margin_m: float = Field(
        0.45, ge=0, description="Horizontal room (m) added to two UAVs' radii before the guard holds one of them."
    )
    separation_horizon_s: float = Field(
        2.0, gt=0, description="How far ahead (s) the guard predicts each pair's closest approach."
    )
    max_text_bytes: int = Field(protocol.MAX_TEXT_BYTES, gt=0, description="Largest JSON message accepted.")
    max_scan_bytes: int = Field(8 * 1024 * 1024, gt=0, description="Largest binary scan frame accepted.")
    arena_refuse_margin_m: float = Field(
        1000.0,
        ge=0,
        description="Telemetry positions farther than this outside the arena (m) are refused as corrupt; "
        "closer ones are kept (past arena_margin_m they raise the pose_out_of_arena alert).",
    )
    link_queue_max: int = Field(1000, gt=0, description="Frames queued to one drone link before it counts as full.")
    link_queue_grace_s: float = Field(
        2.0, ge=0, description="A drone link whose queue stays full this long is closed (the UAV does not read)."
    )
    max_body_bytes: int = Field(
        4 * 1024 * 1024, gt=0, description="Largest HTTP request body, refused with 413 before authentication."
    )
    keep_alive_s: float = Field(5.0, gt=0, description="Idle keep-alive connections are closed after this long.")
    head_timeout_s: float = Field(
        10.0, gt=0, description="A connection that has not sent a complete request head this long is closed."
    )
    max_header_bytes: int = Field(
        64 * 1024, gt=0, description="Largest incomplete HTTP request head (uvicorn's h11_max_incomplete_event_size)."
    )
    max_connections: int = Field(
        512, gt=0, description="Concurrent connections and tasks before uvicorn answers 503 (limit_concurrency)."
    )
    tls_cert: Path | None = Field(None, description="TLS certificate (PEM) to serve HTTPS/WSS; with tls_key.")
    tls_key: Path | None = Field(None, description="TLS private key (PEM) matching tls_cert.")
    max_coordinate_m: float = Field(10_000.0, gt=0, description="Scan poses farther out are refused as corrupt.")
    time_scale: float = Field(
        1.0, gt=0, description="Mission clock rate (>1 for faster-than-real-time simulation; 1 on real vehicles)."
    )
    telemetry_flush_s: float = Field(2.0, gt=0, description="How often telemetry summaries are written.")
    dashboard_hz: float = Field(5.0, gt=0, description="Rate of telemetry frames on the events websocket.")
    mavlink_enabled: bool = Field(True, description="Listen for vehicles' MAVLink telemetry on UDP.")
    mavlink_host: str = Field("127.0.0.1", description="MAVLink UDP bind address (0.0.0.0 for vehicles on a LAN).")
    mavlink_port: int = Field(14550, ge=0, le=65535, description="MAVLink UDP port (14550 is the usual GCS port).")
    mavlink_signing_key: str | None = Field(
        None, description="MAVLink 2 signing secret: 64 hex digits, or a passphrase hashed with SHA-256."
    )
    mavlink_key_file: Path | None = Field(
        None,
        description="File holding the MAVLink signing secret when mavlink_signing_key is unset "
        "(default: <data_dir>/mavlink.key, created with a random key if missing).",
    )
    mavlink_unsigned: bool = Field(
        False, description="Turn MAVLink signing off (anyone on the network can command the vehicles)."
    )
    mavlink_allow_unsigned: bool = Field(
        False, description="With signing on, still accept unsigned MAVLink (never a bad signature)."
    )
    mavlink_sysids: dict[str, int] = Field(
        default_factory=dict, description="UAV id -> MAVLink system id; default: the N-th UAV is system N."
    )

    @model_validator(mode="after")
    def _tls_pair(self) -> Settings:
        if (self.tls_cert is None) != (self.tls_key is None):
            raise ValueError("tls_cert and tls_key must be given together")
        return self

    @field_validator("operator_tokens", "viewer_tokens")
    @classmethod
    def _tokens(cls, v: list[str]) -> list[str]:
        for t in v:
            if len(t) < 8:
                raise ValueError("tokens must be at least 8 characters")
        return v

    @classmethod
    def load(cls, file: str | Path | None = None, **overrides: Any) -> Settings:
        """Defaults < file < environment < ``overrides`` (None values are ignored).

        Raises:
            ValueError: for an unreadable file or invalid values (pydantic names the field).
        """
        file = file or os.environ.get("COOPSAR_CONFIG")
        base: dict[str, Any] = {}
        if file:
            p = Path(file)
            try:
                text = p.read_text()
            except OSError as exc:
                raise ValueError(f"cannot read settings file {p}: {exc.strerror}") from None
            base = tomllib.loads(text) if p.suffix == ".toml" else json.loads(text)
            if not isinstance(base, dict):
                raise ValueError(f"settings file {p} must hold an object")
        env = cls()
        merged = {**base, **env.model_dump(exclude_unset=True)}
        merged.update({k: v for k, v in overrides.items() if v is not None})
        return cls(**merged)

    def with_generated_tokens(self) -> tuple[Settings, dict[str, str]]:
        """Fill missing tokens with random ones (printed by ``coopsar serve``), so nothing runs open."""
        made: dict[str, str] = {}
        update: dict[str, Any] = {}
        if not self.operator_tokens:
            made["operator"] = secrets.token_urlsafe(18)
            update["operator_tokens"] = [made["operator"]]
        if not self.viewer_tokens:
            made["viewer"] = secrets.token_urlsafe(18)
            update["viewer_tokens"] = [made["viewer"]]
        return (self.model_copy(update=update) if update else self), made
