"""The error a scene's bad value raises, at the bottom of the layers (docs/architecture.md): the
schema, the set-up, the kernels' loader and the precision check all raise it."""

from __future__ import annotations

__all__ = ["SceneError"]


class SceneError(ValueError):
    """A scene field has a value pdjax cannot use; the message names the field."""
