"""The Wall Studio web app (viser) and its command line."""

from app.errors import AppError
from app.server import StudioServer, serve, start
from app.studio import Studio, StudioConfig

__all__ = ["AppError", "Studio", "StudioConfig", "StudioServer", "serve", "start"]
