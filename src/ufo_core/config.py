"""Strict pydantic base model and YAML/JSON helpers shared by every config in ufo.

Configs reject unknown keys and silent type coercion so that a typo in a YAML file is an error, not a
default that quietly wins.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, TypeVar

import yaml
from pydantic import BaseModel, ConfigDict, ValidationError

from ufo_core import strict_yaml
from ufo_core.atomic import atomic_output
from ufo_core.errors import ConfigError

M = TypeVar("M", bound="StrictModel")


class StrictModel(BaseModel):
    """Base of all ufo configs: unknown keys are errors, values are not coerced across types."""

    model_config = ConfigDict(extra="forbid", strict=True, frozen=True)

    @classmethod
    def from_data(cls: type[M], data: Any, *, source: str | Path | None = None) -> M:
        """Validate plain data (from YAML/JSON); errors name the source and the field."""
        try:
            return cls.model_validate(data)
        except ValidationError as exc:
            raise config_error_from(exc, source) from None

    @classmethod
    def load(cls: type[M], path: str | Path) -> M:
        path = Path(path)
        try:
            text = path.read_text()
        except OSError as exc:
            raise ConfigError(f"cannot read file: {exc.strerror}", source=path) from None
        try:
            data = json.loads(text) if path.suffix == ".json" else strict_yaml.load(text, path)
        except (yaml.YAMLError, json.JSONDecodeError) as exc:
            raise ConfigError(f"not valid YAML/JSON: {exc}", source=path) from None
        return cls.from_data(data, source=path)

    def dump(self, path: str | Path) -> Path:
        """Write as YAML (or JSON for a .json path), atomically."""
        path = Path(path)
        data = self.model_dump(mode="json")
        text = json.dumps(data, indent=2) if path.suffix == ".json" else yaml.safe_dump(data, sort_keys=False)
        atomic_write_text(path, text)
        return path


def config_error_from(exc: ValidationError, source: str | Path | None) -> ConfigError:
    first = exc.errors()[0]
    field = ".".join(str(p) for p in first["loc"]) or None
    more = f" (and {exc.error_count() - 1} more)" if exc.error_count() > 1 else ""
    return ConfigError(f"{first['msg']}{more}", field=field, source=source)


def atomic_write_text(path: Path, text: str) -> None:
    with atomic_output(path) as tmp:
        tmp.write_text(text)
