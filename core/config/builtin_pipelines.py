"""The named pipelines shipped inside recon (``config/pipelines/*.yaml``)."""

from pathlib import Path

from ..registry.hookspecs import hookimpl

PIPELINE_DIR = Path(__file__).parent / "pipelines"


@hookimpl
def recon_pipelines() -> dict[str, str]:
    return {p.stem: str(p) for p in sorted(PIPELINE_DIR.glob("*.yaml"))}
