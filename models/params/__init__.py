"""Parameter files (TOML) shipped with the models; see :mod:`optctl.models.config`."""

from __future__ import annotations

__all__: list[str] = []
