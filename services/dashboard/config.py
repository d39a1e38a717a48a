"""The dashboard's settings: one pydantic class, read from the environment (``RLNAV_DASHBOARD_*``).

Command-line options of ``rlnav dashboard`` override the environment; everything has a default so the
dashboard starts with no configuration at all, bound to loopback.
"""

from __future__ import annotations

from pathlib import Path

from pydantic import Field, SecretStr, field_validator, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

from rlnav.bus import connect_endpoints


def default_data_dir() -> Path:
    return Path.home() / ".local" / "share" / "rlnav"


class Settings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="RLNAV_DASHBOARD_", extra="ignore")

    host: str = Field("127.0.0.1", description="address to bind; loopback by default")
    port: int = Field(8000, ge=0, le=65535, description="HTTP port")
    data_dir: Path = Field(default_factory=default_data_dir, description="database, token, job logs, models")
    db: Path | None = Field(None, description="SQLite file (default DATA_DIR/dashboard.sqlite)")
    token_file: Path | None = Field(None, description="bearer token file (default DATA_DIR/dashboard.token)")
    token: SecretStr | None = Field(None, description="the bearer token itself (then no token file is read or made)")
    connect: list[str] = Field(default_factory=list, description="Zenoh endpoints (default $RLNAV_CONNECT)")
    mode: str = Field("client", description="Zenoh session mode")
    zenoh_config: str | None = Field(None, description="Zenoh config file (TLS, access control); $RLNAV_ZENOH_CONFIG")
    listen: list[str] = Field(default_factory=list, description="Zenoh endpoints to listen on")
    trail_points: int = Field(3000, ge=10, le=100_000, description="executed-trail samples kept per robot")
    live_hz: float = Field(10.0, gt=0.0, le=50.0, description="live-view push rate (the 10 Hz control rate)")
    robot_timeout_s: float = Field(3.0, gt=0.0, description="a robot silent this long shows as offline")
    max_jobs: int = Field(4, ge=1, le=64, description="training / evaluation processes running at once")
    writer_queue: int = Field(10_000, ge=10, description="records waiting for the SQLite writer")

    @field_validator("token", mode="before")
    @classmethod
    def _empty_token_is_none(cls, v):
        """``RLNAV_DASHBOARD_TOKEN=`` (Compose's ``${RLNAV_DASHBOARD_TOKEN:-}``) means no token given."""
        return None if v is None or str(v).strip() == "" else v

    @model_validator(mode="after")
    def _data_beside_db(self):
        """Given only a database file (as ``rlnav up`` does), keep the token and job files beside it."""
        if self.db is not None and "data_dir" not in self.model_fields_set:
            self.data_dir = Path(self.db).parent
        return self

    @property
    def db_path(self) -> Path:
        return self.db or self.data_dir / "dashboard.sqlite"

    @property
    def token_path(self) -> Path:
        return self.token_file or self.data_dir / "dashboard.token"

    @property
    def endpoints(self) -> list[str]:
        return connect_endpoints(self.connect)
