"""Settings of the planner's HTTP API, from the environment (``COTRANSPORT_*``); fail fast.

Binding anything but a loopback address exposes the API (and through it, the robot) to the
network, so :class:`ApiSettings` refuses such a host unless ``COTRANSPORT_API_TOKEN`` is
(or ``COTRANSPORT_API_TOKEN_FILE``, a file holding it) is set; with a token set every
endpoint but ``/healthz`` asks for it, whatever the host.
"""

from __future__ import annotations

import ipaddress
from pathlib import Path
from typing import Annotated

from pydantic import Field, SecretStr, field_validator, model_validator

from cotransport.extras import requires_extra

from .guard import LOOPBACK_HOSTS

with requires_extra("api", "HTTP API"):
    from pydantic_settings import BaseSettings, NoDecode, SettingsConfigDict

RobotName = Annotated[str, Field(pattern=r"^[A-Za-z0-9_-]{1,64}$")]


def is_loopback(host: str) -> bool:
    """Whether ``host`` is a loopback address (127.0.0.0/8, ::1) or ``localhost``."""
    if host.lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False  # a host name: it may resolve to anything


class ApiSettings(BaseSettings):
    """Where the API listens, who may use it, where runs are kept, how runs are driven."""

    model_config = SettingsConfigDict(env_prefix="COTRANSPORT_", extra="ignore", frozen=True)

    host: str = Field("127.0.0.1", description="Address to bind; loopback unless a token is set.")
    port: int = Field(8000, ge=0, le=65535, description="TCP port (0: any free port).")
    api_token: SecretStr | None = Field(
        None,
        min_length=16,
        description="Bearer token (COTRANSPORT_API_TOKEN); required off loopback.",
    )
    api_token_file: Path | None = Field(
        None,
        description="A file holding the bearer token (COTRANSPORT_API_TOKEN_FILE; a compose "
        "secret), instead of COTRANSPORT_API_TOKEN.",
    )
    allowed_hosts: Annotated[list[str], NoDecode] = Field(
        list(LOOPBACK_HOSTS),
        description="Host names requests may be addressed to (the Host header), comma-"
        "separated in COTRANSPORT_ALLOWED_HOSTS; '*' for any. Refuses DNS-rebinding pages.",
    )
    data_dir: Path = Field(
        Path("results/api"), description="SQLite database and the runs' artifacts go here."
    )
    sim_robot: RobotName = Field("fetch0", description="Robot namespace of target=sim runs.")
    fetch_robot: RobotName = Field(
        "fetch", description="Robot namespace the Fetch bridge serves (target=fetch)."
    )
    worker_deadline_s: float = Field(
        0.03, gt=0, lt=0.1, description="Pose-worker deadline per control step (s), inside τ."
    )
    local_choice: bool = Field(
        True,
        description="Score a step here when that takes less than a worker's round trip "
        "(one robot's step); false sends every step to the workers.",
    )
    setup_timeout_s: float = Field(
        30.0, gt=0, le=600, description="How long a run waits for sim/bridge and predictor (s)."
    )
    message_timeout_s: float = Field(
        10.0, gt=0, le=600, description="How long a run waits for one step's message (s)."
    )
    max_queued_runs: int = Field(
        32, ge=1, le=10_000, description="POST /runs answers 429 beyond this many queued jobs."
    )
    max_queued_steps: int = Field(
        50_000_000,
        ge=1,
        le=10**12,
        description="POST /runs and /experiments answer 429 when the trial-steps of the jobs "
        "queued or running would exceed this (Table I at 100 trials: 3,193,600).",
    )
    lanes_per_batch: int = Field(
        400,
        ge=1,
        le=10_000,
        description="An experiment's batches hold at most this many lanes (robots stepped "
        "together; one Table I cell at 100 trials: 400).",
    )
    batches_in_flight: int = Field(
        2,
        ge=1,
        le=16,
        description="Batches an experiment runs at once: one plans while the workers score "
        "another's candidates.",
    )

    @model_validator(mode="before")
    @classmethod
    def _token_from_file(cls, data: object) -> object:
        # A file keeps the token out of the environment, which `docker inspect` and
        # `compose config` print; one trailing newline (echo, openssl) is not part of it.
        if not isinstance(data, dict) or data.get("api_token_file") in (None, ""):
            return data
        if data.get("api_token") not in (None, ""):
            raise ValueError("set COTRANSPORT_API_TOKEN or COTRANSPORT_API_TOKEN_FILE, not both")
        path = Path(str(data["api_token_file"]))
        try:
            token = path.read_text(encoding="utf-8").removesuffix("\n")
        except OSError as exc:
            raise ValueError(
                f"COTRANSPORT_API_TOKEN_FILE: {path} cannot be read ({exc.strerror})"
            ) from None
        return {**data, "api_token": token}

    @field_validator("allowed_hosts", mode="before")
    @classmethod
    def _comma_separated(cls, value: object) -> object:
        if isinstance(value, str):
            return [h.strip() for h in value.split(",") if h.strip()]
        return value

    @field_validator("api_token", mode="after")
    @classmethod
    def _no_blank_token(cls, value: SecretStr | None) -> SecretStr | None:
        if value is not None:
            token = value.get_secret_value()
            if token != token.strip() or any(c.isspace() for c in token):
                raise ValueError("the API token must not hold spaces or other white space")
        return value

    @model_validator(mode="after")
    def _token_off_loopback(self) -> ApiSettings:
        if not is_loopback(self.host) and self.api_token is None:
            raise ValueError(
                f"host {self.host!r} is not a loopback address: set COTRANSPORT_API_TOKEN "
                "or COTRANSPORT_API_TOKEN_FILE (at least 16 characters) to serve the API there"
            )
        return self

    @property
    def db_path(self) -> Path:
        return self.data_dir / "runs.sqlite3"

    @property
    def artifacts_dir(self) -> Path:
        return self.data_dir / "runs"

    def token(self) -> str | None:
        return self.api_token.get_secret_value() if self.api_token is not None else None
