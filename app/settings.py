"""Typed service settings, read from ``QTREE_*`` environment variables."""

import os
from pathlib import Path
from typing import Annotated, Literal

import platformdirs
from pydantic import Field, field_validator
from pydantic_settings import BaseSettings, NoDecode, SettingsConfigDict

LogLevel = Literal["critical", "error", "warning", "info", "debug"]


class Settings(BaseSettings):
    """Every knob of the service; ``QTREE_<NAME>`` sets ``<name>``.

    Example: ``QTREE_MAX_CONCURRENT_PLANS=8 qtree-planner``.
    """

    model_config = SettingsConfigDict(env_prefix="QTREE_", extra="ignore", frozen=True)

    host: str = Field("127.0.0.1", description="Bind address of `qtree-planner` (the CLI).")
    port: int = Field(8000, ge=1, le=65535, description="TCP port of `qtree-planner` (the CLI).")
    max_cells_per_map: int = Field(
        2048 * 2048, ge=1, description="Largest grid accepted, in cells (height x width)."
    )
    # mapio's DEFAULT_MAX_VOXELS and DEFAULT_MAX_BLOCKS (tests hold them equal): importing
    # mapio here would load numpy into every `qtree-planner --help`.
    max_voxels_per_map: int = Field(
        2**36,
        ge=1,
        description="Largest box of a voxel map accepted, in voxels (X x Y x Z); generous, as "
        "memory follows the content (max_blocks_per_map).",
    )
    max_blocks_per_map: int = Field(
        2**22,
        ge=1,
        description="Most blocks a voxel map may hold (a .3dmap's lines, an OctoMap's leaves): "
        "what its memory grows with.",
    )
    max_body_bytes: int = Field(
        64 * 1024 * 1024, ge=1, description="Largest request body accepted, in bytes."
    )
    workers: int = Field(
        default_factory=lambda: len(os.sched_getaffinity(0)),
        ge=1,
        description="Planner processes; by default one per CPU this process may use.",
    )
    max_concurrent_plans: int = Field(
        32,
        ge=1,
        description="Planning jobs (streams, plans, abstractions) running in the planner "
        "processes at once; each process interleaves its jobs, cheapest first.",
    )
    max_queued_plans: int = Field(
        32,
        ge=0,
        description="Planning jobs that may wait for a running slot; past them, 503.",
    )
    max_abstraction_leaves: int = Field(
        262144,
        ge=1,
        description="Most leaves GET /maps/{id}/abstraction sends; larger trees get 422.",
    )
    busy_retry_after_seconds: int = Field(
        2, ge=0, description="Retry-After of the 503 sent when every planning slot is taken."
    )
    max_store_bytes: int = Field(
        4 * 1024**3,
        ge=1,
        description="Bytes the stored grids may take (8 per cell); an upload past it gets 507 "
        "and nothing is stored.",
    )
    store_url: str | None = Field(
        None,
        description="Where maps are kept: unset, a directory under `data_dir` (kept across "
        "restarts; one process per directory); `memory://`, this process only; "
        "`redis://host:port/db`, one Redis shared by every replica.",
    )
    data_dir: Path = Field(
        default_factory=lambda: Path(platformdirs.user_data_dir("qtree-planner")),
        description="The directory store's maps (`maps/`) and this process's prepared maps "
        "(`prepared/`); the container image sets `/data`, a volume.",
    )
    max_prepared_bytes: int = Field(
        2 * 1024**3,
        ge=1,
        description="Bytes of prepared maps (tables and cost tables, on disk and memory-mapped "
        "by the planner processes) this process keeps; the least recently used are evicted "
        "and prepared again from the store when asked for.",
    )
    log_level: LogLevel = Field("info", description="Level of the service's JSON logs.")
    cors_origins: Annotated[tuple[str, ...], NoDecode] = Field(
        (),
        description=(
            "Origins allowed to call the API from a browser (CORS), comma-separated, e.g. "
            "`https://lab.example,http://localhost:5173`; empty: no CORS headers at all."
        ),
    )
    max_job_seconds: float = Field(
        60.0,
        gt=0,
        description="Planner (CPU) seconds a job may take: a stream past it ends with its best "
        "path and `done` reason `time_limit`, a plan with 503. A whole run on the largest map "
        "allowed takes a few seconds at most.",
    )
    write_versions_after_seconds: float = Field(
        2.0,
        gt=0,
        description="Seconds without a patch after which a patched map's latest version is "
        "written whole to the prepared files (when its patches since the last one changed "
        "1/256 of its cells or more): the planner processes then share its pages again, "
        "and one that meets the map later starts there rather than replaying its patches.",
    )
    shutdown_grace_seconds: int = Field(
        5, ge=1, description="Seconds open requests get to finish after SIGTERM or SIGINT."
    )

    @field_validator("cors_origins", mode="before")
    @classmethod
    def _comma_separated(cls, value: object) -> object:
        if isinstance(value, str):
            return tuple(origin.strip() for origin in value.split(",") if origin.strip())
        return value
