"""The handtune server: ``create_app(Settings(...))`` (FastAPI)."""

from .app import create_app
from .settings import Settings

__all__ = ["Settings", "create_app"]
