"""The base of every parameter object: frozen, strict, no unknown keys, no nan/inf."""

from __future__ import annotations

from typing import Self

from pydantic import BaseModel, ConfigDict

_CONFIG = ConfigDict(frozen=True, extra="forbid", strict=True, allow_inf_nan=False)


class _Params(BaseModel):
    model_config = _CONFIG

    def replace(self, **changes: object) -> Self:
        """A validated copy with some fields changed (the object itself is frozen)."""
        data = self.model_dump()
        data.update(changes)
        return type(self).model_validate(data)
